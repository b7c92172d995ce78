"""One camera frame and the follower's pose in, the leader's estimate out (no bus: the
``leader`` component and ``agrihil eval leader`` both run this).

Per frame: the detector's best ``cab_window`` box → :func:`positioning.locate` → the window
centre in base_link (the *measurement*) → into the world with the follower's pose →
:class:`track.LeaderTrack` → the tracked centre back into base_link at the frame's pose, the
leader's heading relative to base_link and its speed (the *estimate*). Without a pose (fusion
not running, no fix yet) the measurement is published as it is, heading and speed NaN.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field

import numpy as np

from agrihil.messages import LeaderEstimate, Pose, RgbdFrame
from agrihil.perception.leader.detector import Detection, Detector, cab_windows
from agrihil.perception.leader.positioning import Position, locate
from agrihil.perception.leader.track import LeaderTrack, TrackConfig


def wrap(a: float) -> float:
    return (a + math.pi) % (2 * math.pi) - math.pi


@dataclass
class FrameResult:
    estimate: LeaderEstimate
    measurement: Position | None  # the raw window centre in base_link, this frame
    detection: Detection | None
    detect_ms: float


@dataclass
class EstimatorStats:
    frames: int = 0
    detected: int = 0
    no_depth: int = 0
    no_pose: int = 0
    detect_ms: list[float] = field(default_factory=list)


class LeaderEstimator:
    def __init__(self, detector: Detector, mount: Pose, shrink: float = 0.5,
                 track: TrackConfig | None = None) -> None:
        self.detector = detector
        self.mount = mount
        self.shrink = shrink
        self.track = LeaderTrack(track or TrackConfig())
        self.stats = EstimatorStats()
        self._z = math.nan

    def process(self, frame: RgbdFrame, pose: Pose | None) -> FrameResult:
        s = self.stats
        s.frames += 1
        mount = frame.mount if frame.mount != Pose() else self.mount
        t0 = time.perf_counter()
        dets = cab_windows(self.detector.detect(frame))
        ms = (time.perf_counter() - t0) * 1e3
        s.detect_ms.append(ms)
        det = max(dets, key=lambda d: d.score) if dets else None
        meas = locate(frame.depth, det, frame.intrinsics, mount, self.shrink) if det else None
        if det is not None and meas is None:
            s.no_depth += 1
        t = frame.stamp_ns
        if pose is None:
            s.no_pose += 1
            return FrameResult(self._untracked(t, meas), meas, det, ms)
        accepted = False
        if meas is not None:
            self._z = meas.base[2]
            xy = self._to_world(np.array(meas.base[:2]), pose)
            rng = math.hypot(*meas.base[:2])
            los = pose.yaw + math.atan2(meas.base[1], meas.base[0])
            accepted = self.track.update(t, xy, rng, los)
        else:
            self.track.predict(t)
        if accepted:
            s.detected += 1
        return FrameResult(self._tracked(t, pose, accepted), meas, det, ms)

    @staticmethod
    def _to_world(p: np.ndarray, pose: Pose) -> np.ndarray:
        c, sn = math.cos(pose.yaw), math.sin(pose.yaw)
        return np.array([pose.x + c * p[0] - sn * p[1], pose.y + sn * p[0] + c * p[1]])

    def _since(self, t_ns: int) -> float:
        seen = self.track.last_seen_ns
        return math.inf if seen is None else max(0.0, (t_ns - seen) / 1e9)

    def _untracked(self, t_ns: int, meas: Position | None) -> LeaderEstimate:
        if meas is None:
            return LeaderEstimate(t_ns, False, seconds_since_seen=self._since(t_ns))
        self.track.last_seen_ns = t_ns
        self.stats.detected += 1
        return LeaderEstimate(t_ns, True, meas.base, seconds_since_seen=0.0)

    def _tracked(self, t_ns: int, pose: Pose, detected: bool) -> LeaderEstimate:
        tr = self.track
        if tr.x is None:
            return LeaderEstimate(t_ns, False, seconds_since_seen=self._since(t_ns))
        d = tr.x[:2] - (pose.x, pose.y)
        c, sn = math.cos(pose.yaw), math.sin(pose.yaw)
        pos = (float(c * d[0] + sn * d[1]), float(-sn * d[0] + c * d[1]), float(self._z))
        heading = wrap((tr.heading if tr.heading is not None else pose.yaw) - pose.yaw)
        return LeaderEstimate(t_ns, detected, pos, heading, tr.speed(), self._since(t_ns))
