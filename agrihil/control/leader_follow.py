"""Leader following (issue 19, seed 004): steer along the leader's breadcrumb path, keep a gap.

Inputs (contracts of issue 19): ``LeaderEstimate`` on ``/leader`` (base_link), the breadcrumb
``PointCloud`` on ``/leader/path`` (world frame = fusion's, oldest point first) and the
follower's own pose on ``/fusion/pose``. Output: ``SteeringCommand`` with source ``leader``
on a topic given to the component (``/control/request``, where the safety supervisor takes it),
at once for every camera frame's path and at ``rate_hz`` between frames.

- **Steering**: pure pursuit on the breadcrumb path (smoothed, :func:`smooth_path`), not on
  the leader itself: aiming at the leader 8 m ahead turns as soon as the leader turns, and
  so cuts every corner the follower has not reached yet. The goal point is ``lookahead_m``
  of arc length past the follower's nearest point on the path; curvature
  κ = 2·y_g / (x_g² + y_g²) in base_link (REP-103, y left), which on a path of constant
  curvature is exactly that curvature, so arcs are tracked without offset. The Ackermann
  angle is δ = atan(L·κ) (``drive.ackermann_steer_angle``: ω = v·κ), clipped to the
  steering limit. The fusion pose lags the clock by its reorder delay (0.15 s), so it is
  carried forward to now with its own body velocities before the path is read.
- **Gap**: the straight distance from base_link to the leader's cab rear-window centre (what
  seed 004 measures). v = v_leader + k·(gap − gap_set), clipped to [0, max speed] and to the
  braking curve v ≤ √(2·a_brake·(gap − min_gap)), so the follower can always stop before the
  minimum gap; at or below the minimum gap it stops, and behind a standing leader it stops
  once the law asks less than 5 cm/s (instead of creeping up on the gap for ever).
- **Stops**: the leader standing still ends in a stop by the gap law itself; a leader unseen
  longer than ``leader_lost_s`` (or farther than ``max_gap_m``, beyond reliable stereo range)
  ramps the speed to zero at ``a_brake`` while still steering along the known path. During a
  shorter dropout the last speed is held.

``leader_kpis`` (arrays) and ``leader_kpis_from_truth`` (the simulator's truth messages, for
``agrihil demo``) score a run: gap error RMS and lateral error RMS to the leader's true path.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from agrihil.config import Vehicle
from agrihil.messages import (
    DiagnosticLevel,
    LeaderEstimate,
    PointCloud,
    PoseEstimate,
    SteeringCommand,
    rpy_from_quat,
)
from agrihil.runtime import Component

SOURCE = "leader"
STANDSTILL_MPS = 0.05  # below this, with the leader standing too, the follower stands


@dataclass(frozen=True)
class FollowParams:
    """Controller settings; :meth:`from_vehicle` takes them from the vehicle config."""

    gap_m: float = 8.0
    min_gap_m: float = 4.0
    max_gap_m: float = 20.0
    lookahead_m: float = 2.0
    gap_gain_per_s: float = 0.5
    max_speed_mps: float = 1.0
    brake_mps2: float = 0.3
    lost_timeout_s: float = 1.0
    wheelbase_m: float = 1.95
    max_steer_rad: float = math.radians(35.0)

    @classmethod
    def from_vehicle(cls, v: Vehicle) -> FollowParams:
        c = v.control
        max_speed = v.drive.max_speed_mps if v.drive else cls.max_speed_mps
        # brake well inside the drive's acceleration limit, so the braking curve is kept
        brake = 0.6 * v.drive.max_accel_mps2 if v.drive else cls.brake_mps2
        return cls(gap_m=c.follow_gap_m, min_gap_m=c.stop_gap_m, max_gap_m=c.max_gap_m,
                   lookahead_m=c.lookahead_m, max_speed_mps=max_speed, brake_mps2=brake,
                   lost_timeout_s=c.leader_lost_s,
                   wheelbase_m=v.dimensions.wheelbase_m or cls.wheelbase_m,
                   max_steer_rad=math.radians(v.dimensions.max_steer_deg or 35.0))


# --------------------------------------------------------------------------- geometry


def to_base(points_xy: np.ndarray, x: float, y: float, yaw: float) -> np.ndarray:
    """World points (N, 2) into the frame of a pose (x, y, yaw): x forward, y left."""
    c, s = math.cos(yaw), math.sin(yaw)
    d = np.asarray(points_xy, float)[:, :2] - (x, y)
    return np.stack([c * d[:, 0] + s * d[:, 1], -s * d[:, 0] + c * d[:, 1]], 1)


@dataclass(frozen=True)
class Projection:
    """Where a point projects onto a polyline."""

    segment: int  # index of the segment's first vertex
    s_m: float  # arc length of the foot point from the first vertex
    lateral_m: float  # signed distance, + when the point lies left of the path
    interior: bool  # False when the foot point is clamped to an end of the path


def project(path_xy: np.ndarray, point: tuple[float, float] = (0.0, 0.0)) -> Projection:
    """The nearest point of ``path_xy`` (N ≥ 2, in order) to ``point``."""
    p = np.asarray(path_xy, float)[:, :2]
    a, d = p[:-1], np.diff(p, axis=0)
    L2 = np.maximum((d * d).sum(1), 1e-12)
    q = np.asarray(point, float) - a
    t = np.clip((q * d).sum(1) / L2, 0.0, 1.0)
    foot = a + t[:, None] * d
    dist2 = ((np.asarray(point, float) - foot) ** 2).sum(1)
    k = int(np.argmin(dist2))
    seg_len = np.sqrt(L2)
    s = float(seg_len[:k].sum() + t[k] * seg_len[k])
    cross = d[k, 0] * q[k, 1] - d[k, 1] * q[k, 0]
    lateral = math.copysign(math.sqrt(float(dist2[k])), cross) if cross else 0.0
    interior = not ((k == 0 and t[k] <= 0.0) or (k == len(d) - 1 and t[k] >= 1.0))
    return Projection(k, s, lateral, interior)


def point_at(path_xy: np.ndarray, s_m: float) -> np.ndarray:
    """The point at arc length ``s_m`` along ``path_xy`` (clamped to its ends)."""
    p = np.asarray(path_xy, float)[:, :2]
    s = np.concatenate([[0.0], np.cumsum(np.hypot(*np.diff(p, axis=0).T))])
    return np.array([np.interp(s_m, s, p[:, 0]), np.interp(s_m, s, p[:, 1])])


def smooth_path(points_xy: np.ndarray, step_m: float = 0.25, window_m: float = 2.0) -> np.ndarray:
    """The path resampled every ``step_m`` of arc length and smoothed by a quadratic
    Savitzky–Golay filter over ``window_m`` (scipy): the breadcrumb carries the detector's
    noise and the follower's heading noise times the gap (0.01 rad × 8 m ≈ 8 cm), and a
    quadratic fit keeps the curvature a moving average would flatten. Shorter paths come
    back resampled only."""
    p = np.asarray(points_xy, float)[:, :2]
    if len(p) < 2:
        return p
    s = np.concatenate([[0.0], np.cumsum(np.hypot(*np.diff(p, axis=0).T))])
    if s[-1] < step_m:
        return p
    u = np.linspace(0.0, s[-1], int(s[-1] / step_m) + 1)
    q = np.stack([np.interp(u, s, p[:, 0]), np.interp(u, s, p[:, 1])], 1)
    n = int(window_m / step_m) | 1
    if len(q) < n:
        return q
    # imported here: scipy.signal costs ~2 s of import, which every process that imports the
    # stack (record, replay, a batch worker) would pay without ever following a leader
    from scipy.signal import savgol_filter

    return savgol_filter(q, n, 2, axis=0, mode="interp")


def goal_point(path_base: np.ndarray, lookahead_m: float) -> np.ndarray | None:
    """Pure pursuit's goal in base_link: ``lookahead_m`` along the path past the nearest
    point (the path's end when it is shorter); None when the goal is not ahead."""
    if len(path_base) == 0:
        return None
    if len(path_base) == 1:
        g = np.asarray(path_base[0, :2], float)
    else:
        g = point_at(path_base, project(path_base).s_m + lookahead_m)
    return g if g[0] > 1e-3 else None


def pursuit_curvature(goal_base: np.ndarray) -> float:
    """Curvature of the arc from base_link (heading +x) through the goal: κ = 2y / d²."""
    x, y = float(goal_base[0]), float(goal_base[1])
    return 2.0 * y / max(x * x + y * y, 1e-9)


def gap_speed(gap_m: float, leader_speed_mps: float, p: FollowParams) -> float:
    """Speed for a gap: the leader's speed fed forward plus a proportional correction,
    within [0, max] and under the braking curve that ends at the minimum gap."""
    room = gap_m - p.min_gap_m
    if room <= 0.0:
        return 0.0
    v = leader_speed_mps + p.gap_gain_per_s * (gap_m - p.gap_m)
    v = min(v, math.sqrt(2.0 * p.brake_mps2 * room), p.max_speed_mps)
    if v < STANDSTILL_MPS and leader_speed_mps < STANDSTILL_MPS:
        return 0.0  # the proportional law's creeping tail behind a standing leader: stop
    return max(0.0, v)


def ramp_down(v: float, brake_mps2: float, dt_s: float) -> float:
    return max(0.0, v - brake_mps2 * dt_s)


def steer_for(kappa: float, p: FollowParams) -> tuple[float, float]:
    """(steering angle, the curvature it gives) with the angle clipped to the limit."""
    delta = max(-p.max_steer_rad, min(p.max_steer_rad, math.atan(p.wheelbase_m * kappa)))
    return delta, math.tan(delta) / p.wheelbase_m


def predict_pose(pose: PoseEstimate, now_ns: int) -> tuple[float, float, float]:
    """(x, y, yaw) of the pose carried forward to ``now_ns`` with its body velocities."""
    yaw = rpy_from_quat(pose.orientation)[2]
    x, y = pose.position[0], pose.position[1]
    dt = max(0.0, (now_ns - pose.stamp_ns) / 1e9)
    v = pose.linear_velocity[0] if pose.linear_velocity else 0.0
    w = pose.angular_velocity[2] if pose.angular_velocity else 0.0
    mid = yaw + 0.5 * w * dt
    return x + v * dt * math.cos(mid), y + v * dt * math.sin(mid), yaw + w * dt


# --------------------------------------------------------------------------- component


class LeaderFollowComponent(Component):
    """``/leader`` + ``/leader/path`` + ``/fusion/pose`` → ``SteeringCommand`` (source leader).

    ``state`` says why it commands what it does: ``waiting`` (no trusted pose or leader yet),
    ``following``, ``dropout`` (leader unseen, within the timeout), ``lost``, ``too_far``;
    each change is reported as a Diagnostic.
    """

    def __init__(self, vehicle: Vehicle, output_topic: str = "/control/request",
                 rate_hz: float = 20.0, name: str = "leader_follow",
                 params: FollowParams | None = None) -> None:
        super().__init__(name)
        self.p = params or FollowParams.from_vehicle(vehicle)
        self.output_topic = output_topic
        self.rate_hz = rate_hz
        self.leader: LeaderEstimate | None = None
        self.path: np.ndarray = np.zeros((0, 2))
        self.pose: PoseEstimate | None = None
        self.speed = 0.0  # last commanded
        self.delta = 0.0
        self.state = "waiting"
        self._last_ns: int | None = None  # when the last command went out

    def on_start(self) -> None:
        self.subscribe("/leader", self.on_leader)
        self.subscribe("/leader/path", self.on_path)
        self.subscribe("/fusion/pose", self.on_pose)
        self.every(1.0 / self.rate_hz, self.tick)

    def on_leader(self, m: LeaderEstimate) -> None:
        self.leader = m

    def on_path(self, m: PointCloud) -> None:
        if m.frame_id != "world":
            self.report(DiagnosticLevel.WARN, f"/leader/path: frame_id {m.frame_id!r}, "
                        "expected 'world'; path ignored")
            return
        self.path = smooth_path(m.points)
        # the leader pipeline publishes a frame's /leader, then its path: steer on that frame
        # at once rather than at the next tick (up to one period, 50 ms at 20 Hz, of latency)
        if self.leader is not None and self.leader.stamp_ns == m.stamp_ns:
            self.tick()

    def on_pose(self, m: PoseEstimate) -> None:
        # wait for the first trusted pose; later degraded ones (a GNSS outage) are kept, as
        # the path was laid with the same drifting pose and stays consistent with it
        if self.pose is not None or not m.degraded:
            self.pose = m

    def _unseen_s(self, now: int) -> float:
        le = self.leader
        if le is None:
            return math.inf
        age = (now - le.stamp_ns) / 1e9
        return age if le.detected else le.seconds_since_seen + age

    def _speed(self, now: int, dt: float) -> tuple[float, str]:
        le, p = self.leader, self.p
        unseen = self._unseen_s(now)
        if le is None:
            return 0.0, "waiting"
        if unseen > p.lost_timeout_s:
            return ramp_down(self.speed, p.brake_mps2, dt), "lost"
        if not le.detected:
            return self.speed, "dropout"
        gap = math.hypot(le.position[0], le.position[1])
        if gap > p.max_gap_m:
            return ramp_down(self.speed, p.brake_mps2, dt), "too_far"
        lead_v = le.speed_mps if math.isfinite(le.speed_mps) else 0.0
        return gap_speed(gap, lead_v, p), "following"

    def _steer(self, now: int) -> float:
        """Steering angle from the path, or the last one when there is nothing to pursue."""
        if self.pose is None:
            return self.delta
        x, y, yaw = predict_pose(self.pose, now)
        goal = goal_point(to_base(self.path, x, y, yaw), self.p.lookahead_m) if len(self.path) else None
        if goal is None:
            return self.delta
        return steer_for(pursuit_curvature(goal), self.p)[0]

    def tick(self) -> None:
        now = self.now_ns()
        # ticks come from the timer and from every frame: ramps run on the time since the
        # last command, at most one period
        period = 1.0 / self.rate_hz
        dt = period if self._last_ns is None else min(period, (now - self._last_ns) / 1e9)
        self._last_ns = now
        v, state = self._speed(now, dt) if self.pose is not None else (0.0, "waiting")
        if state != self.state:
            level = DiagnosticLevel.WARN if state in ("lost", "too_far") else DiagnosticLevel.OK
            self.report(level, f"leader following: {self.state} -> {state}", speed_mps=v)
            self.state = state
        self.speed, self.delta = v, self._steer(now)
        kappa = math.tan(self.delta) / self.p.wheelbase_m
        self.publish(self.output_topic, SteeringCommand(
            now, SOURCE, v, v * kappa, steering_angle_rad=self.delta,
            normalized=self.delta / self.p.max_steer_rad))


# --------------------------------------------------------------------------- scoring


def leader_kpis(follower_xy: np.ndarray, gap_m: np.ndarray, leader_track_xy: np.ndarray,
                gap_set_m: float) -> dict[str, float]:
    """Figures of a leader-following run against truth (DESIGN "Figures" names).

    ``follower_xy`` (N, 2): the follower's true base_link positions; ``gap_m`` (N,): the true
    distance from base_link to the leader's cab rear-window centre at the same instants;
    ``leader_track_xy`` (M, 2): the leader's true base_link path in the same frame, in order.
    Lateral error counts only samples whose foot point lies inside the track (a follower still
    short of where the track begins has no error to score)."""
    f = np.asarray(follower_xy, float)
    g = np.asarray(gap_m, float) - gap_set_m
    track = np.asarray(leader_track_xy, float)
    lat = ([pr.lateral_m for pr in (project(track, tuple(q)) for q in f) if pr.interior]
           if len(track) >= 2 else [])  # a leader that never moved drove no path
    return {
        "gap_error_rms_m": float(np.sqrt(np.mean(g * g))) if len(g) else math.nan,
        "gap_error_max_m": float(np.abs(g).max()) if len(g) else math.nan,
        "lateral_error_rms_m": float(np.sqrt(np.mean(np.square(lat)))) if lat else math.nan,
        "lateral_error_max_m": float(np.abs(lat).max()) if lat else math.nan,
        "samples_count": float(len(f)),
    }


def leader_kpis_from_truth(follower: list[PoseEstimate], leader: list[LeaderEstimate],
                           leader_pose: list[PoseEstimate], gap_set_m: float,
                           from_ns: int = 0) -> dict[str, float]:
    """:func:`leader_kpis` from a run's truth messages (``/truth/pose``, ``/truth/leader``,
    ``/truth/leader_pose``), scored from ``from_ns`` on: what ``agrihil demo`` records."""
    le = [m for m in leader if m.stamp_ns >= from_ns and m.detected]
    if not le or not follower or not leader_pose:
        return leader_kpis(np.zeros((0, 2)), np.zeros(0), np.zeros((0, 2)), gap_set_m)
    ft = np.array([p.stamp_ns for p in follower])
    fxy = np.array([p.position[:2] for p in follower], float)
    k = np.clip(np.searchsorted(ft, [m.stamp_ns for m in le]), 0, len(ft) - 1)
    track = np.array([p.position[:2] for p in leader_pose], float)
    keep = np.r_[True, np.hypot(*np.diff(track, axis=0).T) > 1e-6]  # a standing leader repeats
    return leader_kpis(fxy[k], np.array([math.hypot(*m.position[:2]) for m in le]),
                       track[keep], gap_set_m)
