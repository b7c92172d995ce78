"""`agrihil sim` (a simulated run, recorded) and `agrihil demo` (the project's main job on its
embedded default: a simulated strawberry field through every emulator and driver).

Both run in lockstep (virtual clock, deterministic, faster than real time) and record with
the recorder of ``agrihil.logging``: raw wire traffic, decoded messages and ground truth
(``/truth/...``). Heavy imports (open3d, rerun, rosbags) happen inside the functions.
"""

from __future__ import annotations

import os
import shutil
import time
from pathlib import Path
from typing import Any

import typer

from agrihil.commands.stopping import StopOnSignals
from agrihil.errors import UserError

ROOT = Path(__file__).resolve().parents[2]


def _vehicle_path(ref: str) -> Path:
    p = Path(ref)
    if p.suffix in (".yaml", ".yml") or p.exists():
        return p
    for base in (Path.cwd() / "configs", ROOT / "configs"):
        if (base / f"{ref}.yaml").exists():
            return base / f"{ref}.yaml"
    raise UserError(f"vehicle {ref!r}: not a YAML file and not a config in configs/")


def _list() -> None:
    from rich.table import Table

    from agrihil.figures import console
    from agrihil.sim.scenario import builtin_names, load_scenario

    t = Table("scenario", "vehicle", "description", title="built-in scenarios")
    t.columns[0].no_wrap = True
    for n in builtin_names():
        s = load_scenario(n)
        t.add_row(n, s.vehicle, s.description)
    console().print(t)
    print("Write your own: docs/scenarios.md (or `agrihil sim --reference`) lists every field.")


def sim(
    scenario: str | None = typer.Argument(None, help="A built-in scenario name (see --list) or a "
                                                     "scenario YAML file"),
    vehicle: str | None = typer.Option(None, "--vehicle", help="Vehicle YAML (default: the "
                                       "scenario's own vehicle, e.g. configs/rice_weeder.yaml)"),
    duration: float | None = typer.Option(None, "--duration", help="Seconds of field time "
                                          "(default: the scenario's duration_s)"),
    out: Path | None = typer.Option(None, "--out", help="Recording directory (must not hold a "
                                    "recording yet)"),
    motion: str = typer.Option("script", "--motion", help="script: follow the scenario's path; "
                               "motors: move from the emulated motor controllers"),
    seed: int | None = typer.Option(None, "--seed", help="Override the scenario's seed"),
    fusion: bool = typer.Option(False, "--fusion", help="Also run fusion (clock sync, pose, "
                                "clouds) and the vehicle's pipelines (e.g. rows_lidar), and "
                                "record their output."),
    render_scale: float | None = typer.Option(None, "--render-scale", help="Camera render size "
                                              "as a fraction of the configured resolution"),
    list_: bool = typer.Option(False, "--list", help="List the built-in scenarios and exit."),
    reference: bool = typer.Option(False, "--reference", help="Print the scenario file reference "
                                   "(every field, unit, default, range) and exit."),
    as_json: bool = typer.Option(False, "--json", help="Print the summary as one JSON object."),
) -> None:
    """Record a simulated field: sensors through emulators and drivers, plus ground truth.

    Every sensor of the vehicle config is rendered by the simulator, encoded by its emulator, decoded by its driver and recorded with the ground truth (/truth/pose, /truth/rows, /truth/plants, /truth/leader, /truth/<camera>/...). No control: the vehicle follows the scenario's scripted path (or --motion motors). Lockstep: same scenario and seed, same recording."""
    if list_:
        _list()
        return
    if reference:
        from agrihil.sim.scenario import reference_markdown

        print(reference_markdown(), end="")
        return
    if scenario is None:
        raise UserError("name a scenario (agrihil sim --list) or a scenario YAML file")
    if out is None:
        raise UserError("--out DIR is required (the recording directory)")
    _check_render_scale(render_scale)
    figs = run_recorded(scenario, vehicle, duration, out, motion=motion, seed=seed,
                        render_scale=render_scale, command="sim", rrd=False, view=False,
                        progress=not as_json, fusion=fusion)
    figs.print(as_json)
    _say_missing(figs, as_json)


def _say_missing(figs: Any, as_json: bool) -> None:
    if not as_json:
        for name, why in figs.inputs.get("not_emulated", {}).items():
            print(f"not emulated (fed straight onto the bus): {name}: {why}")


def demo(
    scenario: str = typer.Option("strawberry", "--scenario", help="Built-in scenario or YAML file"),
    duration: float | None = typer.Option(None, "--duration", help="Seconds of field time "
                                          "(default: the scenario's, 60 s)"),
    out: Path = typer.Option(Path("runs/demo"), "--out", help="Output directory: run.mcap, "
                             "run.rrd, summary.json (replaced if it holds an earlier demo)"),
    view: bool = typer.Option(False, "--view", help="Also open a rerun viewer on the run."),
    render_scale: float | None = typer.Option(None, "--render-scale", help="Camera render "
                                              "size as a fraction of the configured colour "
                                              "resolution (default: the perception "
                                              "resolution, the stereo pair's 640x400; 0.1 is "
                                              "about twice as fast and coarse)"),
    camera_fps: float = typer.Option(5.0, "--camera-fps", help="Camera frame rate (the "
                                     "config's 30 fps costs six times the CPU; seed 003 "
                                     "steered on every third of its camera's ~10 clouds a "
                                     "second, about 3)"),
    as_json: bool = typer.Option(False, "--json", help="Print the summary as one JSON object."),
) -> None:
    """Run the built-in simulated field closed loop and record it (the project's main job).

    A built-in scenario (strawberry, about 60 s of field time) runs through every emulator at the wire and every driver; the vehicle's stack (fusion, its row pipeline, the row follower and the safety supervisor, armed at start) steers the emulated motor controllers over the lockstep CAN bus. Writes DIR/run.mcap (every message), DIR/run.rrd (the detected rows, the vehicle path and the camera over the truth, decimated for a viewer, opening in a layout of its own) and DIR/summary.json (KPIs against the truth, safety events, per-device figures), and prints the KPI table."""
    _check_render_scale(render_scale)  # before an earlier demo is replaced
    if out.exists() and (out / "summary.json").exists():
        shutil.rmtree(out)  # an earlier demo: replace it
    figs = run_recorded(scenario, None, duration, out, motion="auto", seed=None,
                        render_scale=render_scale, command="demo", rrd=True, view=view,
                        progress=not as_json, fusion=True, control=True, camera_fps=camera_fps)
    if as_json:
        figs.print(as_json)
        return
    from agrihil.figures import console

    _say_missing(figs, as_json)
    print(f"wrote {out}/run.mcap, {out}/run.rrd, {out}/summary.json (every figure)")
    console().print(kpi_table(figs))


# --------------------------------------------------------------------------- shared


def _check_render_scale(render_scale: float | None) -> None:
    """``--render-scale`` is a fraction of the camera's configured resolution: (0, 1]. The
    scenario file's own field is checked by its model; the option reaches the camera through
    ``model_copy``, which does not validate, and 0 rendered a camera a pixel wide."""
    if render_scale is not None and not 0 < render_scale <= 1:
        raise UserError(f"--render-scale {render_scale}: must be in (0, 1], a fraction of the "
                        "camera's configured resolution (1 = full size, 0.5 = half)")


def run_recorded(scenario_ref: str, vehicle_ref: str | None, duration: float | None, out: Path,
                 *, motion: str, seed: int | None, render_scale: float | None, command: str,
                 rrd: bool | Path, view: bool, progress: bool, fusion: bool = False,
                 control: bool = False, camera_fps: float | None = None,
                 vehicle_cfg: Any = None, setup: Any = None) -> Any:
    """Build the simulation, record it, and return its Figures (also in out/summary.json).

    ``rrd``: True writes out/run.rrd, a path writes there, False writes none. ``control``
    closes the loop: the vehicle's stack (``agrihil.stack.build_stack``: pipelines, the
    controller of its mode, the safety supervisor, armed at start) steers the emulated motors
    instead of the scripted pilot, and the figures hold the row-following KPIs against the
    truth, ``safety_events`` and ``devices``. ``camera_fps`` overrides every camera's frame
    rate; ``vehicle_cfg`` replaces the loaded vehicle; ``setup(sim)`` runs before the start
    (fault injection in tests)."""
    from agrihil.clock import to_ns
    from agrihil.config import load_vehicle
    from agrihil.figures import Figures
    from agrihil.logging.recorder import Recorder, WriterOptions
    from agrihil.sim.run import build_simulation, device_figures
    from agrihil.sim.scenario import load_scenario
    from agrihil.sim.stamps import StampCheck

    import logging

    if not logging.getLogger("agrihil").isEnabledFor(logging.DEBUG):
        logging.getLogger("canopen").setLevel(logging.WARNING)  # one line per PDO otherwise
    sc = load_scenario(scenario_ref)
    if seed is not None:
        sc = sc.model_copy(update={"seed": seed})
    vpath = _vehicle_path(vehicle_ref or sc.vehicle)
    cfg = vehicle_cfg if vehicle_cfg is not None else load_vehicle(vpath)
    if camera_fps is not None:
        cfg = _with_camera_fps(cfg, camera_fps)
    dur = duration if duration is not None else sc.duration_s
    if dur <= 0:
        raise UserError(f"--duration {dur}: must be > 0")
    if motion == "auto":
        motion = "motors" if cfg.drive is not None else "script"
    t_wall = time.perf_counter()
    if control:
        motion, fusion = "motors", True
    sim = build_simulation(sc, cfg, motion=motion, render_scale=render_scale, pilot=not control)
    rt = sim.rt
    opts = WriterOptions.from_config(cfg.recording)
    opts.split_size_mb = None  # one part, so run.mcap is the whole run
    from agrihil.calibration_file import metadata as calibration_metadata

    meta = {"agrihil.config_file": str(vpath), "agrihil.scenario": sc.model_dump_json(),
            **calibration_metadata(vpath, cfg.calibration),
            "agrihil.emulate": f"sim:{sc.name}"}
    # fusion's clock-synced copy of each camera frame has the same pixels as the driver's
    # /<camera>/rgbd (only the stamp differs, and the truth gives it): not stored twice
    def accept(topic: str, msg: Any) -> bool:
        return not (topic.startswith("/fusion/sync/") and type(msg).__name__ == "RgbdFrame")

    # fusion's local plane on the simulator's world origin, so /fusion/pose and /truth/pose
    # share a frame; recorded with the vehicle, so a replay puts its world frame there too
    f = sc.field
    proj = cfg.projection.model_copy(update={"origin_lat_deg": f.origin_lat_deg,
                                             "origin_lon_deg": f.origin_lon_deg})
    fused_cfg = cfg.model_copy(update={"projection": proj})
    rec = Recorder(out, options=opts, vehicle=fused_cfg if fusion else cfg, raw=cfg.recording.raw,
                   metadata=meta, accept=accept)
    rt.add(rec)
    stamps = rt.add(StampCheck(sim))
    pipelines: tuple[list[str], list[str]] = ([], [])
    if fusion:
        from agrihil.fusion.components import fusion_components
        from agrihil.sim.sensors import UNIX_AT_START_NS
        from agrihil.stack import build_pipelines, configured

        pipelines = configured(cfg)
        for comp in build_pipelines(
                ["fusion", *pipelines[0]], fused_cfg,
                fusion=lambda v: fusion_components(v, stack_unix_ns=UNIX_AT_START_NS)):
            rt.add(comp)
    loop = _closed_loop(rt, fused_cfg) if control else None
    if setup is not None:
        setup(sim)
    rerun_rec = None
    if rrd or view:
        import rerun as rr

        from agrihil.config import CAMERA_DRIVERS, ControlMode
        from agrihil.logging.view import run_blueprint

        rerun_rec = rr.RecordingStream(f"agrihil-{command}")
        if rrd:
            out.mkdir(parents=True, exist_ok=True)
            p0 = sim.vehicle.pose(0.0)
            layout = run_blueprint([n for n, d in cfg.devices.items() if d.driver in CAMERA_DRIVERS],
                                   leader=cfg.control.mode == ControlMode.LEADER_FOLLOWING,
                                   start=(float(p0.p[0, 0]), float(p0.p[0, 1]),
                                          float(p0.rpy[0, 2])))
            rerun_rec.save(str(out / "run.rrd" if rrd is True else rrd), default_blueprint=layout)
        if view:
            from agrihil.logging.view import spawn_viewer

            spawn_viewer(rerun_rec, connect=not rrd, save_hint="--rrd FILE.rrd" if command ==
                         "record" else f"the {out / 'run.rrd'} it writes")
        rt.add(view_bridge(rerun_rec, cfg))
    t_build = time.perf_counter() - t_wall
    end = to_ns(dur)
    with StopOnSignals(rt) as stop:  # SIGTERM, SIGHUP: stop here, finalise, figures so far
        try:
            _run(rt, end, progress, f"{command} {sc.name}", stop)
        finally:
            rt.stop()
            if rerun_rec is not None:  # run.rrd complete (with its footer) when we return
                rerun_rec.flush()
                if rrd:
                    rerun_rec.disconnect()
    if stop.received is not None:
        dur = min(dur, rt.clock.now_ns() / 1e9)
        print(f"{stop.received} received: stopped at {dur:.1f} s field time, recording finalised")
    wall = time.perf_counter() - t_wall
    figs = Figures(command, inputs={"scenario": sc.name, "vehicle": str(vpath), "duration_s": dur,
                                    "seed": sc.seed, "motion": motion,
                                    "render_scale": sc.sensors.camera.render_scale
                                    if render_scale is None else render_scale})
    figs.add("field_time_s", dur)
    figs.add("wall_time_s", round(wall, 3))
    figs.add("build_time_s", round(t_build, 3))
    figs.add("realtime_factor_x", round(dur / wall, 3))
    figs.add("handler_errors_count", rt.scheduler.error_count)
    s = rec.summary()
    figs.add("messages_written_count", int(sum(s["written"].values())))
    figs.add("messages_dropped_count", int(sum(s["dropped"].values())))
    figs.add("recording_mb", round(s["bytes_written"] / 1e6, 3))
    for name, vals in device_figures(sim, dur).items():
        for k, v in vals.items():
            figs.add(k, v, method=name)
        for k, v in stamps.figures(name).items():
            figs.add(k, v, method=name)
    for k, v in {**stamps.pose_figures(), **stamps.ground_figures()}.items():
        figs.add(k, v)
    for k, v in sim.world.summary().items():
        figs.add(f"world_{k}", v)
    if loop is not None:
        kpis, sup = loop
        for k, v in kpis.figures().items():
            figs.add(k, round(v, 4) if isinstance(v, float) else v)
        figs.figures["safety_events"] = sup.figures()
        figs.figures["devices"] = _devices(sim, dur)
        figs.inputs["control"] = {"mode": cfg.control.mode.value,
                                  "row_source": cfg.control.row_source,
                                  "steering": cfg.control.steering,
                                  "camera_fps": camera_fps}
    if sim.missing:
        figs.inputs["not_emulated"] = sim.missing
    if fusion:
        figs.inputs["pipelines"] = pipelines[0]
        if pipelines[1]:
            figs.inputs["pipelines_not_in_this_build"] = pipelines[1]
    if stop.received is not None:
        figs.inputs["stopped_by"] = stop.received
    if s["stopped_reason"]:  # the run went on to its end; the recording did not
        figs.inputs["recording_stopped"] = (f"{s['stopped_reason']}; {s['not_recorded']} "
                                            "message(s) not recorded")
    try:
        _link_mcap(out, s["parts"])
        out.mkdir(parents=True, exist_ok=True)
        figs.write(out / "summary.json")
    except OSError as exc:  # a full disk: the figures are still printed
        logging.getLogger("agrihil").error("%s: run.mcap/summary.json not written: %s", out,
                                           exc.strerror or exc)
    return figs


def _with_camera_fps(cfg: Any, fps: float) -> Any:
    from agrihil.config import DriverType

    cams = (DriverType.DEPTHAI, DriverType.REALSENSE, DriverType.SIM_CAMERA)
    devices = {n: d.model_copy(update={"options": {**d.options, "fps": fps}})
               if d.driver in cams else d for n, d in cfg.devices.items()}
    return cfg.model_copy(update={"devices": devices})


def _closed_loop(rt: Any, cfg: Any) -> tuple[Any, Any]:
    """The vehicle's controller and supervisor on the simulation (its pipelines are there
    already, and the simulation has its ``Drive``), armed at start, and the KPI scorer."""
    from agrihil.control.safety import SafetySupervisor
    from agrihil.config import ControlMode
    from agrihil.sim.closed_loop import AutoArm, LeaderKpis, RowKpis
    from agrihil.stack import control_components

    comps = control_components(cfg, drive=False)
    for c in comps:
        rt.add(c)
    sup = next(c for c in comps if isinstance(c, SafetySupervisor))
    rt.add(AutoArm())
    leader = cfg.control.mode == ControlMode.LEADER_FOLLOWING
    return rt.add(LeaderKpis(cfg) if leader else RowKpis(cfg)), sup


def _devices(sim: Any, dur: float) -> dict[str, dict[str, Any]]:
    """Per device: frames, decode errors, reconnects (DESIGN "Figures" ``devices``)."""
    from agrihil.sim.run import device_figures

    out = {}
    for name, vals in device_figures(sim, dur).items():
        drv = sim.drivers.get(name)
        link = getattr(drv, "link", None)
        out[name] = {"frames_count": vals["frames_count"],
                     "decode_errors_count": vals["decode_errors_count"],
                     "reconnects_count": int(getattr(link, "reconnects", 0))}
    return out


def kpi_table(figs: Any) -> Any:
    """The closed-loop KPIs for people: one row each, then the safety events."""
    from rich.table import Table

    leader = "gap_error_rms_m" in figs.figures
    t = Table("KPI", "value", title=f"{'leader' if leader else 'row'} following against the truth")
    keys = (("gap_error_rms_m", "gap_error_max_m", "lateral_error_rms_m", "lateral_error_max_m",
             "distance_driven_m") if leader else
            ("lateral_offset_p95_m", "lateral_offset_max_m", "lateral_offset_rms_m",
             "distance_driven_m", "wheel_row_clearance_min_m"))
    for k in keys:
        v = figs.figures.get(k)
        t.add_row(k, "—" if v is None or v != v else f"{v:.4g}")
    for e in figs.figures.get("safety_events", []):
        t.add_row(f"safety @ {e['t_s']:.2f} s", f"{e['state']}: {e['reason']}")
    return t


# topics the rerun view does not draw: skip them before encoding (the recorder keeps them).
# /truth/rows and /truth/leader are the truth in base_link, drawn instead in the world from
# /truth/row_lines and /truth/leader_pose; /fusion/sync/ holds the camera frames again;
# /fusion/pose/predicted runs 0.15 s ahead of /fusion/pose (both would move the vehicle).
_NOT_DRAWN = ("/raw", "/diagnostics", "/state", "/command", "/heading", "/agrihil/metadata",
              "/truth/rows", "/truth/leader", "/pose/predicted")
_PER_FRAME = ("PoseEstimate", "Odometry", "SteeringCommand", "RowEstimate", "LeaderEstimate")


def viewer_frame(frame: Any, max_width_px: int) -> Any:
    """The RGB-D frame the viewer draws: every s-th pixel of colour and depth (s the smallest
    that brings the width to ``max_width_px``), the intrinsics scaled with it. Not averaged:
    a depth mean across an edge is a point in mid-air."""
    import dataclasses

    s = -(-frame.intrinsics.width // max_width_px)
    if s <= 1:
        return frame
    i = frame.intrinsics
    small = dataclasses.replace(i, width=-(-i.width // s), height=-(-i.height // s),
                                fx=i.fx / s, fy=i.fy / s, cx=i.cx / s, cy=i.cy / s)
    conf = None if frame.confidence is None else frame.confidence[::s, ::s]
    return dataclasses.replace(frame, rgb=frame.rgb[::s, ::s], depth=frame.depth[::s, ::s],
                               intrinsics=small, confidence=conf)


def view_bridge(rec: Any, vehicle: Any, camera_hz: float = 2.0, pose_hz: float = 5.0,
                cloud_hz: float = 1.0, camera_width_px: int = 320) -> Any:
    """Like ``agrihil.logging.view.bus_bridge``, but for a simulated run, decimated to what a
    viewer needs (each rerun log call costs about a millisecond of CPU, here and in rerun's
    threads; logging everything was half the demo's time): camera images (colour and depth)
    at ``camera_hz`` and at most ``camera_width_px`` wide (``viewer_frame``: at render scale
    0.5 the full frames made run.rrd 111 MB for 60 s), poses, rows, the leader and commands at
    ``pose_hz`` (the control rate of the demo's 5 fps camera), stereo clouds at ``cloud_hz``
    and at most 20 000 points each, the truth's field once; the path strips once a second
    (``RerunSink``). Wire traffic, diagnostics, IMU/motor plots of every sample are not
    drawn. The recording (run.mcap) keeps every message."""
    from agrihil.logging import rosmsgs
    from agrihil.logging.view import RerunSink
    from agrihil.runtime import Component

    class SimViewBridge(Component):
        def __init__(self) -> None:
            super().__init__("rerun")
            self.sink = RerunSink(rec)
            self.last_frame: dict[str, int] = {}

        def on_start(self) -> None:
            self.sink.add("/tf_static", "tf2_msgs/msg/TFMessage",
                          rosmsgs.mounts_tf(vehicle, self.now_ns()), self.now_ns())
            self.runtime.bus.subscribe_pattern("*", self._on, owner=self.name)

        def on_stop(self) -> None:
            self.sink.finish()

        def _on(self, topic: str, msg: Any) -> None:
            if (topic.endswith(_NOT_DRAWN) or topic.startswith("/fusion/sync/")
                    or (topic.startswith("/truth/") and topic.count("/") > 2)):
                return
            kind = type(msg).__name__
            hz = camera_hz if topic.endswith("/rgbd") else pose_hz if kind in _PER_FRAME else (
                cloud_hz if kind == "PointCloud" and not topic.startswith("/truth/") else None)
            if hz is not None:
                last = self.last_frame.get(topic)
                if last is not None and msg.stamp_ns - last < 1e9 / hz - 1e6:
                    return
                self.last_frame[topic] = msg.stamp_ns
            if kind == "RgbdFrame":
                msg = viewer_frame(msg, camera_width_px)
            try:
                encoded = rosmsgs.encode(msg)
            except Exception:  # types without a ROS mapping are not drawn
                return
            for suffix, msgtype, ros in encoded:
                self.sink.add(topic + suffix, msgtype, ros, self.now_ns())

    return SimViewBridge()


def _run(rt: Any, end_ns: int, progress: bool, label: str, stop: StopOnSignals) -> None:
    step = 1_000_000_000
    if not progress:
        rt.run_until(end_ns)
        return
    from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn

    with Progress(TextColumn("[bold]{task.description}"), BarColumn(),
                  TextColumn("{task.completed:.0f}/{task.total:.0f} s field time"),
                  TimeElapsedColumn(), transient=False) as bar:
        task = bar.add_task(label, total=end_ns / 1e9)
        t = rt.clock.now_ns()
        while t < end_ns and stop.received is None:
            t = min(end_ns, t + step)
            rt.run_until(t)
            bar.update(task, completed=t / 1e9)


def _link_mcap(out: Path, parts: list[str]) -> None:
    """out/run.mcap: the run's (single) MCAP part as a file of its own (hard link, else copy)."""
    if not parts:
        return
    mcaps = sorted(Path(parts[0]).glob("*.mcap"))
    if not mcaps:
        return
    target = out / "run.mcap"
    if target.exists():
        target.unlink()
    try:
        os.link(mcaps[0], target)
    except OSError:
        shutil.copyfile(mcaps[0], target)

