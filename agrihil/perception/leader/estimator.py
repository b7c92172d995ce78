"""One camera frame and the follower's pose in, the leader's estimate out (no bus: the
``leader`` component and ``agrihil eval leader`` both run this).

Per frame: the detector's best ``cab_window`` box → :func:`positioning.locate` → the window
centre in base_link (the *measurement*) → into the world with the follower's pose →
:class:`track.LeaderTrack`. The estimate holds the measurement (the track's prediction, back
in base_link, while the leader is not seen), the heading relative to base_link (the
detector's, where it measures one — the depth detector's rear face —, else the track's) and
the track's speed. Without a pose (fusion
not running, no fix yet) the measurement is published as it is, heading and speed NaN.
"""

from __future__ import annotations

import dataclasses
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
    jumps: int = 0
    detect_ms: list[float] = field(default_factory=list)


class LeaderEstimator:
    """``max_jump_m`` + ``max_rel_speed_mps``·dt bounds how far the window may move in base_link
    between two measurements less than a second apart; a farther one is another object (a
    false detection), counted in ``stats.jumps`` and not published as the leader."""

    def __init__(self, detector: Detector, mount: Pose, shrink: float = 0.5,
                 track: TrackConfig | None = None, max_jump_m: float = 0.5,
                 max_rel_speed_mps: float = 3.0) -> None:
        self.detector = detector
        self.mount = mount
        self.shrink = shrink
        self.track = LeaderTrack(track or TrackConfig())
        self.stats = EstimatorStats()
        self.max_jump_m = max_jump_m
        self.max_rel_speed_mps = max_rel_speed_mps
        self._z = math.nan
        self._last: tuple[int, tuple[float, float, float]] | None = None
        self.last_seen_ns: int | None = None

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
        seen = meas is not None and self._plausible(t, meas)
        if seen:
            assert meas is not None
            s.detected += 1
            self.last_seen_ns = t
            self._last = (t, meas.base)
            self._z = meas.base[2]
        if pose is None:
            s.no_pose += 1
        elif seen:
            assert meas is not None
            rel = (meas.base[0] - mount.x, meas.base[1] - mount.y)  # from the camera
            self.track.update(t, self._to_world(np.array(meas.base[:2]), pose), math.hypot(*rel),
                              pose.yaw + math.atan2(rel[1], rel[0]))
        else:
            self.track.predict(t)
        est = self._estimate(t, pose, meas if seen else None)
        if seen and det is not None and det.yaw_rad is not None:
            est = dataclasses.replace(est, heading_rad=det.yaw_rad)  # seen beats tracked
        return FrameResult(est, meas, det, ms)

    def _plausible(self, t_ns: int, meas: Position) -> bool:
        if self._last is None:
            return True
        dt = (t_ns - self._last[0]) / 1e9
        if dt > 1.0:
            return True
        jump = math.hypot(meas.base[0] - self._last[1][0], meas.base[1] - self._last[1][1])
        if jump <= self.max_jump_m + self.max_rel_speed_mps * dt:
            return True
        self.stats.jumps += 1
        return False

    @staticmethod
    def _to_world(p: np.ndarray, pose: Pose) -> np.ndarray:
        c, sn = math.cos(pose.yaw), math.sin(pose.yaw)
        return np.array([pose.x + c * p[0] - sn * p[1], pose.y + sn * p[0] + c * p[1]])

    def _estimate(self, t_ns: int, pose: Pose | None, meas: Position | None) -> LeaderEstimate:
        """This frame's measurement where there is one: it is relative to the camera, and the
        track's world positions carry fusion's yaw noise (0.2° is 3 cm at 10 m); the track's
        prediction while the leader is not seen; heading and speed from the track."""
        since = math.inf if self.last_seen_ns is None else max(0.0, (t_ns - self.last_seen_ns) / 1e9)
        tr = self.track
        if pose is None or tr.x is None:
            if meas is None:
                return LeaderEstimate(t_ns, False, seconds_since_seen=since)
            return LeaderEstimate(t_ns, True, meas.base, seconds_since_seen=0.0)
        if meas is not None:
            pos = meas.base
        else:
            d = tr.x[:2] - (pose.x, pose.y)
            c, sn = math.cos(pose.yaw), math.sin(pose.yaw)
            pos = (float(c * d[0] + sn * d[1]), float(-sn * d[0] + c * d[1]), float(self._z))
        heading = wrap((tr.heading if tr.heading is not None else pose.yaw) - pose.yaw)
        return LeaderEstimate(t_ns, meas is not None, pos, heading, tr.speed(), since)
