"""The live path of `agrihil calibrate … --config VEHICLE.yaml`: open the vehicle's devices,
record the manoeuvre for its duration (instructions said, a progress bar shown) into a new
recording beside ``--out``, and hand that recording to the same estimator as ``--from``.

Recording first, fitting second means a live calibration is exactly a ``--from`` calibration
of a recording that is kept: nothing the technician drove is lost, and a fit can be redone
(``--from`` the printed directory) with other settings. ``--emulate sim:SCENARIO`` swaps
every device for its emulator fed by the simulator (lockstep), as ``agrihil run --emulate``
does, so the live path is testable without a vehicle.
"""

from __future__ import annotations

import datetime as dt
from pathlib import Path
from typing import Any

from agrihil.commands.stopping import StopOnSignals
from agrihil.errors import UserError

STEP_S = 0.25  # the progress bar's update period on the wall clock


def recording_dir(out: Path, command: str, label: str = "") -> Path:
    """A new directory beside the calibration file: ``<out>-<command>[-label]-<UTC time>``."""
    stamp = dt.datetime.now(dt.timezone.utc).strftime("%Y%m%dT%H%M%SZ")
    base = out.parent / f"{out.stem}-{command}{'-' + label if label else ''}-{stamp}"
    d, n = base, 1
    while d.exists():
        n += 1
        d = base.with_name(f"{base.name}-{n}")
    return d


def capture(command: str, config: Path, emulate: str | None, duration_s: float | None,
            out: Path, *, label: str = "", progress: bool = True) -> Path:
    """Record the manoeuvre into a new directory beside ``out`` and return it.

    ``emulate``: None (the configured devices, live), or ``sim:SCENARIO`` (``duration_s``
    None: the scenario's own)."""
    if duration_s is not None and duration_s <= 0:
        raise UserError(f"--duration {duration_s}: must be > 0")
    rec = recording_dir(out, command, label)
    if emulate is None:
        if duration_s is None:
            raise UserError("--duration: needed for a live calibration")
        _say(progress, f"recording {duration_s:g} s of the configured devices into {rec}; start now")
        _live(config, duration_s, rec, progress, f"{command}{' ' + label if label else ''}")
    else:
        kind, _, scenario = emulate.partition(":")
        if kind != "sim" or not scenario:
            raise UserError(f"--emulate {emulate!r}: expected sim:SCENARIO (agrihil sim --list)")
        from agrihil.commands.sim_cmd import run_recorded

        _say(progress, f"recording the emulated vehicle ({scenario}) into {rec}")
        run_recorded(scenario, str(config), duration_s, rec, motion="script", seed=None,
                     render_scale=None, command=f"calibrate {command}", rrd=False, view=False,
                     progress=progress)
    _say(progress, f"recorded into {rec} (calibrate again from it: --from {rec})")
    return rec


def _say(progress: bool, line: str) -> None:
    if progress:  # --json keeps stdout to the one Figures object
        print(line, flush=True)


def _live(config: Path, duration_s: float, rec_dir: Path, progress: bool, label: str) -> None:
    from agrihil.calibration_file import metadata
    from agrihil.clock import to_ns
    from agrihil.config import load_vehicle
    from agrihil.logging.recorder import Recorder, WriterOptions
    from agrihil.runtime import Runtime
    from agrihil.stack import add_devices

    vehicle = load_vehicle(config)
    rc = vehicle.recording
    rt = Runtime("live")
    meta = {"agrihil.config_file": str(config), "agrihil.config_yaml": config.read_text(),
            **metadata(config, vehicle.calibration)}
    rt.add(Recorder(rec_dir, options=WriterOptions.from_config(rc), vehicle=vehicle, raw=rc.raw,
                    queue_size=rc.queue_size, metadata=meta,
                    on_stop_recording=lambda why: rt.scheduler.request_stop()))
    add_devices(rt, vehicle)
    with StopOnSignals(rt) as stop:
        try:
            rt.start()
            _run(rt, rt.clock.now_ns() + to_ns(duration_s), progress, label, stop)
        except KeyboardInterrupt:  # Ctrl-C ends the manoeuvre early; what was recorded is fitted
            pass
        finally:
            rt.stop()


def _run(rt: Any, end_ns: int, progress: bool, label: str, stop: StopOnSignals) -> None:
    from agrihil.clock import to_ns

    if not progress:
        rt.scheduler.run(end_ns)
        return
    from rich.progress import BarColumn, Progress, TextColumn, TimeRemainingColumn

    start = rt.clock.now_ns()
    with Progress(TextColumn(f"[bold]{label}"), BarColumn(), TimeRemainingColumn()) as bar:
        task = bar.add_task(label, total=(end_ns - start) / 1e9)
        t = start
        while t < end_ns and stop.received is None:
            t = min(end_ns, t + to_ns(STEP_S))
            rt.scheduler.run(t)
            bar.update(task, completed=(min(t, rt.clock.now_ns()) - start) / 1e9)
            if rt.clock.now_ns() < t:  # the scheduler was asked to stop (the recorder's disk)
                return
