"""`agrihil monitor RECORDING --out DIR`: seed 002's crop monitoring over a recording — plant
counts per row, visible areas, gaps — as a field report, scored against the simulator's truth
when the recording carries it.

Reads the recording once: the RGB-D stream (``<camera>/color``, ``/depth``, ``/camera_info``),
the pose (``/fusion/pose``, else wheel odometry ``/odom``) and the camera mount (the recorded
vehicle, else ``/tf_static``). Every frame is segmented once and tracked by the four criteria
of seed 002 (IoU, dynamic radius, each with and without reprojection) with depth filtering on
and off and with five-frame skips (Tables 5–7); the report uses ``--criterion``. Once the
recording is read, the plants' world positions come from wheel odometry placed by fusion's
fixes, weighted by their stated precision (perception/monitoring/anchor.py), and a plant the
segmenter cut in pieces counts once (perception/monitoring/splits.py).

Truth (``agrihil sim`` recordings): a crop plant is in a row's true count when its true mask
(``/truth/<camera>/segmentation``) is fully in view, with more than half of it inside the depth
band, in at least 10 frames — what a perfect segmenter and tracker would count under the same
rules; rows with at least ``MIN_ROW_PLANTS`` such plants are scored (μNAE, R²). Area error: each
counted mask against the true visible area of the plant under it (``/truth/<camera>/plants``).
Seed 002's truth is one visual count per row for every criterion and setting ("three
annotators visually counted the presence [...] and ensured that each sweet pepper was only
counted one time", §3.1; alike for SB20, §3.2), and Table 7 scores the five-frame skips
against that same count, only "reduc[ing] the minimum tracks parameter to three due to the
shorter amount of time objects remain in the scene" (§5.2.3). So skip runs and runs without
the depth filter are scored against this same truth, though a plant in view only in a
recording's last ~10 frames gives a skip run two of its views.
"""

from __future__ import annotations

import math
import time
from collections import defaultdict
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import typer

from agrihil.errors import UserError

POSE_TOPICS = ("/fusion/pose", "/odom")
MIN_ROW_PLANTS = 5
MIN_TRUTH_VIEWS = 10


@dataclass
class Truth:
    """What the simulator says, gathered while the recording is read."""

    plants: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))  # stems, world
    cls: np.ndarray = field(default_factory=lambda: np.zeros(0, int))
    index: dict[tuple[float, float, float], int] = field(default_factory=dict)
    lines: dict[int, np.ndarray] = field(default_factory=dict)
    views: dict[int, int] = field(default_factory=lambda: defaultdict(int))
    areas: dict[int, dict[int, float]] = field(default_factory=dict)  # stamp → plant → m²
    instances: dict[int, np.ndarray] = field(default_factory=dict)  # stamp → instance image

    @property
    def present(self) -> bool:
        return len(self.plants) > 0


def monitor(
    recording: Path = typer.Argument(..., help="A recording with an RGB-D stream and a pose "
                                               "(agrihil sim/record --fusion, or a replay)"),
    out: Path = typer.Option(..., "--out", help="Report directory: plants.csv, rows.csv, "
                                                "map.png, summary.json"),
    camera: str | None = typer.Option(None, "--camera", help="Camera topic prefix (default: the "
                                      "first <prefix>/color with /depth and /camera_info)"),
    criterion: str = typer.Option("dynamic_radius_reprojection", "--criterion",
                                  help="Tracking criterion of the report: iou, iou_reprojection, "
                                       "dynamic_radius, dynamic_radius_reprojection"),
    depth_range: str = typer.Option("0.4,2.5", "--depth-range", help="τ_l,τ_h in m: masks "
                                    "with more than half their depth inside are counted"),
    gap: float = typer.Option(0.5, "--gap", help="Report gaps in a row longer than this (m)"),
    row_gap: float = typer.Option(0.15, "--row-gap", help="Without row lines: plants more than "
                                  "this far apart across the rows are in different rows (m)"),
    skip: int = typer.Option(5, "--skip", help="Frame skip of the skip runs (seed 002: 5)"),
    max_frames: int | None = typer.Option(None, "--max-frames", help="Stop after this many "
                                          "frames"),
    motion: str = typer.Option("odom", "--motion", help="What reprojection moves masks with: "
                               "odom (wheel odometry /odom, seed 002 eq. 7; the pose when the "
                               "recording has none) or pose (the report's pose)"),
    segmenter: str = typer.Option("classical", "--segmenter", help="classical (colour, split "
                                  "at the stems) or learned (the shipped U-Net)"),
    no_progress: bool = typer.Option(False, "--no-progress", help="No progress bar."),
    as_json: bool = typer.Option(False, "--json", help="Print the summary as JSON."),
) -> None:
    """Count, measure and map the plants of a recording (seed 002): a field report in OUT."""
    from agrihil.perception.monitoring.registry import SEGMENTERS
    from agrihil.perception.monitoring.tracker import CRITERIA

    if criterion not in CRITERIA:
        raise UserError(f"--criterion {criterion}: expected one of {', '.join(CRITERIA)}")
    if motion not in ("odom", "pose"):
        raise UserError(f"--motion {motion}: expected odom or pose")
    if segmenter not in SEGMENTERS:
        raise UserError(f"--segmenter {segmenter}: expected one of {', '.join(SEGMENTERS)}")
    band = _band(depth_range)
    if gap <= 0 or row_gap <= 0 or skip < 1:
        raise UserError("--gap and --row-gap must be > 0, --skip ≥ 1")
    figs = run_monitor(recording, out, camera, criterion, band, gap, row_gap, skip, max_frames,
                       progress=not no_progress and not as_json, segmenter=segmenter,
                       motion=motion)
    figs.print(as_json)
    if not as_json:
        print(f"wrote {out}/plants.csv, rows.csv, map.png, summary.json")


def _band(text: str) -> tuple[float, float]:
    try:
        lo, hi = (float(v) for v in text.split(","))
    except ValueError:
        raise UserError(f"--depth-range {text}: expected two numbers LO,HI in m, e.g. 0.4,2.5")
    if not 0 <= lo < hi:
        raise UserError(f"--depth-range {text}: need 0 ≤ LO < HI")
    return lo, hi


def _camera_prefix(types: dict[str, str], camera: str | None) -> str:
    prefixes = [t[: -len("/color")] for t in types if t.endswith("/color")]
    ok = [p for p in prefixes if f"{p}/depth" in types and f"{p}/camera_info" in types
          and not p.startswith("/truth")]
    if camera is not None:
        if camera not in ok:
            raise UserError(f"--camera {camera}: no {camera}/color, /depth and /camera_info in "
                            f"this recording; RGB-D streams: {', '.join(ok) or 'none'}")
        return camera
    if not ok:
        raise UserError("no RGB-D stream in this recording (need <camera>/color, /depth and "
                        "/camera_info); hint: record a camera, or import the bag first")
    return ok[0]


def _mount(recording: Path, types: dict[str, str], device: str) -> Any:
    from agrihil.config import Vehicle
    from agrihil.logging import bagio, rosmsgs

    meta = bagio.custom_data(recording)
    if "agrihil.vehicle" in meta:
        v = Vehicle.model_validate_json(meta["agrihil.vehicle"])
        if device in v.devices:
            return v.devices[device].mount.pose(), v
    if "/tf_static" in types:
        for m in bagio.iter_messages(recording, ["/tf_static"]):
            mounts = rosmsgs.mounts_from_tf(m.msg)
            if device in mounts:
                return mounts[device], None
    raise UserError(f"camera {device}: no mount for it (no recorded vehicle with that device, "
                    "no /tf_static entry); hint: replay with --config VEHICLE.yaml")


def run_monitor(recording: Path, out: Path, camera: str | None, criterion: str,
                band: tuple[float, float], gap: float, row_gap: float, skip: int,
                max_frames: int | None, progress: bool, segmenter: str = "classical",
                motion: str = "odom") -> Any:
    from agrihil.drivers.camera.recorded_camera import RgbdAssembler
    from agrihil.fusion.buffers import PoseBuffer
    from agrihil.logging import bagio, rosmsgs
    from agrihil.perception.monitoring.component import pose_matrix
    from agrihil.perception.monitoring.measure import FilterConfig
    from agrihil.perception.monitoring.offline import OfflineMonitor, standard_runs
    from agrihil.perception.monitoring.registry import make_segmenter

    recording = Path(recording)
    if not recording.exists():
        raise UserError(f"{recording}: no such recording")
    types = bagio.topic_types(recording)
    prefix = _camera_prefix(types, camera)
    pose_topic = next((t for t in POSE_TOPICS if t in types), None)
    if pose_topic is None:
        raise UserError("no pose in this recording (need /fusion/pose or /odom); hint: record "
                        "with --fusion, or `agrihil replay LOG --pipeline fusion`")
    device = prefix.strip("/").split("/")[0]
    mount, vehicle = _mount(recording, types, device)
    roles = {f"{prefix}/color": "color", f"{prefix}/depth": "depth",
             f"{prefix}/camera_info": "info"}
    tcam = f"/truth/{device}"
    truth_topics = ["/truth/plants", "/truth/row_lines", f"{tcam}/plants",
                    f"{tcam}/segmentation/instances"]
    motion_topic = "/odom" if motion == "odom" and "/odom" in types and pose_topic != "/odom" \
        else None
    odom = PoseBuffer(max_age_s=1e9, max_extrapolate_s=0.2)
    topics = [*roles, pose_topic, *(t for t in truth_topics if t in types),
              *([motion_topic] if motion_topic else [])]
    asm = RgbdAssembler(device, mount)
    poses = PoseBuffer(max_age_s=1e9, max_extrapolate_s=0.2)
    filters = FilterConfig(min_depth_m=band[0], max_depth_m=band[1])
    mon = OfflineMonitor(make_segmenter(segmenter), standard_runs(skip), filters)
    truth = Truth()
    pending: list[Any] = []
    cost = {"segment_track": 0.0, "frames": 0}
    dets_by_frame: list[list[Any]] = []
    fixes: list[tuple[int, float, float, float]] = []  # fusion's (stamp, x, y, variance m²)
    bar = _bar(recording, f"{prefix}/color") if progress else None

    has_instances = f"{tcam}/segmentation/instances" in topics
    clock = {"log_ns": 0}

    def ready(frame: Any) -> bool:
        """A frame waits for a pose after it, and for its truth (up to half a second)."""
        span, o_span = poses.span(), odom.span()
        if not (span and span[1] >= frame.stamp_ns) or (
                motion_topic and not (o_span and o_span[1] >= frame.stamp_ns)):
            return False
        from agrihil.commands.monitor_report import near_stamp

        return not has_instances or clock["log_ns"] - frame.stamp_ns > 500_000_000 or \
            near_stamp(truth.instances.keys(), frame.stamp_ns) is not None

    def process(frame: Any, final: bool = False) -> bool:
        if not final and not ready(frame):
            return False
        pose = pose_matrix(poses, frame.stamp_ns)
        if pose is None:
            return True  # counted below as frames without pose
        inst = _pop_near(truth.instances, frame.stamp_ns)
        if inst is not None:
            _truth_views(truth, inst, frame, mon.margin, filters)
        t0 = time.perf_counter()
        moved = pose_matrix(odom, frame.stamp_ns) if motion_topic else None
        dets_by_frame.append(mon.add(frame, pose, inst, moved))
        cost["segment_track"] += time.perf_counter() - t0
        cost["frames"] += 1
        if bar is not None:
            bar[0].advance(bar[1])
        return True

    frames_seen = 0
    try:
        for m in bagio.iter_messages(recording, topics):
            if max_frames is not None and frames_seen >= max_frames:
                break
            clock["log_ns"] = m.log_ns
            if m.topic in roles:
                for f in asm.add(roles[m.topic], m.msg, m.log_ns):
                    pending.append(f)
                    frames_seen += 1
            elif m.topic == pose_topic:
                _add_pose(poses, rosmsgs.decode(m.msgtype, m.msg, m.log_ns), fixes)
            elif m.topic == motion_topic:
                _add_pose(odom, rosmsgs.decode(m.msgtype, m.msg, m.log_ns))
            else:
                _add_truth(truth, m, tcam, rosmsgs)
            pending = [f for f in pending if not process(f)]
        for f in pending:
            process(f, final=True)
    finally:
        if bar is not None:
            bar[0].stop()
    if cost["frames"] == 0:
        raise UserError(f"{recording}: no camera frame with a pose for its time "
                        f"({frames_seen} frames, pose from {pose_topic})")
    if motion_topic and fixes:
        _anchor_to_odometry(dets_by_frame, fixes, odom)
    counted = mon.counted()
    from agrihil.commands.monitor_report import summarise, write_report

    figs, report = summarise(recording, prefix, pose_topic, criterion, band, skip, counted,
                             truth, dets_by_frame, cost, frames_seen, vehicle, row_gap, gap,
                             MIN_ROW_PLANTS, MIN_TRUTH_VIEWS)
    figs.inputs["segmenter"] = mon.segmenter.name
    figs.inputs["motion"] = motion_topic or pose_topic
    write_report(out, figs, report)
    return figs


def _pop_near(d: dict[int, Any], t_ns: int) -> Any:
    from agrihil.commands.monitor_report import near_stamp

    k = near_stamp(d.keys(), t_ns)
    for old in [o for o in d if o < t_ns - 1_000_000_000]:
        del d[old]  # truth of frames that never arrived
    return None if k is None else d.pop(k)


def _bar(recording: Path, color_topic: str) -> Any:
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, \
        TimeElapsedColumn

    from agrihil.logging import bagio

    total = 0
    for group in bagio.log_sources(recording):
        with bagio.open_any(group) as reader:
            total += sum(c.msgcount for c in reader.connections if c.topic == color_topic)
    bar = Progress(TextColumn("monitor"), BarColumn(), MofNCompleteColumn(), TimeElapsedColumn())
    task = bar.add_task("frames", total=total or None)
    bar.start()
    return bar, task


def _add_pose(poses: Any, msg: Any,
              fixes: list[tuple[int, float, float, float]] | None = None) -> None:
    from agrihil.messages import Odometry, Pose

    if isinstance(msg, Odometry):
        poses.add_pose(msg.stamp_ns, Pose(msg.x, msg.y, 0.0, 0.0, 0.0, msg.yaw))
        return
    poses.add_estimate(msg)
    if fixes is not None and msg.covariance:
        var = 0.5 * (msg.covariance[0] + msg.covariance[7])  # mean of σx², σy²
        fixes.append((msg.stamp_ns, msg.position[0], msg.position[1], var))


def _anchor_to_odometry(dets_by_frame: list[list[Any]],
                        fixes: list[tuple[int, float, float, float]], odom: Any) -> None:
    """The counted plants' world positions from odometry placed by fusion's fixes, weighted by
    their stated precision (perception/monitoring/anchor.py: fusion's early float fixes and
    heading put plants rows off)."""
    from agrihil.perception.monitoring.anchor import OdomAnchor, replace_in_world

    f = np.array(fixes, float)
    stamps = f[:, 0].astype(np.int64)
    p, _, ok = odom.interpolate(stamps)
    anchor = OdomAnchor(stamps[ok], f[ok, 1:3], f[ok, 3], p[ok, :2])
    replace_in_world(dets_by_frame, anchor)


def _add_truth(truth: Truth, m: Any, tcam: str, rosmsgs: Any) -> None:
    if m.topic == f"{tcam}/segmentation/instances":
        truth.instances[rosmsgs.stamp_of(m.msg.header)] = rosmsgs.image_array(m.msg)
        return
    msg = rosmsgs.decode(m.msgtype, m.msg, m.log_ns)
    pts = np.asarray(msg.points, np.float32)
    if m.topic == "/truth/plants" and not truth.present:
        truth.plants, truth.cls = pts.astype(float), np.asarray(msg.labels, int)
        truth.index = {tuple(p): i for i, p in enumerate(pts.tolist())}
    elif m.topic == "/truth/row_lines" and not truth.lines:
        for lab in np.unique(msg.labels):
            truth.lines[int(lab)] = pts[np.asarray(msg.labels) == lab, :2].astype(float)
    elif m.topic == f"{tcam}/plants" and truth.present:
        ids = [truth.index.get(tuple(p), -1) for p in pts.tolist()]
        truth.areas[msg.stamp_ns] = {i: float(a) for i, a in zip(ids, msg.intensities) if i >= 0}


def _truth_views(truth: Truth, inst: np.ndarray, frame: Any, margin: int, filters: Any) -> None:
    """One frame's plants a perfect monitor would use: true mask fully in view, more than
    half of it inside the depth band, at least the segmenter's minimum size."""
    from scipy import ndimage

    from agrihil.perception.monitoring.geometry import depth_share_pct
    from agrihil.perception.monitoring.segmenter import ClassicalConfig
    from agrihil.perception.monitoring.tracker import in_view

    k = frame.intrinsics
    min_px = ClassicalConfig().min_pixels
    for idx, sl in enumerate(ndimage.find_objects(inst)):
        if sl is None:
            continue
        box = (sl[1].start, sl[0].start, sl[1].stop - 1, sl[0].stop - 1)
        if not in_view(box, k, margin):
            continue
        sel = inst[sl] == idx + 1
        if sel.sum() < min_px:
            continue
        if depth_share_pct(frame.depth[sl][sel], filters.min_depth_m,
                           filters.max_depth_m) > filters.min_share_pct:
            truth.views[idx] += 1
