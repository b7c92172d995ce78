"""LiDAR + AHRS + GNSS 3D cloud (seed 001 §2.1.1, eqs. 1–4) with per-step deskew and Pauta 3σ.

A 2D LiDAR looking down across the crop rows sweeps one line per scan; the vehicle's motion
(and its roll/pitch on an uneven paddy bottom) turns the lines into a 3D cloud in the world.

Seed 001's frames, converted ONCE here to the stack's (DESIGN.md "Frames"):

- LiDAR frame O_l X_l Y_l Z_l: P_l = (ρ cos θ, ρ sin θ, 0) — X_l the beam at θ = 0, the scan
  in the X_l–Y_l plane. That is a REP-103 laser frame (x forward, y left, counter-clockwise
  θ), so ``LaserScan`` angles are used as they are.
- vehicle frame O_V X_V Y_V Z_V: X_V forward (the scan line lies L_X = H_l·tan β ahead,
  eq. 5; rows are at lateral distance dis = |Y_V|, eq. 10), Z_V up. That is base_link, with
  one difference: the seed's origin is the ground under the main GNSS antenna, ours is the
  ground under the drive axle; eq. 3's lever arm (the antenna mount) carries the difference.
- the seed's eq. 1 rotation Rx(φ)·Ry(α) tilts the scanner's spin axis α from Z_V and rolls it
  by φ: the beam at θ = 0 then points α *below the horizontal* (Ry(α) takes X_l to
  (cos α, 0, −sin α)) — REP-103 pitch +α, nose down. :func:`seed001_mount_pose` turns
  (α, φ, dx, dy, H_l) into the ``Mount``-style pose used everywhere else, keeping the seed's
  rotation order (pitch first, then roll about the vehicle's X_V).
- geodetic frame O_W X_W Y_W Z_W: Gauss–Krüger easting/northing (geodesy's X is north;
  here x = east, y = north, see ``agrihil.geodesy``) and height. The seed's heading a_z enters
  Rz as ENU yaw in the grid, which is what the pose estimator provides.

Per-step timing: a URG-04LX takes 100 ms per revolution (97.7 µs per step); at 20°/s of
roll a scan's ends are 1.3° apart. Each step is transformed with the vehicle pose at its own
time (``LaserScan.step_times_ns``), interpolated from the pose buffer.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass

import numpy as np

from agrihil.fusion.buffers import PoseBuffer
from agrihil.messages import LaserScan, PointCloud, Pose


def seed001_mount_pose(alpha_deg: float, phi_deg: float, dx_m: float, dy_m: float,
                       h_l_m: float) -> Pose:
    """The seed's LiDAR installation (α from vertical, φ about X_V, dx, dy, H_l) as a Pose."""
    # seed 001, eq. 1: P_V = Rx(φ)·Ry(α)·P_l + (dx, dy, H_l). REP-103 pitch +α is the same Ry
    # (x tilts towards −z); Pose stores Rz·Ry·Rx, so re-express Rx(φ)·Ry(α) as roll/pitch/yaw.
    a, f = math.radians(alpha_deg), math.radians(phi_deg)
    rx = np.array([[1, 0, 0], [0, math.cos(f), -math.sin(f)], [0, math.sin(f), math.cos(f)]])
    ry = np.array([[math.cos(a), 0, math.sin(a)], [0, 1, 0], [-math.sin(a), 0, math.cos(a)]])
    r = rx @ ry
    pitch = -math.asin(max(-1.0, min(1.0, r[2, 0])))
    roll = math.atan2(r[2, 1], r[2, 2])
    yaw = math.atan2(r[1, 0], r[0, 0])
    return Pose(dx_m, dy_m, h_l_m, roll, pitch, yaw)


def scan_to_lidar(scan: LaserScan) -> tuple[np.ndarray, np.ndarray]:
    """Valid steps' P_l (N, 3) and their step indices (seed 001, eq. 1: P_l = (ρcosθ, ρsinθ, 0))."""
    r = np.asarray(scan.ranges, dtype=np.float64)
    ok = np.isfinite(r) & (r >= scan.range_min) & (r <= scan.range_max)
    idx = np.nonzero(ok)[0]
    th = scan.angle_min + scan.angle_increment * idx
    rho = r[idx]
    pts = np.column_stack([rho * np.cos(th), rho * np.sin(th), np.zeros(len(idx))])
    return pts, idx


def pauta_mask(ranges: np.ndarray, window: int = 5, k: float = 3.0) -> np.ndarray:
    """Seed 001 §2.1.2, the Pauta (3σ) criterion: keep points within k·σ of the residual mean.

    Ghost points deviate along the beam (X_l, i.e. in range), so the residual is each range
    minus the running median of its ``window`` neighbours along the scan; σ is the residuals'
    standard deviation over the scan. One pass, as the criterion is stated.
    """
    n = len(ranges)
    if n < window + 2:
        return np.ones(n, dtype=bool)
    pad = window // 2
    padded = np.pad(ranges, pad, mode="edge")
    windows = np.lib.stride_tricks.sliding_window_view(padded, window)
    resid = ranges - np.median(windows, axis=1)
    mu, sigma = float(np.mean(resid)), float(np.std(resid))
    if sigma == 0.0:
        return np.ones(n, dtype=bool)
    return np.abs(resid - mu) <= k * sigma


def origin_from_antenna(antenna_world: np.ndarray, r_wv: np.ndarray,
                        lever_arm: np.ndarray) -> np.ndarray:
    """Seed 001, eq. 3: O_WV = O_WG + W_R_V·(O_V − O_G), with O_V − O_G = −(antenna mount)."""
    return np.asarray(antenna_world, float) - r_wv @ np.asarray(lever_arm, float)


@dataclass
class CloudStats:
    scans: int = 0
    points_in: int = 0
    points_out: int = 0
    pauta_rejected: int = 0
    no_pose: int = 0  # steps whose time the pose buffer did not cover


class LidarCloudBuilder:
    """Scan → world points through the mount (eq. 1), the per-step vehicle pose (eqs. 2, 4).

    ``deskew=False`` transforms the whole scan with the pose at ``scan_instant`` ("stamp":
    the first step, as a naive ROS pipeline does; "mid": mid-scan) — kept to show why not.
    """

    def __init__(self, mount: Pose, *, pauta: bool = True, pauta_window: int = 5,
                 deskew: bool = True, scan_instant: str = "stamp") -> None:
        self.mount_rot = mount.rotation()
        self.mount_t = np.array([mount.x, mount.y, mount.z])
        self.pauta = pauta
        self.pauta_window = pauta_window
        self.deskew = deskew
        self.scan_instant = scan_instant
        self.stats = CloudStats()

    def to_base(self, scan: LaserScan) -> tuple[np.ndarray, np.ndarray]:
        """(P_V (N, 3) in base_link, step indices) after Pauta."""
        p_l, idx = scan_to_lidar(scan)
        self.stats.scans += 1
        self.stats.points_in += len(idx)
        if self.pauta and len(idx):
            keep = pauta_mask(np.asarray(scan.ranges, float)[idx], self.pauta_window)
            self.stats.pauta_rejected += int(np.count_nonzero(~keep))
            p_l, idx = p_l[keep], idx[keep]
        # seed 001, eq. 1: P_V = R_mount·P_l + (dx, dy, H_l)
        return p_l @ self.mount_rot.T + self.mount_t, idx

    def to_world(self, scan: LaserScan, poses: PoseBuffer) -> PointCloud:
        p_v, idx = self.to_base(scan)
        times = scan.step_times_ns()[idx]
        if not self.deskew:
            t0 = scan.stamp_ns if self.scan_instant == "stamp" else int(np.median(scan.step_times_ns()))
            times = np.full(len(idx), t0, dtype=np.int64)
        pos, rot, valid = poses.interpolate(times)
        self.stats.no_pose += int(np.count_nonzero(~valid))
        # seed 001, eqs. 2 and 4: P_W = W_R_V(t_i)·P_V + O_WV(t_i), one pose per step; W_R_V
        # is Rz(yaw)·Ry(pitch)·Rx(roll) with ENU grid yaw (the seed's a_z converted)
        p_w = np.einsum("nij,nj->ni", rot[valid], p_v[valid]) + pos[valid]
        self.stats.points_out += len(p_w)
        inten = None
        if scan.intensities is not None and len(scan.intensities) == len(scan.ranges):
            inten = np.asarray(scan.intensities, np.float32)[idx][valid]
        return PointCloud(scan.stamp_ns, "world", p_w.astype(np.float32), intensities=inten,
                          times_ns=times[valid])


class RollingCloud:
    """The last ``window_s`` of world points, concatenated on demand."""

    def __init__(self, window_s: float = 3.0, max_points: int = 500_000) -> None:
        self.window_ns = int(window_s * 1e9)
        self.max_points = max_points
        self._parts: deque[PointCloud] = deque()
        self._n = 0

    def add(self, cloud: PointCloud) -> None:
        self._parts.append(cloud)
        self._n += len(cloud.points)
        newest = cloud.stamp_ns
        while self._parts and (newest - self._parts[0].stamp_ns > self.window_ns
                               or self._n > self.max_points):
            self._n -= len(self._parts.popleft().points)

    def __len__(self) -> int:
        return self._n

    def cloud(self) -> PointCloud:
        if not self._parts:
            return PointCloud(0, "world")
        pts = np.concatenate([c.points for c in self._parts])
        times = np.concatenate([c.times_ns if c.times_ns is not None
                                else np.full(len(c.points), c.stamp_ns, np.int64)
                                for c in self._parts])
        inten = None
        if all(c.intensities is not None for c in self._parts):
            inten = np.concatenate([c.intensities for c in self._parts])  # type: ignore[misc]
        return PointCloud(self._parts[-1].stamp_ns, "world", pts, intensities=inten, times_ns=times)
