"""Hand-made camera frames of a leader tractor for the leader tests: the follower tractor's
camera (640×400, OAK-D focal length) and its mount, depth by ray casting simple faces."""

from __future__ import annotations

import math

import numpy as np

from agrihil.fusion.depth_cloud import base_rays
from agrihil.messages import CameraIntrinsics, Pose, RgbdFrame

INTR = CameraIntrinsics(640, 400, 466.0, 466.0, 319.5, 199.5)
MOUNT = Pose(x=2.9, z=1.6, pitch=math.radians(5.0))  # the follower tractor's camera
FB = 466.0 * 0.075  # OAK-D: focal (px) × baseline (m)


def frame(depth: np.ndarray, t_ns: int = 0) -> RgbdFrame:
    return RgbdFrame(t_ns, t_ns, "camera_optical", np.zeros((*depth.shape, 3), np.uint8),
                     depth.astype(np.float32), INTR, MOUNT)


def stereo(z: np.ndarray, rng: np.random.Generator, sigma_px: float = 0.1,
            step_px: float = 0.125) -> np.ndarray:
    """Depth as an OAK measures it: Gaussian noise and 1/8-px steps in disparity."""
    d = FB / z + rng.normal(0.0, sigma_px, z.shape)
    d = np.round(d / step_px) * step_px
    return (FB / d).astype(np.float32)


def scene(leader_x: float = 10.0, leader_y: float = 0.3, post: bool = True,
          yaw: float = 0.0, side_m: float = 0.0) -> np.ndarray:
    """Optical depth of ground (z = 0), a tractor's rear (a vertical face 2.3 m wide, up to
    2.75 m, turned ``yaw`` rad counter-clockwise about its centre; with ``side_m``, its sides
    that deep, as a cab's a turned leader shows) and, nearer, a thin 0.8 m post: ray casts
    in base_link."""
    rays, o = base_rays(INTR, MOUNT)
    rays = rays.astype(np.float64)
    best = np.full(rays.shape[1], np.inf)
    with np.errstate(divide="ignore", invalid="ignore"):
        t = -o[2] / rays[2]  # ground
    best = np.where(t > 0, t, best)

    def face(cx: float, cy: float, half: float, z1: float, a: float) -> None:
        nonlocal best
        n = np.array([math.cos(a), math.sin(a), 0.0])  # the face's normal, along its x
        along = np.array([-math.sin(a), math.cos(a)])
        with np.errstate(divide="ignore", invalid="ignore"):
            t = ((cx - o[0]) * n[0] + (cy - o[1]) * n[1]) / (n @ rays)
        px, py, z = o[0] + t * rays[0], o[1] + t * rays[1], o[2] + t * rays[2]
        s = (px - cx) * along[0] + (py - cy) * along[1]
        hit = (t > 0) & (np.abs(s) <= half) & (z >= 0.0) & (z <= z1) & (t < best)
        best = np.where(hit, t, best)

    face(leader_x, leader_y, 1.15, 2.75, yaw)
    if side_m > 0:
        c, s = math.cos(yaw), math.sin(yaw)
        for end in (1.15, -1.15):  # a side starts at each end of the rear face, runs forward
            face(leader_x - s * end + c * side_m / 2, leader_y + c * end + s * side_m / 2,
                 side_m / 2, 2.75, yaw + math.pi / 2)
    if post:
        face(6.0, -0.55, 0.05, 0.8, 0.0)
    return best.reshape(INTR.height, INTR.width).astype(np.float32)
