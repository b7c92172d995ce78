"""The ``leader`` pipeline on the bus: camera frames and fusion's pose in, the leader out.

Subscribes ``/fusion/sync/<camera>/rgbd`` (clock-synced frames) and ``/fusion/pose``;
publishes, per frame:

- ``/leader``: LeaderEstimate in base_link (cab rear-window centre, heading relative to
  base_link, speed, ``seconds_since_seen``; ``detected`` false while the leader is not seen);
- ``/leader/path``: PointCloud, ``frame_id`` ``world`` (fusion's pose frame), ``points``
  (N, 3) float32 where the window centre was, on z = 0, oldest first, ≥ 0.2 m apart, at most
  the last 60 m, ``times_ns`` per point (stack time); empty until the leader is tracked;
- ``/diagnostics`` once a second: frames, detections, rejected measurements, detector time.

Fusion's pose lags the camera (its reorder queue holds inputs ~0.15 s): a frame newer than
the last pose is placed by extrapolating that pose with its own body velocities (at most
``max_extrapolate_s``), not by holding it still.
"""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np

from agrihil.config import LeaderConfig
from agrihil.fusion.buffers import PoseBuffer
from agrihil.messages import DiagnosticLevel, PointCloud, Pose, PoseEstimate, RgbdFrame, rpy_from_quat
from agrihil.perception.leader.depth_detector import DepthDetector
from agrihil.perception.leader.detector import Detector
from agrihil.perception.leader.estimator import LeaderEstimator
from agrihil.perception.leader.marker_detector import MarkerConfig, MarkerDetector
from agrihil.perception.leader.yolo_onnx import YoloConfig, YoloOnnxDetector
from agrihil.runtime import Component

LEADER_TOPIC = "/leader"
PATH_TOPIC = "/leader/path"
POSE_TOPIC = "/fusion/pose"

def _learned(cfg: LeaderConfig) -> Detector:
    """The shipped window network (or a ``.pt`` checkpoint of it); a ``.onnx`` model is a
    user's YOLOv5/v8 network."""
    if cfg.model is not None and cfg.model.lower().endswith(".onnx"):
        return YoloOnnxDetector(cfg.model, YoloConfig(cfg.input_size, cfg.layout, cfg.window_class,
                                                      cfg.tractor_class, cfg.score_threshold))
    from agrihil.perception.leader.window_detector import WindowDetector

    return WindowDetector(cfg.model, cfg.score_threshold, cfg.runtime)


def _marker(cfg: LeaderConfig) -> Detector:
    return MarkerDetector(MarkerConfig(cfg.marker_dictionary, cfg.marker_grid, cfg.marker_size_m,
                                       cfg.marker_gap_m))


DETECTORS: dict[str, Callable[[LeaderConfig], Detector]] = {
    "depth": lambda cfg: DepthDetector(),
    "learned": _learned,
    "marker": _marker,
}


def make_detector(config: LeaderConfig | str) -> Detector:
    """The detector the vehicle's ``leader`` section names (or a bare name with defaults)."""
    cfg = LeaderConfig(detector=config) if isinstance(config, str) else config
    if cfg.detector not in DETECTORS:
        raise ValueError(f"leader detector {cfg.detector!r}: expected one of "
                         f"{', '.join(sorted(DETECTORS))}")
    return DETECTORS[cfg.detector](cfg)


class PoseTrail:
    """Poses by time: interpolated inside the buffer, extrapolated a little past its end."""

    def __init__(self, max_extrapolate_s: float = 0.5) -> None:
        self.buffer = PoseBuffer(max_age_s=10.0, max_extrapolate_s=0.0)
        self.last: PoseEstimate | None = None
        self.max_extrapolate_ns = int(max_extrapolate_s * 1e9)

    def add(self, est: PoseEstimate) -> None:
        self.buffer.add_estimate(est)
        self.last = est

    def at(self, t_ns: int) -> Pose | None:
        last = self.last
        if last is None:
            return None
        dt_ns = t_ns - last.stamp_ns
        if dt_ns <= 0:
            return self.buffer.pose_at(t_ns)
        if dt_ns > self.max_extrapolate_ns:
            return None
        dt = dt_ns / 1e9
        r, p, y = rpy_from_quat(last.orientation)
        v = last.linear_velocity or (0.0, 0.0, 0.0)
        w = last.angular_velocity or (0.0, 0.0, 0.0)
        yaw_mid = y + w[2] * dt / 2
        c, s = math.cos(yaw_mid), math.sin(yaw_mid)
        x0, y0, z0 = last.position
        return Pose(x0 + (c * v[0] - s * v[1]) * dt, y0 + (s * v[0] + c * v[1]) * dt, z0, r, p,
                    y + w[2] * dt)


class LeaderComponent(Component):
    def __init__(self, rgbd_topic: str, mount: Pose, detector: LeaderConfig | str = "depth", *,
                 name: str = "leader", out_topic: str = LEADER_TOPIC,
                 path_topic: str = PATH_TOPIC) -> None:
        super().__init__(name)
        self.rgbd_topic = rgbd_topic
        self.out_topic = out_topic
        self.path_topic = path_topic
        self.estimator = LeaderEstimator(make_detector(detector), mount)
        self.poses = PoseTrail()
        self._last_report_ns: int | None = None

    def on_start(self) -> None:
        self.subscribe(POSE_TOPIC, self.poses.add)
        self.subscribe(self.rgbd_topic, self.on_frame)

    def on_frame(self, frame: RgbdFrame) -> None:
        r = self.estimator.process(frame, self.poses.at(frame.stamp_ns))
        self.publish(self.out_topic, r.estimate)
        pts, times = self.estimator.track.path()
        self.publish(self.path_topic, PointCloud(frame.stamp_ns, "world", pts, times_ns=times))
        self._maybe_report(frame.stamp_ns)

    def _maybe_report(self, t_ns: int) -> None:
        if self._last_report_ns is not None and t_ns - self._last_report_ns < 1_000_000_000:
            return
        self._last_report_ns = t_ns
        s, tr = self.estimator.stats, self.estimator.track.stats
        ms = s.detect_ms[-30:]
        self.report(DiagnosticLevel.OK if s.detected else DiagnosticLevel.WARN,
                    "leader tracked" if s.detected else "leader not seen yet",
                    frames_count=s.frames, detected_count=s.detected,
                    rejected_count=tr.rejected, track_resets_count=tr.resets,
                    no_depth_count=s.no_depth, no_pose_count=s.no_pose, jumps_count=s.jumps,
                    detect_time_ms=round(float(np.mean(ms)), 2) if ms else math.nan)
        del s.detect_ms[:-30]
