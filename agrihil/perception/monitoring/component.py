"""The ``monitoring`` pipeline on the bus: ``/<camera>/rgbd`` + ``/fusion/pose`` →
``/monitoring/plants``.

Every frame is segmented, measured and tracked (Algorithm 1, dynamic radius with reprojection
by default, seed 002's choice for its monitoring runs). Each tracklet that counts is published
once, when it ends: a PointCloud in the world (points = world position of the object,
intensities = its median visible area m², labels = ``CLASS_CODES`` of its sub-class).

Frames wait (up to ``max_wait_s``) for a pose at or after their stamp: fusion's pose lags real
time by its reorder queue (0.15 s), and a frame measured with the last pose before it — the
buffer holds the pose, it does not extrapolate — puts every mask a vehicle's 0.15 s of travel
off, which reprojection then carries into the match. Frames whose pose never comes are dropped
and counted.
"""

from __future__ import annotations

from collections import deque

import numpy as np

from agrihil.fusion.buffers import PoseBuffer
from agrihil.messages import PointCloud, PoseEstimate, RgbdFrame, camera_optical_to_base
from agrihil.perception.monitoring.measure import FilterConfig, frame_detections
from agrihil.perception.monitoring.segmenter import ClassicalSegmenter, Segmenter
from agrihil.perception.monitoring.tracker import Tracker, TrackerConfig, Tracklet
from agrihil.runtime import Component

POSE_TOPIC = "/fusion/pose"
PLANTS_TOPIC = "/monitoring/plants"
CLASS_CODES = {"crop": 1, "weed": 2, "ripe": 3, "turning": 4}


def pose_matrix(buf: PoseBuffer, t_ns: int) -> np.ndarray | None:
    """4×4 base_link in the world at ``t_ns`` (interpolated), None outside the buffer."""
    p, R, ok = buf.interpolate(np.array([t_ns]))
    if not ok[0]:
        return None
    m = np.eye(4)
    m[:3, :3], m[:3, 3] = R[0], p[0]
    return m


def tracklet_cloud(stamp_ns: int, tracks: list[Tracklet]) -> PointCloud:
    pts = np.array([np.median([d.world_xyz for d in t.detections], axis=0) for t in tracks],
                   np.float32).reshape(-1, 3)
    area = np.array([np.median([d.area_m2 for d in t.detections]) for t in tracks], np.float32)
    labels = np.array([CLASS_CODES.get(t.majority("sub_class"), 0) for t in tracks], np.int32)
    return PointCloud(stamp_ns, "world", pts, intensities=area, labels=labels)


class MonitoringComponent(Component):
    def __init__(self, camera: str, segmenter: Segmenter | None = None,
                 tracker: TrackerConfig | None = None, filters: FilterConfig | None = None,
                 name: str = "monitoring", max_wait_s: float = 0.5) -> None:
        super().__init__(name)
        self.camera = camera
        self.segmenter = segmenter or ClassicalSegmenter()
        self.tracker_cfg = tracker or TrackerConfig()
        self.filters = filters or FilterConfig()
        self.poses = PoseBuffer(max_age_s=10.0, max_extrapolate_s=0.0)
        self.max_wait_ns = int(max_wait_s * 1e9)
        self._pending: deque[RgbdFrame] = deque()
        self.tracker: Tracker | None = None
        self.frames = 0
        self.counts = {"no_pose": 0, "counted": 0}

    def on_start(self) -> None:
        self.subscribe(POSE_TOPIC, self._on_pose)
        self.subscribe(f"/{self.camera}/rgbd", self._on_frame)

    def _on_pose(self, msg: PoseEstimate) -> None:
        self.poses.add_estimate(msg)
        self._flush()

    def _on_frame(self, frame: RgbdFrame) -> None:
        self._pending.append(frame)
        self._flush()

    def _flush(self) -> None:
        """Process the waiting frames the pose now covers, in order; drop the ones it never
        will (older than the buffer, or waited too long)."""
        span = self.poses.span()
        while self._pending:
            frame = self._pending[0]
            if span is not None and span[0] <= frame.stamp_ns <= span[1]:
                self._pending.popleft()
                self._process(frame, pose_matrix(self.poses, frame.stamp_ns))
            elif (span is not None and frame.stamp_ns < span[0]) or \
                    self.now_ns() - frame.recv_ns > self.max_wait_ns:
                self._pending.popleft()
                self.counts["no_pose"] += 1
            else:
                break

    def _process(self, frame: RgbdFrame, pose: np.ndarray | None) -> None:
        assert pose is not None  # the span covers the stamp
        base_cam = camera_optical_to_base(frame.mount)
        if self.tracker is None:
            self.tracker = Tracker(self.tracker_cfg, frame.intrinsics, base_cam)
        dets = frame_detections(frame, self.segmenter.segment(frame), pose, base_cam,
                                self.tracker, self.filters)
        self._publish(frame.stamp_ns, self.tracker.update(self.frames, pose, dets))
        self.frames += 1

    def _publish(self, stamp_ns: int, tracks: list[Tracklet]) -> None:
        if tracks:
            self.counts["counted"] += len(tracks)
            self.publish(PLANTS_TOPIC, tracklet_cloud(stamp_ns, tracks))

    def on_stop(self) -> None:
        self.counts["no_pose"] += len(self._pending)
        self._pending.clear()
        if self.tracker is not None:
            self._publish(self.now_ns(), self.tracker.close())
