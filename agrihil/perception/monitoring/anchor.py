"""World poses for an offline field report: wheel odometry placed in the world by the fusion
poses around it, each weighted by the precision fusion states for it.

A counted plant's world position is its mask's point in base_link carried by the frame's pose.
Fusion's pose is only as good as its GNSS fix: while the receiver is on an RTK float fix
(the first ~3 s of the simulated runs: stated σ 4–15 cm) the pose sits up to 19 cm off and its
heading up to 11° off although it states 0.2° — at a camera looking 1–2 m ahead that moves
plants by 20–40 cm, more than half the 30 cm between paddy rows (rice seed 11: 24 of 202 plants
counted in the neighbouring row). Wheel odometry is smooth and true in shape over seconds
(1.2–1.7° of heading drift, 3 cm over 8 s in the simulated runs) but lives in its own frame.
After the drive every pose is known, so each frame's odometry pose is mapped into the world by
the planar rigid transform world ← odom that best fits the fusion positions within a few
seconds of it, weighted by 1/σ² of each (its stated position variance) and by a Gaussian in
time (odometry drifts): the precise fixes — RTK fixed, σ ≈ 1 cm — fix the map, the float ones
barely count. Positions only, not fusion's heading, which is the over-confident part.

Hand-written: the weighted 2D fit has a closed form (weighted centroids, then the angle of the
summed cross and dot products, the 2D case of Kabsch/Umeyama) — two lines where
``scipy.spatial.transform.Rotation.align_vectors`` would need 3D padding and a yaw extraction.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from agrihil.messages import Pose
from agrihil.perception.monitoring.tracker import Detection


@dataclass
class AnchorConfig:
    window_s: float = 5.0  # σ of the time weight: odometry's heading drifts ~0.2°/s
    # weighted RMS distance of the fit's odometry positions from their centroid (0.2 m: a
    # 0.7 m stretch driven at the fixes that carry the weight); below it the rotation is
    # undetermined (a vehicle standing still) and fusion's pose is kept
    min_spread_m: float = 0.2


def fit_rigid_2d(src: np.ndarray, dst: np.ndarray, w: np.ndarray) -> tuple[float, np.ndarray]:
    """(yaw, t) of the planar rigid map minimising Σ wᵢ |R(yaw)·srcᵢ + t − dstᵢ|²."""
    w = w / w.sum()
    ms, md = w @ src, w @ dst
    a, b = src - ms, dst - md
    yaw = math.atan2(float(w @ (a[:, 0] * b[:, 1] - a[:, 1] * b[:, 0])),
                     float(w @ (a[:, 0] * b[:, 0] + a[:, 1] * b[:, 1])))
    c, s = math.cos(yaw), math.sin(yaw)
    return yaw, md - np.array([[c, -s], [s, c]]) @ ms


class OdomAnchor:
    """Fusion's position fixes (stamp, x, y, variance) and the odometry (x, y) at the same
    stamps; :meth:`world_base` re-places a frame."""

    def __init__(self, stamps_ns: np.ndarray, fix_xy: np.ndarray, fix_var_m2: np.ndarray,
                 odom_xy: np.ndarray, config: AnchorConfig | None = None) -> None:
        ok = np.isfinite(fix_var_m2) & (fix_var_m2 > 0) & np.isfinite(fix_xy).all(1) & \
            np.isfinite(odom_xy).all(1)
        order = np.argsort(stamps_ns[ok], kind="stable")
        self.t = np.asarray(stamps_ns, np.int64)[ok][order]
        self.fix = np.asarray(fix_xy, float)[ok][order]
        self.inv_var = 1.0 / np.asarray(fix_var_m2, float)[ok][order]
        self.odom = np.asarray(odom_xy, float)[ok][order]
        self.cfg = config or AnchorConfig()

    def world_from_odom(self, t_ns: int) -> tuple[float, np.ndarray] | None:
        """(yaw, t) of world ← odom around ``t_ns``; None where the fixes cannot set it."""
        sig_ns = self.cfg.window_s * 1e9
        lo, hi = np.searchsorted(self.t, [t_ns - 3 * sig_ns, t_ns + 3 * sig_ns])
        if hi - lo < 3:
            return None
        dt = (self.t[lo:hi] - t_ns) / sig_ns
        w = self.inv_var[lo:hi] * np.exp(-0.5 * dt * dt)
        src = self.odom[lo:hi]
        wn = w / w.sum()
        spread = math.sqrt(float(wn @ ((src - wn @ src) ** 2).sum(1)))
        if spread < self.cfg.min_spread_m:
            return None
        return fit_rigid_2d(src, self.fix[lo:hi], w)

    def world_base(self, t_ns: int, fusion_base: np.ndarray,
                   odom_base: np.ndarray) -> np.ndarray:
        """base_link in the world at ``t_ns``: the odometry pose mapped by world ← odom, with
        fusion's height, roll and pitch (odometry is planar); ``fusion_base`` where the map is
        undetermined."""
        m = self.world_from_odom(t_ns)
        if m is None:
            return fusion_base
        yaw, t = m
        rot = Pose(yaw=yaw).matrix()
        odom_yaw = math.atan2(odom_base[1, 0], odom_base[0, 0])
        fusion_yaw = math.atan2(fusion_base[1, 0], fusion_base[0, 0])
        out = fusion_base.copy()
        out[:3, :3] = Pose(yaw=yaw + odom_yaw - fusion_yaw).matrix()[:3, :3] @ fusion_base[:3, :3]
        out[:2, 3] = rot[:2, :2] @ odom_base[:2, 3] + t
        return out


def replace_in_world(dets_by_frame: list[list[Detection]], anchor: OdomAnchor) -> int:
    """Every detection with odometry re-placed: its frame's pose and world position (its
    point in base_link is kept). Returns how many frames moved."""
    moved = 0
    for frame in dets_by_frame:
        if not frame or frame[0].motion_base is None:
            continue
        d0 = frame[0]
        wb = anchor.world_base(d0.stamp_ns, d0.world_base, d0.motion_base)
        moved += int(wb is not d0.world_base)
        for d in frame:
            d.world_base = wb
            d.world_xyz = (wb @ np.append(d.base_xyz, 1.0))[:3]
    return moved
