"""`agrihil record --config VEHICLE.yaml --out DIR`: run the vehicle's drivers and record
everything (raw wire traffic + decoded messages + the stack's outputs) until Ctrl-C (or
SIGTERM/SIGHUP, handled the same way: the recording is finalised, exit 0) or --duration.

- no --emulate: live, on the real devices in the config (a device with ``emulate: true`` is
  swapped for its emulator behind a pseudo-terminal / loopback TCP);
- --emulate replay:LOG: every device is its emulator, fed by LOG's samples (lockstep);
- --emulate sim:SCENARIO: the simulator feeds the emulators (lockstep; the same run as
  ``agrihil sim SCENARIO --vehicle VEHICLE.yaml``).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import typer

from agrihil.commands.stopping import StopOnSignals
from agrihil.errors import UserError


def record(
    config: Path = typer.Option(..., "--config", help="Vehicle YAML, e.g. configs/rice_weeder.yaml"),
    out: Path = typer.Option(..., "--out", help="Recording directory (part_000/ ... are made "
                                                "inside); must not hold a recording yet"),
    emulate: str | None = typer.Option(None, "--emulate", help="sim:SCENARIO or replay:LOG — "
                                       "swap every device for its emulator fed from there"),
    duration: float | None = typer.Option(None, "--duration", help="Seconds to record "
                                          "(default: until Ctrl-C, or the end of the replayed log)"),
    view: bool = typer.Option(False, "--view", help="Stream the same data to a rerun viewer."),
    rrd: Path | None = typer.Option(None, "--rrd", help="Also stream the view into this .rrd."),
    calibration: list[Path] | None = typer.Option(None, "--calibration", help="A calibration "
                                                  "file (YAML/JSON: intrinsics, extrinsics, IMU "
                                                  "biases ...) stored verbatim in the metadata "
                                                  "(repeatable)"),
) -> None:
    """Run a vehicle's drivers (real devices or emulators) and record everything.

    The recording is rosbag2/MCAP: raw traffic of every device, decoded messages in standard
    ROS 2 types, the stack's outputs as agrihil_msgs, config and calibration in the metadata.
    Stops on Ctrl-C or after --duration."""
    from agrihil.commands.config_cmd import check_build
    from agrihil.config import load_vehicle
    from agrihil.logging.recorder import WriterOptions

    vehicle = load_vehicle(config)
    check_build(config, vehicle)  # what config check refuses, record refuses before it starts
    if duration is not None and duration <= 0:
        raise UserError(f"--duration {duration}: must be > 0")
    rc = vehicle.recording
    opts = WriterOptions.from_config(rc)
    from agrihil.calibration_file import metadata as calibration_metadata

    meta = {"agrihil.config_file": str(config), "agrihil.config_yaml": config.read_text(),
            **calibration_metadata(config, vehicle.calibration)}
    for cal in calibration or []:
        if not cal.is_file():
            raise UserError(f"--calibration {cal}: no such file")
        meta[f"agrihil.calibration.{cal.name}"] = cal.read_text()
    kind, _, arg = (emulate or "").partition(":")
    if emulate is not None and kind == "sim":
        from agrihil.commands.sim_cmd import run_recorded

        if not arg:
            raise UserError("--emulate sim:SCENARIO needs a scenario (agrihil sim --list)")
        figs = run_recorded(arg, str(config), duration, out, motion="script", seed=None,
                            render_scale=None, command="record", rrd=rrd or False, view=view,
                            progress=True)
        figs.print()
        stopped = figs.inputs.get("recording_stopped")
        if stopped:
            print(f"recording stopped: {stopped}")
        _end_table(out, bool(stopped))
        return
    if emulate is not None and (kind != "replay" or not arg):
        raise UserError(f"--emulate {emulate!r}: expected sim:SCENARIO or replay:LOG")
    rerun_rec = _rerun(view, rrd)  # the simulated run above opens its own stream
    try:
        if emulate is None:
            _live(vehicle, out, opts, meta, rc, duration, rerun_rec)
        else:
            _replay(vehicle, out, opts, meta, rc, duration, rerun_rec, emulate, arg)
    finally:
        _close_rerun(rerun_rec, rrd)


def _replay(vehicle: Any, out: Path, opts: Any, meta: dict[str, str], rc: Any,
            duration: float | None, rerun_rec: Any, emulate: str, arg: str) -> None:
    from agrihil.clock import to_ns
    from agrihil.logging.recorder import Recorder
    from agrihil.logging.replay import build_graph, plan_or_fail

    g = build_graph(plan_or_fail(arg, None, vehicle))
    for name, why in g.missing.items():
        print(f"not emulated: {name}: {why}")
    rec = Recorder(out, options=opts, vehicle=vehicle, raw=rc.raw, queue_size=rc.queue_size,
                   metadata={**meta, "agrihil.emulate": emulate}, accept=g.window,
                   on_stop_recording=lambda why: g.rt.scheduler.request_stop())
    g.rt.add(rec)
    if rerun_rec is not None:
        from agrihil.logging.view import bus_bridge

        g.rt.add(bus_bridge(rerun_rec, vehicle))
    end = g.end_ns if duration is None else g.start_ns + to_ns(duration)
    with StopOnSignals(g.rt) as stop:
        try:
            g.rt.run_until(end)
        finally:
            g.rt.stop()
    _said_stop(stop)
    _done(rec)


def _said_stop(stop: StopOnSignals) -> None:
    if stop.received is not None:
        print(f"{stop.received} received: stopped and finalised the recording")


def _close_rerun(rec: Any, rrd: Path | None) -> None:
    """Flush the view, and close the .rrd so it is whole (with its footer) when record returns,
    not only once the process exits (a Python caller — tests, batch — reads it right away)."""
    if rec is None:
        return
    rec.flush()
    if rrd is not None:
        rec.disconnect()


def _rerun(view: bool, rrd: Path | None) -> Any:
    if not view and rrd is None:
        return None
    import rerun as rr

    rec = rr.RecordingStream("agrihil")
    if rrd is not None:
        rec.save(str(rrd))
    if view:
        from agrihil.logging.view import spawn_viewer

        spawn_viewer(rec, connect=rrd is None, save_hint="--rrd FILE.rrd")
    return rec


def _live(vehicle: Any, out: Path, opts: Any, meta: dict[str, str], rc: Any,
          duration: float | None, rerun_rec: Any) -> None:
    from agrihil.clock import to_ns
    from agrihil.logging.recorder import Recorder
    from agrihil.runtime import Runtime
    from agrihil.stack import add_devices

    rt = Runtime("live")
    rec = Recorder(out, options=opts, vehicle=vehicle, raw=rc.raw, queue_size=rc.queue_size,
                   metadata=meta, on_stop_recording=lambda why: rt.scheduler.request_stop())
    rt.add(rec)
    add_devices(rt, vehicle)
    if rerun_rec is not None:
        from agrihil.logging.view import bus_bridge

        rt.add(bus_bridge(rerun_rec, vehicle))
    print(f"recording {len(vehicle.devices)} device(s) into {out} — Ctrl-C to stop", flush=True)
    with StopOnSignals(rt) as stop:  # SIGTERM, SIGHUP: as Ctrl-C
        try:
            rt.start()
            if stop.received is None:
                rt.scheduler.run(None if duration is None else rt.clock.now_ns() + to_ns(duration))
        except KeyboardInterrupt:
            pass
        finally:
            rt.stop()
    _said_stop(stop)
    _done(rec)


def _done(rec: Any) -> None:
    """The end of a run: what was written, the per-device table of ``agrihil info`` read back
    from the recording, and the exit code (1 when the recording is not whole or a device of
    the config delivered nothing)."""
    s = rec.summary()
    dropped = sum(s["dropped"].values())
    print(f"recorded {sum(s['written'].values())} messages in {len(s['parts'])} part(s), "
          f"{s['bytes_written'] / 1e6:.1f} MB"
          + (f"; DROPPED {dropped} (disk too slow): {s['dropped']}" if dropped else ""))
    if s["stopped_reason"]:
        print(f"recording stopped: {s['stopped_reason']}; {s['not_recorded']} message(s) not "
              "recorded")
    _end_table(rec.writer.dir, bool(s["stopped_reason"]))


def _end_table(out: Path, stopped: bool) -> None:
    from rich.console import Console

    from agrihil.commands.logs import device_table
    from agrihil.logging import integrity

    try:
        report = integrity.inspect(out)
    except UserError:  # nothing reached the disk (it was full from the start)
        print(f"integrity: nothing was recorded in {out}")
        raise SystemExit(1) from None
    con = Console()
    if report["devices"]:
        con.print(device_table(report["devices"]))
    color = "green" if report["status"] == "ok" else "red"
    con.print(f"integrity: [{color}]{report['verdict']}[/{color}]")
    if stopped or report["status"] != "ok":
        raise SystemExit(1)  # cli.main loses a typer.Exit's code (standalone_mode=False)
