"""The ``monitoring`` pipeline on the bus: ``/<camera>/rgbd`` + ``/fusion/pose`` (+ ``/odom``)
→ ``/monitoring/plants``.

Every frame is segmented, measured and tracked (Algorithm 1, dynamic radius with reprojection
by default, seed 002's choice for its monitoring runs). Each tracklet that counts is published
once, a lag after it ends (lagwindow.py: the pieces of a plant the segmenter cut count once,
as splits.py merges them offline), its world position re-placed from wheel odometry by the
fusion fixes seen so far (anchor.py: fusion's early float fixes put plants rows off), its
sub-class decided over the track from its colour and size against the crop tracks counted so
far (subclass.py): a PointCloud in the world (points = world position of the object,
intensities = its median visible area m², labels = ``CLASS_CODES`` of its sub-class).

Frames wait (up to ``max_wait_s``) for a pose at or after their stamp: fusion's pose lags real
time by its reorder queue (0.15 s), and a frame measured with the last pose before it — the
buffer holds the pose, it does not extrapolate — puts every mask a vehicle's 0.15 s of travel
off, which reprojection then carries into the match. Frames whose pose never comes are dropped
and counted.

Reprojection (seed 002 eq. 7) moves the previous masks with the vehicle's motion W between
frames. That motion comes from wheel odometry (``/odom``, as the seed does) when the vehicle
publishes it: fusion's pose jumps sideways between frames with each GNSS correction (4 px median,
11 px p90 between maize frames, against 0.4 px from odometry), which breaks the match; the world
positions of counted plants still come from fusion's pose. With ``motion="odom"`` frames also
wait for odometry covering their stamp; a vehicle that never publishes ``/odom`` (a recording
without it) falls back to fusion's pose once, with one log line.
"""

from __future__ import annotations

from collections import deque

import numpy as np

from agrihil.fusion.buffers import PoseBuffer
from agrihil.messages import (DiagnosticLevel, Odometry, PointCloud, Pose, PoseEstimate, RgbdFrame,
                              camera_optical_to_base)
from agrihil.perception.monitoring.anchor import OdomAnchor, replace_in_world
from agrihil.perception.monitoring.lagwindow import LagConfig, LagWindow
from agrihil.perception.monitoring.measure import FilterConfig, frame_detections
from agrihil.perception.monitoring.segmenter import ClassicalSegmenter, Segmenter
from agrihil.perception.monitoring.subclass import SubClassifier
from agrihil.perception.monitoring.tracker import Tracker, TrackerConfig, Tracklet
from agrihil.runtime import Component

POSE_TOPIC = "/fusion/pose"
ODOM_TOPIC = "/odom"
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


def _older(buf: PoseBuffer, frame: RgbdFrame) -> bool:
    span = buf.span()
    return span is not None and frame.stamp_ns < span[0]


class MonitoringComponent(Component):
    def __init__(self, camera: str, segmenter: Segmenter | None = None,
                 tracker: TrackerConfig | None = None, filters: FilterConfig | None = None,
                 name: str = "monitoring", max_wait_s: float = 0.5,
                 motion: str = "odom", lag: LagConfig | None = None) -> None:
        super().__init__(name)
        self.camera = camera
        self.segmenter = segmenter or ClassicalSegmenter()
        self.tracker_cfg = tracker or TrackerConfig()
        self.filters = filters or FilterConfig()
        self.poses = PoseBuffer(max_age_s=10.0, max_extrapolate_s=0.0)
        if motion not in ("odom", "pose"):
            raise ValueError(f"monitoring motion {motion!r}: expected odom or pose")
        self.motion = motion  # what reprojection moves masks with
        self.odom = PoseBuffer(max_age_s=10.0, max_extrapolate_s=0.0)
        self.max_wait_ns = int(max_wait_s * 1e9)
        self._pending: deque[RgbdFrame] = deque()
        self.tracker: Tracker | None = None
        self.frames = 0
        self.counts = {"no_pose": 0, "no_odom": 0, "counted": 0, "merged": 0}
        self.sub_classes = SubClassifier()  # the crop reference grows with the counted tracks
        self.window = LagWindow(lag)
        # fusion's position fixes (stamp, x, y, variance) for the anchor, as long as odometry
        # is kept (older fixes have no odometry to pair with)
        self._fixes: deque[tuple[int, float, float, float]] = deque()

    def on_start(self) -> None:
        self.subscribe(POSE_TOPIC, self._on_pose)
        if self.motion == "odom":
            self.subscribe(ODOM_TOPIC, self._on_odom)
        self.subscribe(f"/{self.camera}/rgbd", self._on_frame)

    def _on_pose(self, msg: PoseEstimate) -> None:
        self.poses.add_estimate(msg)
        if msg.covariance:
            self._fixes.append((msg.stamp_ns, msg.position[0], msg.position[1],
                                0.5 * (msg.covariance[0] + msg.covariance[7])))
            while msg.stamp_ns - self._fixes[0][0] > self.odom.max_age_ns:
                self._fixes.popleft()
        self._flush()

    def _on_odom(self, msg: Odometry) -> None:
        self.odom.add_pose(msg.stamp_ns, Pose(msg.x, msg.y, 0.0, 0.0, 0.0, msg.yaw))
        self._flush()

    def _on_frame(self, frame: RgbdFrame) -> None:
        self._pending.append(frame)
        self._flush()

    def _flush(self) -> None:
        """Process the waiting frames the pose (and odometry) now covers, in order; drop the
        ones they never will (older than the buffer, or waited too long)."""
        while self._pending:
            frame = self._pending[0]
            pose_ok, odom_ok = self.poses.covers(frame.stamp_ns), self._odom_covers(frame)
            if pose_ok and odom_ok:
                self._pending.popleft()
                self._process(frame, pose_matrix(self.poses, frame.stamp_ns),
                              pose_matrix(self.odom, frame.stamp_ns) if self.motion == "odom"
                              else None)
            elif pose_ok and self._odom_never_came(frame):
                self._fall_back_to_pose()
            elif _older(self.poses, frame) or self.now_ns() - frame.recv_ns > self.max_wait_ns:
                self._pending.popleft()
                self.counts["no_pose" if not pose_ok else "no_odom"] += 1
            else:
                break

    def _odom_covers(self, frame: RgbdFrame) -> bool:
        return self.motion == "pose" or self.odom.covers(frame.stamp_ns)

    def _odom_never_came(self, frame: RgbdFrame) -> bool:
        """No /odom at all while the pose has run ``max_wait`` past the frame (data time, so
        lockstep and replay decide alike) or the frame waited that long on the clock."""
        span = self.poses.span()
        return self.motion == "odom" and self.odom.span() is None and span is not None and (
            span[1] - frame.stamp_ns > self.max_wait_ns
            or self.now_ns() - frame.recv_ns > self.max_wait_ns)

    def _fall_back_to_pose(self) -> None:
        self.motion = "pose"
        self.report(DiagnosticLevel.WARN, f"{ODOM_TOPIC}: no wheel odometry; reprojection moves "
                    "masks with /fusion/pose instead (noisier between frames)")

    def _process(self, frame: RgbdFrame, pose: np.ndarray | None,
                 motion: np.ndarray | None) -> None:
        assert pose is not None  # the span covers the stamp
        base_cam = camera_optical_to_base(frame.mount)
        if self.tracker is None:
            self.tracker = Tracker(self.tracker_cfg, frame.intrinsics, base_cam)
        dets = frame_detections(frame, self.segmenter.segment(frame), pose, base_cam,
                                self.tracker, self.filters)
        for d in dets:
            d.motion_base = motion
        self.window.add(self.tracker.update(self.frames, pose, dets, motion))
        self.frames += 1
        self._publish(frame.stamp_ns, self.window.ready(frame.stamp_ns, self.tracker.live))

    def _publish(self, stamp_ns: int, ready: list[Tracklet]) -> None:
        if not ready:
            return
        self._anchor(ready)
        tracks = self.window.release(ready, stamp_ns)
        self.counts["merged"] = self.window.merged
        if tracks:
            self.sub_classes.observe(tracks)
            self.sub_classes.decide(tracks)
            self.counts["counted"] += len(tracks)
            self.publish(PLANTS_TOPIC, tracklet_cloud(stamp_ns, tracks))

    def _anchor(self, tracks: list[Tracklet]) -> None:
        """The tracks' world positions from odometry placed by the fixes seen so far."""
        if self.motion != "odom" or len(self._fixes) < 3:
            return
        f = np.array(self._fixes, float)
        stamps = f[:, 0].astype(np.int64)
        p, _, ok = self.odom.interpolate(stamps)
        if ok.sum() < 3:
            return
        anchor = OdomAnchor(stamps[ok], f[ok, 1:3], f[ok, 3], p[ok, :2])
        for t in tracks:
            replace_in_world([[d] for d in t.detections], anchor)

    def on_stop(self) -> None:
        if self.motion == "odom" and self.odom.span() is None and self._pending:
            self._fall_back_to_pose()
            self._flush()
        self.counts["no_pose"] += len(self._pending)
        self._pending.clear()
        if self.tracker is not None:
            self.window.add(self.tracker.close())
            held = self.window.take_all()
            self._publish(max((d.stamp_ns for t in held for d in t.detections), default=0),
                          held)
