"""`agrihil eval leader RECORDING`: how well the leader pipeline positions the leader tractor.

Two passes over the recording. The first reads poses and the reference; the second decodes
the camera frames (``/<camera>/rgbd/{color,depth,camera_info}``) one at a time and runs the
leader pipeline's estimator (``agrihil.perception.leader.estimator``) on each, offline, with
fusion's pose at the frame's time (``/fusion/pose``; the simulator's ``/truth/pose`` when the
recording has no fusion), each frame timed. Estimates already in the recording (``/leader``,
e.g. from ``agrihil sim --fusion`` or ``agrihil replay --pipeline leader``) are scored too,
and so is positioning alone on the simulator's own window box (``truth_box_measured``); the
detector's window box is compared with that box (``window_iou_median_ratio``, and
``window_offset_u_mean_px``: detector box centre minus truth box centre, image columns, so a
lateral error that is the detector's box offset (≈ offset · range / fx) shows as such).

Reference: the simulator's ``/truth/leader`` (cab rear-window centre in base_link) and its
per-frame window boxes ``/truth/<camera>/leader``; or, as seed 004 §3.2 did, the leader's own
GNSS log (``--leader-gnss``: NMEA GGA with UTC times, HDT for its heading where present),
projected with the recording's local projection, moved from the antenna to the window
(``--window-behind-antenna`` metres back along the leader's heading: seed 004 eq. 10),
timed by the follower's own fixes (their UTC against stack time) and converted into the
follower's base_link with its fusion pose. Scoring: ``agrihil.perception.leader.scoring``.
"""

from __future__ import annotations

import math
import time
from collections import defaultdict
from pathlib import Path
from typing import Any

import numpy as np

from agrihil.errors import UserError

CAMERA_DRIVERS = ("depthai", "realsense", "recorded_camera", "sim_camera")


def _decode(m: Any) -> Any:
    from agrihil.logging import rosmsgs

    return rosmsgs.decode(m.msgtype, m.msg, m.log_ns)


def _camera(vehicle: Any) -> str:
    name = vehicle.leader.camera or next(
        (n for n, d in vehicle.devices.items() if str(d.driver) in CAMERA_DRIVERS), None)
    if name is None:
        raise UserError(f"vehicle {vehicle.name!r} in the recording has no camera")
    return name


class _Series:
    """Samples of a few values over time, linearly interpolated (NaN outside)."""

    def __init__(self) -> None:
        self.t: list[int] = []
        self.v: list[tuple[float, ...]] = []

    def add(self, t_ns: int, *values: float) -> None:
        self.t.append(t_ns)
        self.v.append(tuple(values))

    def at(self, t_ns: np.ndarray, max_gap_s: float = 0.5) -> np.ndarray:
        out = np.full((len(t_ns), len(self.v[0]) if self.v else 0), np.nan)
        if len(self.t) < 2:
            return out
        t = np.asarray(self.t, np.int64)
        order = np.argsort(t, kind="stable")
        t, v = t[order], np.asarray(self.v, float)[order]
        for k in range(v.shape[1]):
            out[:, k] = np.interp(t_ns, t, v[:, k], left=np.nan, right=np.nan)
        i = np.clip(np.searchsorted(t, t_ns), 1, len(t) - 1)
        out[(t[i] - t[i - 1]) > max_gap_s * 1e9] = np.nan
        return out


def leader_figures(recording: Path, leader_gnss: Path | None = None, *,
                   window_behind_antenna_m: float = 0.0, start_s: float = 0.0,
                   near_m: float = 10.0, detector: str | None = None,
                   model: Path | None = None) -> tuple[Any, dict]:
    """(Figures, per-method error samples for the plot) of one recording; ``detector`` and
    ``model`` override the recorded vehicle's ``leader`` section."""
    from agrihil.config import Vehicle
    from agrihil.logging import bagio

    if not Path(recording).exists():
        raise UserError(f"{recording}: no such recording")
    if leader_gnss is not None and not Path(leader_gnss).exists():
        raise UserError(f"--leader-gnss {leader_gnss}: no such file")
    types = bagio.topic_types(recording)
    meta = bagio.custom_data(recording)
    if "agrihil.vehicle" not in meta:
        raise UserError(f"{recording}: no vehicle config in this recording (the camera mount "
                        "comes from it); record with agrihil record/sim")
    vehicle = Vehicle.model_validate_json(meta["agrihil.vehicle"])
    if detector is not None or model is not None:
        from agrihil.config import LeaderConfig

        over = {k: v for k, v in (("detector", detector), ("model", str(model) if model else None))
                if v is not None}
        try:
            vehicle = vehicle.model_copy(update={"leader": LeaderConfig.model_validate(
                {**vehicle.leader.model_dump(), **over})})
        except ValueError as exc:
            raise UserError(f"--detector {detector}: {str(exc).splitlines()[-1].strip()}") from exc
    cam = _camera(vehicle)
    cam_topics = [f"/{cam}/rgbd/color", f"/{cam}/rgbd/depth", f"/{cam}/rgbd/camera_info"]
    if cam_topics[0] not in types or cam_topics[1] not in types:
        raise UserError(f"{recording}: no camera frames on /{cam}/rgbd/color and /depth")
    if leader_gnss is None and "/truth/leader" not in types:
        raise UserError(f"{recording}: no leader truth (/truth/leader); pass --leader-gnss "
                        "FILE (the leader's NMEA log)")
    gnss = next((n for n, d in vehicle.devices.items() if str(d.driver) == "gnss"), "gnss")
    first = _first_pass(recording, types, cam, gnss)
    figs, plot = _second_pass(recording, types, vehicle, cam, cam_topics, first, leader_gnss,
                              window_behind_antenna_m, start_s, near_m)
    if "agrihil.scenario" in meta:
        import json

        figs.inputs["scenario"] = json.loads(meta["agrihil.scenario"]).get("name")
    return figs, plot


def _first_pass(recording: Path, types: dict[str, str], cam: str, gnss: str) -> dict[str, Any]:
    from agrihil.fusion.buffers import PoseBuffer
    from agrihil.logging import bagio, rosmsgs

    fused = PoseBuffer(max_age_s=1e9, max_extrapolate_s=0.2)
    truth_pose = PoseBuffer(max_age_s=1e9, max_extrapolate_s=0.1)
    truth = _Series()
    boxes: dict[int, np.ndarray] = {}
    recorded: dict[int, Any] = {}
    utc_offsets: list[float] = []
    extras = f"/{gnss}/fix_extras"
    t0: int | None = None
    wanted = ["/fusion/pose", "/truth/pose", "/truth/leader", f"/truth/{cam}/leader", "/leader",
              extras]
    for m in bagio.iter_messages(recording, [t for t in wanted if t in types]):
        t0 = m.log_ns if t0 is None else t0
        if m.topic == extras:  # the follower fix's UTC time of day travels in its extras
            utc = float(m.msg.utc_time_s)
            if math.isfinite(utc):
                utc_offsets.append(rosmsgs.stamp_of(m.msg.header) / 1e9 - utc)
            continue
        msg = _decode(m)
        if m.topic == "/fusion/pose":
            fused.add_estimate(msg)
        elif m.topic == "/truth/pose":
            truth_pose.add_estimate(msg)
        elif m.topic == "/truth/leader" and msg.detected:
            truth.add(msg.stamp_ns, msg.position[0], msg.position[1], msg.heading_rad, msg.speed_mps)
        elif m.topic == f"/truth/{cam}/leader":
            boxes[msg.stamp_ns] = _window_box(msg)
        elif m.topic == "/leader":
            recorded[msg.stamp_ns] = msg
    return {"fused": fused, "truth_pose": truth_pose, "truth": truth, "boxes": boxes,
            "recorded": recorded, "utc_offsets": utc_offsets, "t0": t0 or 0}


def _window_box(msg: Any) -> np.ndarray:
    """(u0, v0, u1, v1) of the cab window in a /truth/<camera>/leader cloud; NaN if unseen."""
    from agrihil.sim.world import Material

    pts = np.asarray(msg.points, float)
    sel = np.asarray(msg.labels) == int(Material.CAB_WINDOW)
    if sel.sum() < 2:
        return np.full(4, np.nan)
    a, b = pts[sel][:2]
    return np.array([a[0], a[1], b[0], b[1]])


def _second_pass(recording: Path, types: dict[str, str], vehicle: Any, cam: str,
                 cam_topics: list[str], first: dict[str, Any], leader_gnss: Path | None,
                 behind_m: float, start_s: float, near_m: float) -> tuple[Any, dict]:
    from agrihil.drivers.camera.recorded_camera import RgbdAssembler
    from agrihil.figures import Figures
    from agrihil.logging import bagio
    from agrihil.perception.leader import scoring
    from agrihil.perception.leader.component import make_detector
    from agrihil.perception.leader.detector import Detection, box_iou
    from agrihil.perception.leader.estimator import LeaderEstimator
    from agrihil.perception.leader.positioning import locate

    mount = vehicle.devices[cam].mount.pose()
    fused, truth_pose = first["fused"], first["truth_pose"]
    poses, pose_source = (fused, "fusion") if len(fused) else (truth_pose, "truth")
    detector = vehicle.leader.detector
    try:
        est = LeaderEstimator(make_detector(vehicle.leader), mount)
    except ValueError as exc:
        raise UserError(f"{recording}: {exc}") from exc
    asm = RgbdAssembler(cam, mount)
    roles = dict(zip(cam_topics, ("color", "depth", "info")))
    stamps: list[int] = []
    shape: tuple[int, int] = (0, 0)
    intr: Any = None
    samples: dict[str, scoring.Samples] = defaultdict(scoring.Samples)
    cost_ms: list[float] = []
    ious: list[float] = []
    offsets_u: list[float] = []
    first_ns = first["t0"] + int(start_s * 1e9)
    for m in bagio.iter_messages(recording, [t for t in cam_topics if t in types]):
        for frame in asm.add(roles[m.topic], m.msg, m.log_ns):
            if frame.stamp_ns < first_ns:
                continue
            frame = _with_mount(frame, mount)
            intr = frame.intrinsics
            pose = poses.pose_at(frame.stamp_ns)
            t1 = time.perf_counter()
            r = est.process(frame, pose)
            cost_ms.append((time.perf_counter() - t1) * 1e3)
            stamps.append(frame.stamp_ns)
            e = r.estimate
            samples[detector].add(e.detected, e.position[0], e.position[1], e.heading_rad,
                                  e.speed_mps)
            mm = r.measurement
            samples[f"{detector}_measured"].add(mm is not None, *(mm.base[:2] if mm else
                                                                  (math.nan, math.nan)))
            tb = first["boxes"].get(frame.stamp_ns)
            if tb is not None:  # positioning alone: the simulator's own window box
                box = Detection(*tb, 1.0) if np.isfinite(tb).all() else None
                tp = locate(frame.depth, box, frame.intrinsics, mount, est.shrink) if box else None
                samples["truth_box_measured"].add(tp is not None, *(tp.base[:2] if tp else
                                                                    (math.nan, math.nan)))
                if box is not None and r.detection is not None:
                    d = r.detection
                    ious.append(box_iou((d.u0, d.v0, d.u1, d.v1), tuple(tb)))
                    offsets_u.append((d.u0 + d.u1 - tb[0] - tb[2]) / 2)
            rec = first["recorded"].get(frame.stamp_ns)
            if first["recorded"]:
                samples["recorded"].add(rec is not None and rec.detected,
                                        *(rec.position[:2] if rec else (math.nan, math.nan)),
                                        rec.heading_rad if rec else math.nan,
                                        rec.speed_mps if rec else math.nan)
    if not stamps:
        raise UserError(f"{recording}: no camera frames after --start {start_s}")
    t = np.asarray(stamps, np.int64)
    if leader_gnss is None:
        ref, ref_name = _truth_reference(t, first, mount, intr), "simulator"
    else:
        ref, ref_name = _gnss_reference(t, leader_gnss, vehicle, first, poses, mount, intr,
                                        behind_m), f"leader GNSS {leader_gnss}"
    figs = Figures("eval leader", inputs={"recording": str(recording), "reference": ref_name,
                                          "pose": pose_source, "detector": detector,
                                          "camera": cam, "image_size": f"{intr.width}x{intr.height}",
                                          "start_s": start_s, "near_m": near_m})
    plot: dict[str, Any] = {}
    for name, s in samples.items():
        vals = scoring.figures(s, ref, near_m)
        if name == detector:
            vals["processing_fps"] = 1e3 / float(np.mean(cost_ms))
            vals["detect_time_ms"] = float(np.mean(est.stats.detect_ms))
            vals["implausible_jumps_count"] = est.stats.jumps
            vals["track_rejected_count"] = est.track.stats.rejected
            vals["track_resets_count"] = est.track.stats.resets
            vals["window_iou_median_ratio"] = float(np.median(ious)) if ious else math.nan
            vals["window_offset_u_mean_px"] = float(np.mean(offsets_u)) if offsets_u else math.nan
        for k, v in vals.items():
            figs.add(k, _round(v), method=name)
        err = scoring.errors(s, ref)
        plot[name] = (ref.range_m[err["scored"]], err["long"][err["scored"]],
                      err["lat"][err["scored"]])
    for k, v in figs.by_method[detector].items():
        figs.add(k, v)
    return figs, plot


def _with_mount(frame: Any, mount: Any) -> Any:
    import dataclasses

    return dataclasses.replace(frame, mount=mount)


def _camera_xy(mount: Any) -> tuple[float, float]:
    return mount.x, mount.y


def _truth_reference(t: np.ndarray, first: dict[str, Any], mount: Any, intr: Any) -> Any:
    from agrihil.perception.leader.scoring import Reference

    v = first["truth"].at(t)
    x, y, heading, speed = v.T if v.size else (np.full(len(t), np.nan),) * 4
    cx, cy = _camera_xy(mount)
    rng = np.hypot(x - cx, y - cy)
    boxes = np.array([first["boxes"].get(int(s), np.full(4, np.nan)) for s in t])
    visible = np.isfinite(boxes[:, 0]) & np.isfinite(x)
    with np.errstate(invalid="ignore"):
        inside = ((boxes[:, 0] > 0) & (boxes[:, 1] > 0) & (boxes[:, 2] < intr.width)
                  & (boxes[:, 3] < intr.height))
    clear = visible & inside & (rng <= 15.0)
    return Reference(x, y, heading, speed, rng, visible, clear)


def read_leader_nmea(path: Path) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """(utc_s, lat, lon, heading_deg or NaN) per GGA of an NMEA log (HDT after a GGA gives
    its heading); bad lines are counted and skipped."""
    from agrihil.drivers.gnss import nmea

    rows: list[list[float]] = []
    bad = 0
    for line in Path(path).read_bytes().splitlines():
        s = nmea.parse(line.strip())
        if isinstance(s, nmea.NmeaError):
            bad += 1
        elif isinstance(s, nmea.Gga) and s.quality > 0 and s.utc is not None and s.lat is not None \
                and s.lon is not None:
            rows.append([s.utc, s.lat, s.lon, math.nan])
        elif isinstance(s, nmea.Hdt) and rows and s.heading_deg is not None:
            rows[-1][3] = s.heading_deg
    if not rows:
        raise UserError(f"--leader-gnss {path}: no GGA fixes with a position and a UTC time "
                        f"({bad} unreadable lines)")
    a = np.asarray(rows, float)
    return a[:, 0], a[:, 1], a[:, 2], a[:, 3]


def _gnss_reference(t: np.ndarray, path: Path, vehicle: Any, first: dict[str, Any], poses: Any,
                    mount: Any, intr: Any, behind_m: float) -> Any:
    from agrihil.geodesy import LocalProjection
    from agrihil.messages import camera_optical_to_base
    from agrihil.perception.leader.scoring import Reference

    utc, lat, lon, hdg = read_leader_nmea(path)
    if not first["utc_offsets"]:
        raise UserError(f"--leader-gnss {path}: the recording has no follower GNSS fixes with "
                        "UTC times to put the leader's times on the stack clock")
    proj = LocalProjection(vehicle.projection)
    if not proj.ready:
        raise UserError(f"--leader-gnss {path}: the recording's vehicle has no projection "
                        "origin (fusion's world frame)")
    offset = float(np.median(first["utc_offsets"]))
    tl = ((utc + offset) * 1e9).astype(np.int64)
    xy = np.array([proj.to_local(a, b, 0.0)[:2] for a, b in zip(lat, lon)])
    # heading: HDT (true, clockwise from north) → grid yaw, else the course between fixes
    yaw = np.array([proj.grid_yaw(math.pi / 2 - math.radians(h), a, b) if math.isfinite(h)
                    else math.nan for h, a, b in zip(hdg, lat, lon)])
    course = np.arctan2(np.gradient(xy[:, 1]), np.gradient(xy[:, 0]))
    yaw = np.where(np.isfinite(yaw), yaw, course)
    win = xy - behind_m * np.column_stack([np.cos(yaw), np.sin(yaw)])  # seed 004, eq. 10
    speed = np.hypot(*np.gradient(xy, tl / 1e9, axis=0).T) if len(tl) > 1 else np.zeros(len(tl))
    s = np.column_stack([np.interp(t, tl, win[:, 0], left=np.nan, right=np.nan),
                         np.interp(t, tl, win[:, 1], left=np.nan, right=np.nan),
                         np.interp(t, tl, np.unwrap(yaw), left=np.nan, right=np.nan),
                         np.interp(t, tl, speed, left=np.nan, right=np.nan)])
    n = len(t)
    x, y, heading = np.full(n, np.nan), np.full(n, np.nan), np.full(n, np.nan)
    for i, ti in enumerate(t):
        p = poses.pose_at(int(ti))
        if p is None or not np.isfinite(s[i, 0]):
            continue
        c, sn = math.cos(p.yaw), math.sin(p.yaw)
        dx, dy = s[i, 0] - p.x, s[i, 1] - p.y
        x[i], y[i] = c * dx + sn * dy, -sn * dx + c * dy
        heading[i] = (s[i, 2] - p.yaw + math.pi) % (2 * math.pi) - math.pi
    cx, cy = _camera_xy(mount)
    rng = np.hypot(x - cx, y - cy)
    # in view: the reference point (window height from the mount's level) inside the image
    T = np.linalg.inv(camera_optical_to_base(mount))
    q = T[:3, :3] @ np.vstack([x, y, np.full(n, mount.z)]) + T[:3, 3:4]
    with np.errstate(invalid="ignore", divide="ignore"):
        u = intr.fx * q[0] / q[2] + intr.cx
        v = intr.fy * q[1] / q[2] + intr.cy
        visible = (q[2] > 0.5) & (u >= 0) & (u < intr.width) & (v >= 0) & (v < intr.height)
        clear = visible & (u > 0.1 * intr.width) & (u < 0.9 * intr.width) & (rng <= 15.0)
    return Reference(x, y, heading, s[:, 3], rng, visible, clear)


def _round(v: Any) -> Any:
    return round(v, 4) if isinstance(v, float) and math.isfinite(v) else v


def write_plot(path: Path, samples: dict[str, Any], title: str) -> None:
    """Longitudinal and lateral error against distance from the camera, per method."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    names = [n for n, (r, _, _) in samples.items() if len(r)]
    if not names:
        raise UserError(f"--plot {path}: no scored frames to plot")
    fig, axes = plt.subplots(1, 2, figsize=(9, 3.4), sharex=True)
    for n in names:
        r, el, ea = samples[n]
        axes[0].scatter(r, el, s=4, label=n)
        axes[1].scatter(r, ea, s=4, label=n)
    for ax, what in zip(axes, ("longitudinal", "lateral")):
        ax.axhline(0, color="grey", lw=0.5)
        ax.set_xlabel("distance from the camera, m")
        ax.set_ylabel(f"{what} error, m")
    axes[0].legend(fontsize=7, markerscale=3)
    fig.suptitle(title, fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
