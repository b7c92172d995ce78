"""Test-only stand-in for the leader perception (issue 17): the simulator's truth as detections.

``LeaderTruthAdapter`` turns ``/truth/leader`` (the cab rear-window centre in the follower's
true base_link, the leader's speed) plus the follower's ``/fusion/pose`` into what the
contract of issue 19 says the leader pipeline publishes:

- ``LeaderEstimate`` on ``/leader`` (base_link), one per truth sample (10 Hz; the camera
  pipeline publishes at its frame rate);
- the breadcrumb ``PointCloud`` on ``/leader/path``: frame ``world`` (fusion's), the window
  centre on the z = 0 plane, oldest first, points ≥ 0.2 m apart, at most the last 60 m,
  ``times_ns`` per point. A point is placed with fusion's pose *at the sample's stamp*
  (interpolated once fusion has passed it, as a real track would), so the path carries
  fusion's error as the real one will; poses flagged ``degraded`` place no points.

Options: ``sigma_m`` Gaussian noise on x and y of each detection and ``speed_sigma_mps`` on
its speed (from the run's seed, so runs stay deterministic); ``lost_from_s``/``lost_until_s``: the leader
unseen (``detected=False``, ``seconds_since_seen`` counting, no new path points).

At merge the real detector replaces :func:`leader_perception` (one line in the tests).
"""

from __future__ import annotations

import math
from collections import deque

import numpy as np

from agrihil.messages import LeaderEstimate, PointCloud, PoseEstimate, rpy_from_quat
from agrihil.runtime import Component

SPACING_M = 0.2
KEEP_M = 60.0


class LeaderTruthAdapter(Component):
    def __init__(self, *, sigma_m: float = 0.0, speed_sigma_mps: float = 0.0,
                 lost_from_s: float | None = None, lost_until_s: float = math.inf,
                 name: str = "leader_truth") -> None:
        super().__init__(name)
        self.sigma_m = sigma_m
        self.speed_sigma = speed_sigma_mps
        self.lost = (None if lost_from_s is None
                     else (int(lost_from_s * 1e9), int(min(lost_until_s, 1e9) * 1e9)))
        self.rng = np.random.default_rng(0)  # replaced by the run's own at start
        self.poses: deque[tuple[int, float, float, float]] = deque(maxlen=200)
        self.pending: deque[tuple[int, float, float]] = deque()
        self.points: list[tuple[float, float]] = []
        self.times: list[int] = []
        self.last_seen_ns: int | None = None

    def on_start(self) -> None:
        self.rng = self.runtime.rng(self.name)
        self.subscribe("/truth/leader", self.on_truth)
        self.subscribe("/fusion/pose", self.on_pose)

    def _hidden(self, t_ns: int) -> bool:
        return self.lost is not None and self.lost[0] <= t_ns < self.lost[1]

    def on_truth(self, m: LeaderEstimate) -> None:
        if not m.detected or self._hidden(m.stamp_ns):
            since = (math.inf if self.last_seen_ns is None
                     else (m.stamp_ns - self.last_seen_ns) / 1e9)
            self.publish("/leader", LeaderEstimate(m.stamp_ns, False, seconds_since_seen=since))
            return
        x, y = m.position[0], m.position[1]
        if self.sigma_m > 0:
            x, y = (float(v) for v in np.array([x, y]) + self.rng.normal(0.0, self.sigma_m, 2))
        speed = m.speed_mps + (float(self.rng.normal(0.0, self.speed_sigma)) if self.speed_sigma else 0.0)
        self.last_seen_ns = m.stamp_ns
        self.publish("/leader", LeaderEstimate(m.stamp_ns, True, (x, y, m.position[2]),
                                               m.heading_rad, speed, 0.0))
        self.pending.append((m.stamp_ns, x, y))
        self._place()

    def on_pose(self, m: PoseEstimate) -> None:
        yaw = rpy_from_quat(m.orientation)[2]
        if m.degraded or (self.poses and m.stamp_ns <= self.poses[-1][0]):
            return  # a degraded pose (no RTK yet, heading unsettled) would bend the path
        self.poses.append((m.stamp_ns, m.position[0], m.position[1], yaw))
        self._place()

    def _pose_at(self, t_ns: int) -> tuple[float, float, float] | None:
        ps = self.poses
        if not ps or t_ns > ps[-1][0] or t_ns < ps[0][0]:
            return None
        for (t0, x0, y0, a0), (t1, x1, y1, a1) in zip(ps, list(ps)[1:]):
            if t0 <= t_ns <= t1:
                f = (t_ns - t0) / max(t1 - t0, 1)
                da = (a1 - a0 + math.pi) % (2 * math.pi) - math.pi
                return x0 + f * (x1 - x0), y0 + f * (y1 - y0), a0 + f * da
        return ps[-1][1:]

    def _place(self) -> None:
        """Samples whose pose fusion has reached become path points; publish if any did."""
        added = False
        while self.pending and self.poses and self.pending[0][0] <= self.poses[-1][0]:
            t, bx, by = self.pending.popleft()
            pose = self._pose_at(t)
            if pose is None:
                continue  # older than the pose history: dropped
            px, py, yaw = pose
            c, s = math.cos(yaw), math.sin(yaw)
            wx, wy = px + c * bx - s * by, py + s * bx + c * by
            if self.points and math.hypot(wx - self.points[-1][0], wy - self.points[-1][1]) < SPACING_M:
                continue
            self.points.append((wx, wy))
            self.times.append(t)
            added = True
        if added:
            self._trim()
            pts = np.zeros((len(self.points), 3), np.float32)
            pts[:, :2] = self.points
            self.publish("/leader/path", PointCloud(self.now_ns(), "world", pts,
                                                    times_ns=np.array(self.times, np.int64)))

    def _trim(self) -> None:
        p = np.array(self.points)
        if len(p) < 2:
            return
        back = np.concatenate([[0.0], np.cumsum(np.hypot(*np.diff(p[::-1], axis=0).T))])
        n = int(np.searchsorted(back, KEEP_M, side="right"))
        if n < len(p):
            self.points, self.times = self.points[-n:], self.times[-n:]


def leader_perception(**options: float) -> list[Component]:
    """The leader pipeline of these tests; the real detector (issue 17) replaces this line."""
    return [LeaderTruthAdapter(**options)]  # type: ignore[arg-type]
