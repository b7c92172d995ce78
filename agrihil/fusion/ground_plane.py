"""Stereo cloud on the ground: ground-plane estimation with a prior and a Kalman filter.

Seed 003 aligned its stereo cloud by rotating it "until its height reaches a minimum" with
a hand-tuned, fixed camera pitch, and its outlook (§6) names what is missing: a plane
detection for dynamic alignment, stabilised by a Kalman filter, possibly with IMU data. It
also says why a bare plane fit failed: vegetation and unevenness. So here:

1. **prior gate**: only points within ``gate_m`` (+3σ of the prediction) of the predicted
   plane enter the fit — mounds and plants standing above it are left out before RANSAC;
2. **RANSAC** (:func:`ransac_plane`, every sample drawn from the estimator's own seeded RNG)
   on the gated points, refined by least squares on its inliers, giving z = a·x + b·y + c in
   base_link and its covariance. Not open3d's ``segment_plane``: it runs its iterations on
   OpenMP threads that draw their samples from one shared generator in whatever order the
   threads get there, so even seeded it gave a different plane on every run (two identical
   demos differed in ``/fusion/ground_cloud``; three 60 s demos suggested pitch corrections of
   −0.18/−0.05/−0.20°). Here all samples are drawn up front and scored in one numpy product,
   so a lockstep run repeats byte for byte;
3. **sanity**: too few inliers, or a tilt far from the prior, rejects the frame (counted);
4. **Kalman filter** on (a, b, c). Without an AHRS the state is the plane itself, with process
   noise sized for bumps. With an AHRS (``gravity``) the vehicle's own roll/pitch predict the
   plane (level field ⇒ ground normal = gravity seen from base_link), and the state is only
   the *mount error* — slow, so it settles tightly while bumps are taken from the AHRS.

The result is a correction transform that puts the ground at z = 0 (``/fusion/ground_cloud``
is the cloud through it) and, for the camera, a mount correction: the pitch, roll and height
the mount should have had (``mount_correction``). A plane fixes only tilt and height; x, y and
yaw of the mount are not observable from it and are left alone.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from agrihil.messages import PointCloud, Pose


def ransac_plane(pts: np.ndarray, threshold_m: float, iterations: int,
                 rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """The plane through 3 of ``pts`` with the most points within ``threshold_m``, over
    ``iterations`` samples from ``rng`` (ties: the first drawn). Returns ((a, b, c, d) of
    a·x + b·y + c·z + d = 0 with a unit normal, inlier indices)."""
    idx = rng.integers(0, len(pts), size=(iterations, 3))
    p0, p1, p2 = pts[idx[:, 0]], pts[idx[:, 1]], pts[idx[:, 2]]
    n = np.cross(p1 - p0, p2 - p0)
    norm = np.linalg.norm(n, axis=1)
    ok = norm > 1e-12  # a sample of collinear (or repeated) points spans no plane
    if not ok.any():
        return np.zeros(4), np.zeros(0, np.int64)
    n = n[ok] / norm[ok, None]
    d = -np.einsum("ij,ij->i", n, p0[ok])
    # (points, samples) distances, in place: a frame's 1,600 × 100 matrix made three times
    # over cost more than the arithmetic (same values, same inliers)
    dist = pts @ n.T
    dist += d
    np.abs(dist, out=dist)
    near = dist < threshold_m
    best = int(np.argmax(np.count_nonzero(near, axis=0)))
    return np.append(n[best], d[best]), np.flatnonzero(near[:, best])


@dataclass
class GroundPlaneConfig:
    gate_m: float = 0.08  # half-width of the band around the predicted plane
    gate_growth_max_m: float = 0.04  # most the band widens when the prediction is uncertain
    distance_threshold_m: float = 0.02  # RANSAC inlier distance
    iterations: int = 100
    # gated points handed to RANSAC and the least-squares refit (random subset, seeded).
    # 2,000 determine a plane well (its frame-to-frame scatter on the rough paddy is
    # centimetres either way), and cost a third of the 5,000 the rice weeder's camera
    # gives; the strawberry robot's 1,400-1,750 are all kept, as before
    max_points: int = 2000
    min_inliers: int = 300
    max_tilt_from_prior_deg: float = 8.0
    # Kalman process noise per second: plane itself (no AHRS) vs mount error (with AHRS)
    q_slope_per_s: float = math.radians(3.0)
    q_height_m_per_s: float = 0.03
    q_mount_slope_per_s: float = math.radians(0.05)
    q_mount_height_m_per_s: float = 0.001
    r_floor_slope: float = math.radians(0.3)  # unmodelled unevenness, added to the LS covariance
    r_floor_height_m: float = 0.005
    seed: int = 0


@dataclass
class GroundPlaneStats:
    frames: int = 0
    accepted: int = 0
    rejected: dict[str, int] = field(default_factory=dict)


def plane_to_transform(a: float, b: float, c: float) -> Pose:
    """The rigid transform (rotation about base_link's origin + vertical shift) that maps
    the plane z = a·x + b·y + c onto z = 0; yaw and horizontal shift are zero."""
    n = np.array([-a, -b, 1.0])
    n /= np.linalg.norm(n)
    # R = Ry(p)·Rx(r) with R·n = e_z: rotate n about x into the x-z plane, then about y
    roll = math.atan2(n[1], n[2])
    pitch = -math.atan2(n[0], math.hypot(n[1], n[2]))
    rot = Pose(0, 0, 0, roll, pitch, 0).rotation()  # = Ry(pitch)·Rx(roll) with yaw 0
    # every plane point lands at the same height after rot; (0, 0, c) must land on z = 0
    dz = -(rot @ np.array([0.0, 0.0, c]))[2]
    return Pose(0.0, 0.0, float(dz), roll, pitch, 0.0)


def pose_compose(a: Pose, b: Pose) -> Pose:
    m = a.matrix() @ b.matrix()
    r = m[:3, :3]
    return Pose(float(m[0, 3]), float(m[1, 3]), float(m[2, 3]),
                math.atan2(r[2, 1], r[2, 2]), -math.asin(max(-1.0, min(1.0, r[2, 0]))),
                math.atan2(r[1, 0], r[0, 0]))


def gravity_plane(roll: float, pitch: float) -> np.ndarray:
    """(a, b, 0): the level ground seen from a base_link tilted by roll/pitch (origin on it)."""
    rwb = Pose(0, 0, 0, roll, pitch, 0).rotation()
    n = rwb.T @ np.array([0.0, 0.0, 1.0])  # world up in base_link
    return np.array([-n[0] / n[2], -n[1] / n[2], 0.0])


def fit_plane_lsq(p: np.ndarray) -> tuple[np.ndarray, np.ndarray, float]:
    """z = a x + b y + c by least squares: (params, covariance, residual σ)."""
    A = np.column_stack([p[:, 0], p[:, 1], np.ones(len(p))])
    sol, *_ = np.linalg.lstsq(A, p[:, 2], rcond=None)
    resid = p[:, 2] - A @ sol
    s2 = float(np.mean(resid ** 2))
    cov = s2 * np.linalg.inv(A.T @ A)
    return sol, cov, math.sqrt(s2)


class GroundPlaneEstimator:
    """Tracks the ground plane in base_link from clouds; optional AHRS gravity."""

    def __init__(self, config: GroundPlaneConfig | None = None,
                 prior: tuple[float, float, float] = (0.0, 0.0, 0.0)) -> None:
        self.cfg = config or GroundPlaneConfig()
        self.x = np.asarray(prior, float).copy()  # plane (no AHRS) or mount error (AHRS)
        self.P = np.diag([math.radians(5) ** 2, math.radians(5) ** 2, 0.1 ** 2])
        self.prior = np.asarray(prior, float)
        self.t_ns: int | None = None
        self.gravity: tuple[float, float] | None = None
        self.stats = GroundPlaneStats()
        self.last_inliers: np.ndarray | None = None
        self.last_sigma_m = math.nan

    # ------------------------------------------------------------------ state
    def set_attitude(self, roll: float, pitch: float) -> None:
        """The vehicle's roll/pitch from the AHRS at the cloud's time (enables gravity mode)."""
        if self.gravity is None:  # switch the state to mount-error space once
            self.x = self.x - gravity_plane(roll, pitch)
        self.gravity = (roll, pitch)

    def plane(self) -> np.ndarray:
        """(a, b, c) of z = a·x + b·y + c in base_link."""
        if self.gravity is None:
            return self.x.copy()
        return self.x + gravity_plane(*self.gravity)

    def _predict(self, t_ns: int) -> None:
        dt = 0.1 if self.t_ns is None else max((t_ns - self.t_ns) / 1e9, 0.0)
        self.t_ns = t_ns
        c = self.cfg
        if self.gravity is None:
            q = np.array([c.q_slope_per_s, c.q_slope_per_s, c.q_height_m_per_s])
        else:
            q = np.array([c.q_mount_slope_per_s, c.q_mount_slope_per_s, c.q_mount_height_m_per_s])
        self.P = self.P + np.diag(q ** 2) * dt

    def _reject(self, reason: str) -> None:
        self.stats.rejected[reason] = self.stats.rejected.get(reason, 0) + 1

    # ------------------------------------------------------------------ update
    def update(self, points: np.ndarray, t_ns: int) -> bool:
        """One cloud (N, 3) in base_link; returns whether the plane was updated."""
        self.stats.frames += 1
        self._predict(t_ns)
        cfg = self.cfg
        pts = np.asarray(points, dtype=np.float64)
        if not np.isfinite(pts).all():  # the common case without the row-wise mask and copy
            pts = pts[np.all(np.isfinite(pts), axis=1)]
        a, b, c = self.plane()
        sigma_pred = math.sqrt(self.P[2, 2] + (self.P[0, 0] + self.P[1, 1]) * 4.0)
        # the band widens with the prediction's uncertainty, but never enough to let a mound
        # top (15–30 cm up) in: that is what made seed 003's plain plane fit fail
        band = cfg.gate_m + min(3 * sigma_pred, cfg.gate_growth_max_m)
        d = pts[:, 2] - (a * pts[:, 0] + b * pts[:, 1] + c)
        gated = pts[np.abs(d) < band]
        if len(gated) < cfg.min_inliers:
            self._reject("too_few_points")
            return False
        rng = np.random.default_rng([cfg.seed, self.stats.frames])
        if len(gated) > cfg.max_points:
            gated = gated[rng.choice(len(gated), cfg.max_points, replace=False)]
        model, inl = ransac_plane(gated, cfg.distance_threshold_m, cfg.iterations, rng)
        if len(inl) < cfg.min_inliers or abs(model[2]) < 1e-3:
            self._reject("too_few_inliers")
            return False
        inliers = gated[inl]
        meas, cov, sig = fit_plane_lsq(inliers)
        tilt = math.degrees(math.acos(min(1.0, 1.0 / math.sqrt(
            1 + (meas[0] - a) ** 2 + (meas[1] - b) ** 2))))
        if tilt > cfg.max_tilt_from_prior_deg:
            self._reject("tilt_from_prior")
            return False
        R = cov + np.diag([cfg.r_floor_slope ** 2, cfg.r_floor_slope ** 2, cfg.r_floor_height_m ** 2])
        z = meas if self.gravity is None else meas - gravity_plane(*self.gravity)
        S = self.P + R
        K = self.P @ np.linalg.inv(S)
        self.x = self.x + K @ (z - self.x)
        self.P = (np.eye(3) - K) @ self.P
        self.stats.accepted += 1
        self.last_inliers = inliers
        self.last_sigma_m = sig
        return True

    # ------------------------------------------------------------------ outputs
    def correction(self) -> Pose:
        """Transform from base_link as assumed to base_link with the ground at z = 0."""
        return plane_to_transform(*self.plane())

    def mount_error_correction(self) -> Pose:
        """As :meth:`correction` but from the mount-error part only (the AHRS-predicted bump
        removed); equal to :meth:`correction` without an AHRS."""
        x = self.x if self.gravity is not None else self.plane()
        return plane_to_transform(*x)

    def mount_correction(self, mount: Pose) -> dict[str, float]:
        """How the camera mount should change: pitch/roll in rad, height in m (corrected − configured)."""
        corrected = pose_compose(self.mount_error_correction(), mount)
        return {
            "pitch_rad": corrected.pitch - mount.pitch,
            "roll_rad": corrected.roll - mount.roll,
            "height_m": corrected.z - mount.z,
        }

    def ground_cloud(self, cloud: PointCloud, band_m: float = 0.03) -> PointCloud:
        """The cloud through :meth:`correction`; label 1 marks ground points (|z| < band)."""
        m = self.correction().matrix()
        p = np.asarray(cloud.points, np.float64) @ m[:3, :3].T + m[:3, 3]
        labels = (np.abs(p[:, 2]) < band_m).astype(np.int32)
        return PointCloud(cloud.stamp_ns, "base_link", p.astype(np.float32),
                          intensities=cloud.intensities, colors=cloud.colors, labels=labels,
                          times_ns=cloud.times_ns)
