"""The leader's track in the world frame: a constant-velocity Kalman filter and its breadcrumbs.

State (world frame, fusion's ``/fusion/pose`` frame): position and velocity of the leader's
cab-window centre on the ground plane, ``[x, y, vx, vy]``. The process noise is white
acceleration (``accel_sigma_mps2``); a measurement is the window centre from the camera,
rotated into the world with the follower's pose, its noise along the camera's line of sight
growing with distance squared as a stereo camera's does (``sigma_long_m`` at 1 m ·z², plus a
floor) and across it with distance (``sigma_lat_ratio``·z: the follower's yaw noise).

Heading and speed come from the velocity once the leader moves faster than
``moving_mps`` (a standing leader keeps its last heading; before it ever moved, the
follower's own). A measurement beyond ``gate_sigma`` of the prediction is rejected and
counted; ``reset_after`` rejections in a row restart the track on the new measurement (a wrong
lock). The breadcrumb path holds where the window centre was, oldest first, ``spacing_m`` apart,
at most ``path_length_m`` long. Written here (a 4-state filter is a few lines of numpy) rather
than with filterpy, which the stack does not otherwise need.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass, field

import numpy as np


@dataclass
class TrackConfig:
    accel_sigma_mps2: float = 0.5  # a tractor starts at ~0.3 m/s²: at 0.2 its speed lagged 0.2 m/s
    # per m² of distance from the camera: an OAK-D's z²·σd/(f·b) = 0.003·z² per pixel, over
    # the ~300 pixels of a shrunk window box at 6–10 m
    sigma_long_m: float = 0.0005
    sigma_floor_m: float = 0.02
    # across the line of sight: the box centre (~1 px) and, larger, the follower's own yaw
    # noise (fusion: ~0.3°) that rotates a world-frame measurement
    sigma_lat_ratio: float = 0.006
    gate_sigma: float = 6.0
    reset_after: int = 5
    moving_mps: float = 0.2
    lost_after_s: float = 3.0
    spacing_m: float = 0.2
    path_length_m: float = 60.0


@dataclass
class TrackStats:
    updates: int = 0
    rejected: int = 0
    resets: int = 0


@dataclass
class LeaderTrack:
    config: TrackConfig = field(default_factory=TrackConfig)
    x: np.ndarray | None = None  # [px, py, vx, vy]
    P: np.ndarray = field(default_factory=lambda: np.eye(4))
    t_ns: int = 0
    last_seen_ns: int | None = None
    heading: float | None = None
    stats: TrackStats = field(default_factory=TrackStats)
    crumbs: deque = field(default_factory=deque)  # (x, y, t_ns)
    _misses: int = 0

    @property
    def alive(self) -> bool:
        return self.x is not None

    def predict(self, t_ns: int) -> None:
        if self.x is None:
            return
        dt = max(0.0, (t_ns - self.t_ns) / 1e9)
        F = np.eye(4)
        F[0, 2] = F[1, 3] = dt
        q = self.config.accel_sigma_mps2 ** 2
        G = np.array([[dt * dt / 2, 0], [0, dt * dt / 2], [dt, 0], [0, dt]])
        self.x = F @ self.x
        self.P = F @ self.P @ F.T + q * G @ G.T
        self.t_ns = max(self.t_ns, t_ns)
        if self.last_seen_ns is not None and (t_ns - self.last_seen_ns) / 1e9 > self.config.lost_after_s:
            self.x = None  # lost: the next measurement starts a new track

    def measurement_cov(self, range_m: float, los_yaw: float) -> np.ndarray:
        c = self.config
        s_long = c.sigma_floor_m + c.sigma_long_m * range_m ** 2
        s_lat = c.sigma_floor_m + c.sigma_lat_ratio * range_m
        R = np.array([[math.cos(los_yaw), -math.sin(los_yaw)], [math.sin(los_yaw), math.cos(los_yaw)]])
        return R @ np.diag([s_long ** 2, s_lat ** 2]) @ R.T

    def update(self, t_ns: int, xy: np.ndarray, range_m: float, los_yaw: float) -> bool:
        """Fuse one world-frame measurement; False if it was gated out."""
        Rm = self.measurement_cov(range_m, los_yaw)
        if self.x is None:
            self._start(t_ns, xy, Rm)
            return True
        self.predict(t_ns)
        if self.x is None:
            self._start(t_ns, xy, Rm)
            return True
        H = np.eye(2, 4)
        S = H @ self.P @ H.T + Rm
        r = xy - H @ self.x
        if float(r @ np.linalg.solve(S, r)) > self.config.gate_sigma ** 2:
            self.stats.rejected += 1
            self._misses += 1
            if self._misses >= self.config.reset_after:
                self.stats.resets += 1
                self._start(t_ns, xy, Rm)
                return True
            return False
        K = self.P @ H.T @ np.linalg.inv(S)
        self.x = self.x + K @ r
        self.P = (np.eye(4) - K @ H) @ self.P
        self._seen(t_ns)
        return True

    def _start(self, t_ns: int, xy: np.ndarray, Rm: np.ndarray) -> None:
        self.x = np.array([xy[0], xy[1], 0.0, 0.0])
        self.P = np.zeros((4, 4))
        self.P[:2, :2] = Rm
        self.P[2:, 2:] = np.eye(2) * 1.0  # up to ~1 m/s either way
        self.t_ns = t_ns
        self.crumbs.clear()
        self._seen(t_ns)

    def _seen(self, t_ns: int) -> None:
        self.stats.updates += 1
        self._misses = 0
        self.last_seen_ns = t_ns
        assert self.x is not None
        if self.speed() > self.config.moving_mps:
            self.heading = math.atan2(self.x[3], self.x[2])
        self._crumb(t_ns)

    def speed(self) -> float:
        return math.nan if self.x is None else float(math.hypot(self.x[2], self.x[3]))

    def _crumb(self, t_ns: int) -> None:
        assert self.x is not None
        px, py = float(self.x[0]), float(self.x[1])
        if self.crumbs and math.hypot(px - self.crumbs[-1][0], py - self.crumbs[-1][1]) < self.config.spacing_m:
            return
        self.crumbs.append((px, py, t_ns))
        # at most path_length_m of path: the spacing bounds the count
        while len(self.crumbs) > int(self.config.path_length_m / self.config.spacing_m) + 1 or \
                self._path_length() > self.config.path_length_m:
            self.crumbs.popleft()

    def _path_length(self) -> float:
        if len(self.crumbs) < 2:
            return 0.0
        a = np.asarray([(c[0], c[1]) for c in self.crumbs])
        return float(np.hypot(*np.diff(a, axis=0).T).sum())

    def path(self) -> tuple[np.ndarray, np.ndarray]:
        """(points (N, 3) float32 on z = 0, times_ns (N,) int64), oldest first."""
        if not self.crumbs:
            return np.zeros((0, 3), np.float32), np.zeros(0, np.int64)
        a = np.asarray(self.crumbs, dtype=np.float64)
        pts = np.zeros((len(a), 3), np.float32)
        pts[:, :2] = a[:, :2]
        return pts, a[:, 2].astype(np.int64)
