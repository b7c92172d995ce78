"""A tiny synthetic field for the monitoring tests: flat green discs (plants) of known size and
height on brown ground, seen by a camera looking straight down from a vehicle that drives along
world x. Every pixel is ray-cast exactly, so area, position and motion have closed forms."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from agrihil.messages import CameraIntrinsics, Pose, RgbdFrame, camera_optical_to_base

K = CameraIntrinsics(160, 120, 100.0, 100.0, 79.5, 59.5)
MOUNT = Pose(0.5, 0.0, 1.0, 0.0, math.pi / 2, 0.0)  # 1 m up, looking straight down
CROP_RGB = (70, 120, 45)  # r/g ≈ 0.58: crop
WEED_RGB = (100, 120, 45)  # r/g ≈ 0.83: weed
SOIL_RGB = (120, 100, 80)


@dataclass
class Disc:
    x: float
    y: float
    radius: float
    height: float
    rgb: tuple[int, int, int] = CROP_RGB


@dataclass
class Stalk:
    """A vertical cylinder from the ground up to ``height`` (a maize stalk): seen at a slant,
    its side puts many pixels over one spot of the ground, as a plant's stem does."""

    x: float
    y: float
    radius: float
    height: float
    rgb: tuple[int, int, int] = CROP_RGB


def base_pose(x: float, y: float = 0.0, yaw: float = 0.0) -> np.ndarray:
    return Pose(x, y, 0.0, 0.0, 0.0, yaw).matrix()


def render(world_base: np.ndarray, discs: list[Disc | Stalk], stamp_ns: int = 0,
           k: CameraIntrinsics = K, mount: Pose = MOUNT) -> RgbdFrame:
    """RGB-D frame of the discs from the camera on a vehicle at ``world_base``."""
    return scene(world_base, discs, stamp_ns, k, mount)[0]


def scene(world_base: np.ndarray, discs: list[Disc | Stalk], stamp_ns: int = 0,
          k: CameraIntrinsics = K, mount: Pose = MOUNT) -> tuple[RgbdFrame, np.ndarray]:
    """(RGB-D frame, instance image: 1 + index of the disc or stalk, 0 on the ground)."""
    cam = world_base @ camera_optical_to_base(mount)
    v, u = np.mgrid[0:k.height, 0:k.width].astype(float)
    rays = np.stack([(u - k.cx) / k.fx, (v - k.cy) / k.fy, np.ones_like(u)], -1)  # z = 1
    d_w = rays @ cam[:3, :3].T
    c = cam[:3, 3]
    depth = np.full(u.shape, np.nan)
    rgb = np.empty(u.shape + (3,), np.uint8)
    rgb[:] = SOIL_RGB
    t_ground = c[2] / -d_w[..., 2]
    depth[:] = t_ground
    inst = np.zeros(u.shape, np.int32)
    for i in sorted(range(len(discs)), key=lambda j: discs[j].height):  # higher ones in front
        disc = discs[i]
        if isinstance(disc, Stalk):
            t = _stalk_hit(c, d_w, disc)
            hit = t < depth
        else:
            t = (c[2] - disc.height) / -d_w[..., 2]
            p = c + t[..., None] * d_w
            hit = (np.hypot(p[..., 0] - disc.x, p[..., 1] - disc.y) <= disc.radius) & \
                (t <= depth)
        depth[hit] = t[hit]
        rgb[hit] = disc.rgb
        inst[hit] = i + 1
    frame = RgbdFrame(stamp_ns, stamp_ns, "camera_optical", rgb, depth.astype(np.float32), k,
                      mount)
    return frame, inst


def _stalk_hit(c: np.ndarray, d_w: np.ndarray, stalk: Stalk) -> np.ndarray:
    """Ray parameter (= depth) where each ray first meets the stalk's side, inf where not."""
    ox, oy = c[0] - stalk.x, c[1] - stalk.y
    dx, dy = d_w[..., 0], d_w[..., 1]
    a = dx * dx + dy * dy
    b = 2 * (dx * ox + dy * oy)
    disc = b * b - 4 * a * (ox * ox + oy * oy - stalk.radius ** 2)
    with np.errstate(invalid="ignore", divide="ignore"):
        t = (-b - np.sqrt(disc)) / (2 * a)
    z = c[2] + t * d_w[..., 2]
    return np.where((disc >= 0) & (t > 0) & (z >= 0) & (z <= stalk.height), t, np.inf)
