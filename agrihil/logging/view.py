"""A log (or a live run) as a rerun recording: ``agrihil view LOG [--save FILE.rrd]``.

Entities (timeline ``stack_time``, seconds of the stack's clock, from each message's stamp):

- ``world/vehicle``            Transform3D of the newest pose of one topic of the stack: the
                               first fused PoseEstimate, else the first Odometry (the
                               simulator's ``/truth/pose`` only while the stack has none);
  ``world/path``               LineStrips3D of every such pose so far, redrawn at most once a
                               second of stamp time (the whole strip each time: per pose it
                               was quadratic in the run's length) and at the end (``finish``);
  ``world/truth/path``, ``world/truth/leader_path``  the same for the simulator's truth poses
                               (``/truth/pose``, ``/truth/leader_pose``);
  ``world/truth/rows``         static LineStrips3D of the true crop rows (``/truth/row_lines``),
  ``world/truth/plants``       static Points3D of the true plants, both logged once;
- ``world/vehicle/<device>``   static Transform3D of each mount from /tf_static, so data in a
                               device frame lands in the world;
- ``world/vehicle/<device>/scan``  Points3D of each LaserScan (sensor frame);
  ``world/cloud/<device>``     the scans accumulated in the world frame (last 50);
- ``world/vehicle/<camera>/image`` Pinhole + colour image; ``.../depth`` DepthImage. Rows and
  the leader are logged in 3D under ``world/vehicle`` (``rows/<source>``, ``leader``), and
  rerun projects them into the camera's 2D view through the pinhole — that is how they are
  drawn on the images without a second projection of our own;
- ``world/vehicle/rows/<source>`` LineStrips3D per row; ``world/vehicle/leader`` Boxes3D;
- ``world/clouds/<topic>``      PointCloud2 messages, in their header frame, at most
                               ``max_cloud_points`` each (every k-th point);
- ``plots/...``                 Scalars: lateral offset, heading error, gap to leader, speed and
                               steering command, wheel speeds.

The same :class:`RerunSink` serves ``agrihil view`` (fed from a bag) and ``agrihil record
--view`` (fed from the bus). Grid maps have no message type in the stack yet; they are not
drawn.
"""

from __future__ import annotations

import math
from collections import deque
from pathlib import Path
from typing import Any

import numpy as np

from agrihil.logging import rosmsgs
from agrihil.messages import rpy_from_quat

TIMELINE = "stack_time"
PATH_EVERY_NS = 1_000_000_000  # the path strips are redrawn at most this often


def _rot(q: Any) -> list[float]:
    return [float(q.x), float(q.y), float(q.z), float(q.w)]


class RerunSink:
    """Turns (topic, ROS type, ROS message) into rerun entities."""

    def __init__(self, rec: Any, max_cloud_points: int = 20_000) -> None:
        import rerun as rr

        self.rr = rr
        self.rec = rec
        self.max_cloud_points = max_cloud_points
        # path entity → (points, stamp of its last drawing)
        self.paths: dict[str, tuple[list[list[float]], int | None]] = {}
        # the stack's topic that moves world/vehicle (the truth does only until one arrives)
        self.pose_topic: str | None = None
        self.pose_from_odometry = False
        self.stamp_ns = 0
        self.mounts: dict[str, Any] = {}
        self.pose: tuple[np.ndarray, np.ndarray] | None = None  # world ← base_link (R, t)
        self.clouds: dict[str, deque[np.ndarray]] = {}
        self.infos: dict[str, Any] = {}
        self.counts: dict[str, int] = {}
        rec.log("world", rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)

    def _time(self, stamp_ns: int) -> None:
        self.stamp_ns = stamp_ns
        self.rec.set_time(TIMELINE, duration=stamp_ns / 1e9)

    def _count(self, entity: str) -> None:
        self.counts[entity] = self.counts.get(entity, 0) + 1

    def log(self, entity: str, archetype: Any, static: bool = False) -> None:
        self.rec.log(entity, archetype, static=static)
        self._count(entity)

    # -- one message -----------------------------------------------------------------
    def add(self, topic: str, msgtype: str, msg: Any, log_ns: int) -> None:
        header = getattr(msg, "header", None)
        self._time(rosmsgs.stamp_of(header) if header is not None else log_ns)
        short = msgtype.split("/")[-1]
        handler = getattr(self, f"_on_{short}", None)
        if handler is not None:
            try:
                handler(topic, msg)
            except Exception as exc:  # one odd message must not end the view
                self.counts["errors"] = self.counts.get("errors", 0) + 1
                if self.counts["errors"] <= 3:
                    import logging as pylog

                    pylog.getLogger("agrihil.logging").warning(
                        "view: %s (%s) not drawn: %s", topic, short, exc)

    def _on_TFMessage(self, topic: str, msg: Any) -> None:
        for t in msg.transforms:
            tr, q = t.transform.translation, t.transform.rotation
            self.mounts[t.child_frame_id] = t
            self.log(f"world/vehicle/{t.child_frame_id}", self.rr.Transform3D(
                translation=[tr.x, tr.y, tr.z], quaternion=_rot(q)), static=True)

    def _set_pose(self, p: Any, q: Any) -> None:
        rr = self.rr
        self.log("world/vehicle", rr.Transform3D(translation=[p.x, p.y, p.z], quaternion=_rot(q)))
        self._extend_path("world/path", p)
        from agrihil.messages import Pose

        roll, pitch, yaw = rpy_from_quat((q.x, q.y, q.z, q.w))
        self.pose = (Pose(0, 0, 0, roll, pitch, yaw).rotation(), np.array([p.x, p.y, p.z]))

    def _extend_path(self, entity: str, p: Any) -> None:
        pts, last = self.paths.setdefault(entity, ([], None))
        pts.append([p.x, p.y, p.z])
        if last is None or self.stamp_ns - last >= PATH_EVERY_NS:
            self._draw_path(entity)

    def _draw_path(self, entity: str) -> None:
        pts, _ = self.paths[entity]
        if pts:
            colour = [[235, 235, 235]] if entity.startswith("world/truth") else None
            self.log(entity, self.rr.LineStrips3D([pts], colors=colour,
                                                  radii=self.rr.Radius.ui_points(2.0)))
        self.paths[entity] = (pts, self.stamp_ns)

    def finish(self) -> None:
        """Draw every path up to its last pose (the once-a-second redraw may lag by 1 s)."""
        for entity, (pts, last) in self.paths.items():
            if pts and last != self.stamp_ns:
                self._draw_path(entity)

    def _on_PoseEstimate(self, topic: str, msg: Any) -> None:
        p, q = msg.pose.position, msg.pose.orientation
        if topic.startswith("/truth/"):
            leader = msg.child_frame_id.startswith("leader")
            self._extend_path("world/truth/leader_path" if leader else "world/truth/path", p)
            if leader or self.pose_topic is not None:
                return
        elif self.pose_topic is None or self.pose_from_odometry:
            self.pose_topic, self.pose_from_odometry = topic, False
        if topic.startswith("/truth/") or topic == self.pose_topic:
            self._set_pose(p, q)

    def _on_Odometry(self, topic: str, msg: Any) -> None:
        # one topic moves the vehicle (two would, by turns, each in its own frame): the first
        # fused PoseEstimate, else the first odometry
        if (self.pose_topic is None and (self.pose is None or topic.startswith("/fusion")
                                         or "odom" in topic)):
            self.pose_topic, self.pose_from_odometry = topic, True
        if topic == self.pose_topic:
            self._set_pose(msg.pose.pose.position, msg.pose.pose.orientation)
        self.log("plots/speed/odometry_mps", self.rr.Scalars(msg.twist.twist.linear.x))

    def _on_LaserScan(self, topic: str, msg: Any) -> None:
        r = np.asarray(msg.ranges, dtype=np.float64)
        a = msg.angle_min + msg.angle_increment * np.arange(len(r))
        ok = np.isfinite(r) & (r >= msg.range_min) & (r <= msg.range_max)
        pts = np.stack([r * np.cos(a), r * np.sin(a), np.zeros_like(r)], axis=1)[ok]
        dev = msg.header.frame_id or topic.strip("/").split("/")[0]
        self.log(f"world/vehicle/{dev}/scan", self.rr.Points3D(pts, radii=0.02))
        mount = self.mounts.get(dev)
        if mount is not None:
            tr, q = mount.transform.translation, mount.transform.rotation
            roll, pitch, yaw = rpy_from_quat((q.x, q.y, q.z, q.w))
            from agrihil.messages import Pose

            pts = pts @ Pose(0, 0, 0, roll, pitch, yaw).rotation().T + [tr.x, tr.y, tr.z]
        if self.pose is not None:
            rot, t = self.pose
            pts = pts @ rot.T + t
        acc = self.clouds.setdefault(dev, deque(maxlen=50))
        acc.append(pts.astype(np.float32))
        self.log(f"world/cloud/{dev}", self.rr.Points3D(np.concatenate(list(acc)), radii=0.015))

    def _on_PointCloud2(self, topic: str, msg: Any) -> None:
        if topic in ("/truth/row_lines", "/truth/plants"):
            self._truth_field(topic, msg)
            return
        a = rosmsgs.cloud_array(msg)
        pts = np.stack([a["x"], a["y"], a["z"]], axis=1)
        pts = pts[np.isfinite(pts).all(axis=1)]
        step = -(-len(pts) // self.max_cloud_points)
        self.log(f"world/clouds{topic}", self.rr.Points3D(pts[::max(step, 1)], radii=0.01))

    def _truth_field(self, topic: str, msg: Any) -> None:
        """The simulator's rows and plants do not move: drawn once, static (the simulator
        republishes them every few seconds for recordings cut short)."""
        entity = "world/truth/rows" if topic.endswith("row_lines") else "world/truth/plants"
        if entity in self.counts:
            return
        a = rosmsgs.cloud_array(msg)
        pts = np.stack([a["x"], a["y"], a["z"]], axis=1)
        if entity == "world/truth/plants":
            self.log(entity, self.rr.Points3D(pts, radii=0.03, colors=[[40, 160, 40]]), static=True)
            return
        labels = a["label"] if "label" in (a.dtype.names or ()) else np.zeros(len(pts), np.int32)
        strips = [pts[labels == lab] for lab in np.unique(labels)]
        self.log(entity, self.rr.LineStrips3D(strips, colors=[[150, 150, 150]],
                                              radii=self.rr.Radius.ui_points(1.5)), static=True)

    def _camera_entity(self, topic: str, frame_id: str) -> str:
        base = topic.strip("/").split("/")[0]
        return f"world/vehicle/{base}"

    def _on_CameraInfo(self, topic: str, msg: Any) -> None:
        ent = self._camera_entity(topic, msg.header.frame_id)
        if ent in self.infos:
            return
        self.infos[ent] = msg
        k = msg.k
        # the entity is the camera body frame (REP-103: x forward, y left, z up)
        self.log(f"{ent}/image", self.rr.Pinhole(
            focal_length=[float(k[0]), float(k[4])], principal_point=[float(k[2]), float(k[5])],
            width=int(msg.width), height=int(msg.height),
            camera_xyz=self.rr.ViewCoordinates.FLU), static=True)

    def _on_Image(self, topic: str, msg: Any) -> None:
        ent = self._camera_entity(topic, msg.header.frame_id)
        a = rosmsgs.image_array(msg)
        if topic.endswith("/depth"):
            meter = 1000.0 if a.dtype == np.uint16 else 1.0
            self.log(f"{ent}/image/depth", self.rr.DepthImage(a, meter=meter))
        else:
            self.log(f"{ent}/image/rgb", self.rr.Image(a, color_model="BGR" if msg.encoding.startswith(
                "bgr") else "RGB" if a.ndim == 3 else "L"))

    def _on_CompressedImage(self, topic: str, msg: Any) -> None:
        ent = self._camera_entity(topic, msg.header.frame_id)
        fmt = "image/png" if "png" in msg.format else "image/jpeg"
        self.log(f"{ent}/image/rgb", self.rr.EncodedImage(
            contents=np.asarray(msg.data, dtype=np.uint8).tobytes(), media_type=fmt))

    def _on_RowEstimate(self, topic: str, msg: Any) -> None:
        strips, ids = [], []
        for r in msg.rows:
            p = np.array([r.point.x, r.point.y, r.point.z])
            d = np.array([r.direction.x, r.direction.y, r.direction.z])
            strips.append([p - 3 * d, p + 8 * d])
            ids.append(int(r.id))
        src = msg.source or topic.strip("/").split("/")[-1]
        # untracked rows (id -1) carry no class: a negative id made rerun warn per frame, and
        # its warning walks the whole stack (most of a demo's time went there)
        self.log(f"world/vehicle/rows/{src}", self.rr.LineStrips3D(
            strips, class_ids=ids if ids and min(ids) >= 0 else None, radii=0.02))
        if msg.valid:
            self.log(f"plots/rows/{src}/lateral_offset_m", self.rr.Scalars(msg.lateral_offset_m))
            self.log(f"plots/rows/{src}/heading_error_rad", self.rr.Scalars(msg.heading_error_rad))
            self.log(f"plots/rows/{src}/steering_command", self.rr.Scalars(msg.steering_command))

    def _on_LeaderEstimate(self, topic: str, msg: Any) -> None:
        if not msg.detected:
            self.log("world/vehicle/leader", self.rr.Clear(recursive=False))
            return
        p = msg.position
        self.log("world/vehicle/leader", self.rr.Boxes3D(
            centers=[[p.x, p.y, p.z - 1.0]], half_sizes=[[0.8, 1.0, 1.2]],
            rotation_axis_angles=[self.rr.RotationAxisAngle(axis=[0, 0, 1],
                                                            radians=float(msg.heading_rad)
                                                            if math.isfinite(msg.heading_rad)
                                                            else 0.0)],
            labels=["leader"]))
        self.log("plots/leader/gap_m", self.rr.Scalars(math.hypot(p.x, p.y)))
        self.log("plots/leader/speed_mps", self.rr.Scalars(msg.speed_mps))

    def _on_TwistStamped(self, topic: str, msg: Any) -> None:
        name = topic.strip("/").replace("/", "_")
        self.log(f"plots/command/{name}/speed_mps", self.rr.Scalars(msg.twist.linear.x))
        self.log(f"plots/command/{name}/yaw_rate_rad_s", self.rr.Scalars(msg.twist.angular.z))
        if math.isfinite(msg.twist.linear.y):
            self.log(f"plots/command/{name}/normalized", self.rr.Scalars(msg.twist.linear.y))

    def _on_MotorState(self, topic: str, msg: Any) -> None:
        self.log(f"plots/wheels/{msg.header.frame_id}_{msg.channel}/velocity_rad_s",
                 self.rr.Scalars(msg.velocity_rad_s))

    def _on_Imu(self, topic: str, msg: Any) -> None:
        dev = topic.strip("/").split("/")[0]
        self.log(f"plots/{dev}/yaw_rate_rad_s", self.rr.Scalars(msg.angular_velocity.z))

    def _on_NavSatFix(self, topic: str, msg: Any) -> None:
        dev = topic.strip("/").split("/")[0]
        if math.isfinite(msg.latitude) and math.isfinite(msg.longitude):
            self.log(f"map/{dev}", self.rr.GeoPoints(lat_lon=[[msg.latitude, msg.longitude]],
                                                     radii=self.rr.Radius.ui_points(4.0)))

    def _on_SafetyState(self, topic: str, msg: Any) -> None:
        self.log("log/safety", self.rr.TextLog(f"{msg.state}: {msg.reason}"))


def run_blueprint(cameras: list[str], leader: bool = False,
                  start: tuple[float, float, float] | None = None) -> Any:
    """The layout a run opens with: the field in 3D (truth rows, plants and path, the stack's
    path, detected rows and leader; the camera frustum), seen from behind and above the
    vehicle's ``start`` (x, y, yaw in the world) when given, else the whole field; the first
    camera's colour image (not its depth) with the detected rows projected into it through
    its pinhole; the guidance plots (rows or leader) above the commands."""
    import rerun.blueprint as rrb

    eye = None
    if start is not None:
        x, y, yaw = start
        c, s_ = math.cos(yaw), math.sin(yaw)
        at = lambda f, l, z: [x + c * f - s_ * l, y + s_ * f + c * l, z]  # noqa: E731
        eye = rrb.EyeControls3D(position=at(-6.0, -6.0, 7.0), look_target=at(12.0, 0.0, 0.0))
    side: list[Any] = [rrb.Spatial2DView(name=c, origin=f"world/vehicle/{c}/image",
                                         contents=["$origin/**", "- $origin/depth",
                                                   "/world/vehicle/rows/**"])
                       for c in cameras[:1]]
    side.append(rrb.TimeSeriesView(name="leader" if leader else "rows",
                                   origin="plots/leader" if leader else "plots/rows"))
    side.append(rrb.TimeSeriesView(name="commands", origin="plots/command"))
    return rrb.Blueprint(
        rrb.Horizontal(rrb.Spatial3DView(name="field", origin="world", eye_controls=eye),
                       rrb.Vertical(*side), column_shares=[3, 2]),
        collapse_panels=True)


VIEWER_PORT = 9876


def has_display() -> bool:
    """False on a Linux machine without X11 or Wayland (a tractor's computer over ssh)."""
    import os
    import sys

    if not sys.platform.startswith("linux"):
        return True
    return bool(os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY"))


def viewer_command(exe: str, port: int = VIEWER_PORT, bind: str = "127.0.0.1") -> list[str]:
    """The rerun viewer's command line. rerun's own ``spawn`` has no bind address and the
    viewer's default is 0.0.0.0 — every machine on the field network could read the stream."""
    return [exe, "--port", str(port), "--bind", bind, "--memory-limit", "75%"]


def spawn_viewer(rec: Any, connect: bool = True, save_hint: str = "--save FILE.rrd",
                 bind: str = "127.0.0.1", port: int = VIEWER_PORT) -> None:
    """Start a rerun viewer for ``rec`` listening on ``bind`` only, or say in one line why
    not (no display, no binary), pointing to ``save_hint``."""
    import shutil
    import subprocess
    import sys
    import time

    from agrihil.errors import UserError

    if not has_display():
        raise UserError(f"no display here (DISPLAY is not set), so no viewer: use {save_hint} "
                        "and open it with `rerun FILE.rrd` where there is a screen")
    exe = shutil.which("rerun") or str(Path(sys.executable).with_name("rerun"))
    host = "127.0.0.1" if bind in ("0.0.0.0", "::") else bind
    if not _listening(host, port):  # a viewer already running takes the stream as it is
        try:
            subprocess.Popen(viewer_command(exe, port, bind), stdin=subprocess.DEVNULL,
                             stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                             start_new_session=True)
        except OSError as exc:
            raise UserError(f"could not start a rerun viewer ({exe}: {exc.strerror}); use "
                            f"{save_hint} and open it elsewhere") from None
        deadline = time.monotonic() + 10.0
        while not _listening(host, port):
            if time.monotonic() > deadline:
                raise UserError(f"the rerun viewer did not open {host}:{port} within 10 s; use "
                                f"{save_hint} and open it elsewhere")
            time.sleep(0.1)
    if connect:
        rec.connect_grpc(f"rerun+http://{host}:{port}/proxy")


def _listening(host: str, port: int) -> bool:
    import socket

    try:
        with socket.create_connection((host, port), timeout=0.2):
            return True
    except OSError:
        return False


def view_log(log: str | Path, save: str | Path | None = None, spawn: bool = False,
             topics: list[str] | None = None, bind: str = "127.0.0.1") -> dict[str, int]:
    """Feed a whole log into rerun; returns how many times each entity was logged."""
    import rerun as rr

    from agrihil.logging import bagio

    rec = rr.RecordingStream("agrihil", recording_id=str(Path(log).resolve()))
    if save is not None:
        rec.save(str(save))
    elif spawn:
        spawn_viewer(rec, bind=bind)
    sink = RerunSink(rec)
    for m in bagio.iter_messages(log, topics):
        sink.add(m.topic, m.msgtype, m.msg, m.log_ns)
    sink.finish()
    rec.flush()
    if save is not None:
        rec.disconnect()
    return sink.counts


def bus_bridge(rec: Any, vehicle: Any = None) -> Any:
    """A runtime component that streams everything on the bus into rerun (``record --view``)."""
    from agrihil.runtime import Component

    class RerunBridge(Component):
        def __init__(self) -> None:
            super().__init__("rerun")
            self.sink = RerunSink(rec)

        def on_start(self) -> None:
            if vehicle is not None:
                self.sink.add("/tf_static", "tf2_msgs/msg/TFMessage",
                              rosmsgs.mounts_tf(vehicle, self.now_ns()), self.now_ns())
            self.runtime.bus.subscribe_pattern("*", self._on, owner=self.name)

        def on_stop(self) -> None:
            self.sink.finish()  # the paths up to their last pose (redrawn once a second)

        def _on(self, topic: str, msg: Any) -> None:
            try:
                encoded = rosmsgs.encode(msg)
            except Exception:  # types without a ROS mapping are not drawn
                return
            for suffix, msgtype, ros in encoded:
                self.sink.add(topic + suffix, msgtype, ros, self.now_ns())

    return RerunBridge()
