"""`agrihil run --config VEHICLE.yaml`: the whole stack on the vehicle — drivers, fusion, the
configured pipelines, the controller of ``control.mode``, the safety supervisor, ``Drive`` —
optionally recorded (``--record DIR``) and viewed (``--view``).

- live (no ``--emulate``): real devices (a device marked ``emulate: true`` gets its emulator).
  The supervisor starts ``idle``. ``--arm`` arms it once every device has delivered data
  within ``--startup`` seconds; a device that has not is named in one line and the supervisor
  stays ``idle``. On a terminal, typing ``arm``, ``resume``, ``stop`` or ``estop`` (Enter)
  sends that ``SafetyCommand`` (source ``cli``) — the CLI e-stop; SIGUSR1 is an e-stop too.
- ``--emulate sim:SCENARIO``: every device is its emulator fed by the simulator (lockstep);
  the stack steers the emulated motors and is armed at start, as in ``agrihil demo``.
- ``--emulate replay:LOG``: every device with raw traffic in the recording LOG gets that
  traffic back over an in-memory wire, byte for byte at its recorded times, into its
  unmodified driver (``agrihil.logging.replay``; a device without raw traffic is re-encoded
  from its decoded topic). The stack runs on it, armed at start, so ``/control/request``,
  ``/control/steering`` and ``/safety/state`` show what it would have commanded. Nothing
  real is driven: no device URL of the config is opened, recorded CAN traffic is not
  replayed, and ``Drive`` is left out, so the supervisor's output reaches no motor; the
  wheel odometry the controllers need is the recording's own ``/odom``, published again at
  its recorded times.
  Lockstep, deterministic; the run covers the recording (``--duration`` does not apply).

Ctrl-C, SIGTERM and SIGHUP stop the vehicle *through the supervisor* (a ``stop`` with its
bounded deceleration) and wait until it stands (at most ``STOP_WAIT_S``) before the graph
stops and the recording is finalised; exit 0.
"""

from __future__ import annotations

import signal
import sys
import tempfile
import threading
from pathlib import Path
from typing import Any

import typer

from agrihil.commands.stopping import StopOnSignals
from agrihil.errors import UserError

STOP_WAIT_S = 10.0
SLICE_S = 0.1


def run(
    config: Path = typer.Option(..., "--config", help="Vehicle YAML, e.g. configs/strawberry_robot.yaml"),
    record: Path | None = typer.Option(None, "--record", help="Also record everything into DIR"),
    view: bool = typer.Option(False, "--view", help="Stream the run to a rerun viewer."),
    emulate: str | None = typer.Option(None, "--emulate", help="sim:SCENARIO — every device "
                                       "is its emulator, fed by the simulator; replay:LOG — "
                                       "fed by a recording's raw traffic"),
    duration: float | None = typer.Option(None, "--duration", help="Seconds to run (default: "
                                          "until Ctrl-C; a scenario's duration with --emulate)"),
    arm: bool = typer.Option(False, "--arm", help="Arm the safety supervisor once every device "
                             "delivers (live); without it, type 'arm' on the terminal"),
    startup: float = typer.Option(3.0, "--startup", help="Seconds every device has to deliver "
                                  "its first data before --arm arms"),
) -> None:
    """Run the vehicle: drivers, fusion, pipelines, control and the safety supervisor.

    Every motion request passes through the supervisor (idle → armed → active → stopping →
    stopped; fault). Ctrl-C or SIGTERM stops the vehicle through the supervisor, then exits."""
    import logging

    from agrihil.commands.config_cmd import check_build
    from agrihil.config import load_vehicle

    if not logging.getLogger("agrihil").isEnabledFor(logging.DEBUG):
        logging.getLogger("canopen").setLevel(logging.WARNING)  # one line per SDO otherwise
    vehicle = load_vehicle(config)
    check_build(config, vehicle)
    if duration is not None and duration <= 0:
        raise UserError(f"--duration {duration}: must be > 0")
    if emulate is not None:
        _emulated(emulate, config, vehicle, record, view, duration)
        return
    _live(vehicle, config, record, view, duration, arm, startup)


def _emulated(emulate: str, config: Path, vehicle: Any, record: Path | None, view: bool,
              duration: float | None) -> None:
    kind, _, arg = emulate.partition(":")
    if kind == "replay" and arg:
        _replayed(Path(arg), vehicle, record)
        return
    if kind != "sim" or not arg:
        raise UserError(f"--emulate {emulate!r}: expected sim:SCENARIO (agrihil sim --list) "
                        "or replay:LOG (a recording)")
    from agrihil.commands.sim_cmd import kpi_table, run_recorded
    from agrihil.figures import console

    with tempfile.TemporaryDirectory(prefix="agrihil-run-") as tmp:
        out = record or Path(tmp) / "run"
        figs = run_recorded(arg, str(config), duration, out, motion="motors", seed=None,
                            render_scale=None, command="run", rrd=False, view=view,
                            progress=True, control=True, vehicle_cfg=vehicle)
    console().print(kpi_table(figs))
    if record is not None:
        print(f"recorded into {record} (summary.json beside it)")


def _replayed(log: Path, vehicle: Any, record: Path | None) -> None:
    from agrihil.control.safety import SafetySupervisor
    from agrihil.figures import Figures
    from agrihil.logging.replay import RecordedTopics, replay
    from agrihil.sim.closed_loop import AutoArm
    from agrihil.stack import build_stack

    if not log.exists():
        raise UserError(f"--emulate replay:{log}: no such recording")
    sup: list[Any] = []

    def stack(v: Any) -> list[Any]:
        comps = build_stack(v, drive=False)  # no Drive: nothing below the supervisor moves
        sup.extend(c for c in comps if isinstance(c, SafetySupervisor))
        return [*comps, RecordedTopics(log, ["/odom"]), AutoArm(source="run --emulate replay")]

    with tempfile.TemporaryDirectory(prefix="agrihil-run-") as tmp:
        out = record or Path(tmp) / "run"
        s = replay(log, out, vehicle=vehicle, pipeline=stack, progress=sys.stderr.isatty())
        if sup:
            s["safety_events"] = sup[0].figures()
            import json

            (out / "summary.json").write_text(json.dumps(s, indent=2, default=str) + "\n")
    Figures("run", s["inputs"], s["figures"], s["by_method"]).print()
    for name, why in s["devices_not_replayed"].items():
        print(f"not replayed: {name}: {why}")
    for e in s.get("safety_events", []):
        print(f"safety {e['t_s']:.2f} s: {e['state']} ({e['reason']})")
    if record is not None:
        print(f"recorded into {record / 'replay.mcap'} (summary.json beside it)")


class DeviceWatch:
    """Which devices have delivered anything on the bus since start."""

    def __init__(self, rt: Any, devices: list[str]) -> None:
        self.seen: set[str] = set()
        self.devices = devices
        rt.bus.subscribe_pattern("/*", self._on, owner="run")

    def _on(self, topic: str, msg: Any) -> None:
        dev = topic.split("/")[1] if topic.count("/") >= 2 else ""
        if dev in self.devices and not topic.endswith(("/raw", "/command", "/control")):
            self.seen.add(dev)

    def missing(self) -> list[str]:
        return [d for d in self.devices if d not in self.seen]


def _live(vehicle: Any, config: Path, record: Path | None, view: bool, duration: float | None,
          arm: bool, startup: float) -> None:
    from agrihil.clock import to_ns
    from agrihil.control.safety import COMMAND_TOPIC, SafetySupervisor
    from agrihil.messages import SafetyCommand
    from agrihil.runtime import Runtime
    from agrihil.stack import add_devices, build_stack

    rt = Runtime("live")
    rec = None
    if record is not None:
        from agrihil.logging.recorder import Recorder, WriterOptions

        rc = vehicle.recording
        rec = rt.add(Recorder(record, options=WriterOptions.from_config(rc), vehicle=vehicle,
                              raw=rc.raw, queue_size=rc.queue_size,
                              metadata={"agrihil.config_file": str(config),
                                        "agrihil.config_yaml": config.read_text()},
                              on_stop_recording=lambda why: rt.scheduler.request_stop()))
    add_devices(rt, vehicle)
    comps = build_stack(vehicle)
    for c in comps:
        rt.add(c)
    sup = next((c for c in comps if isinstance(c, SafetySupervisor)), None)
    if view:
        from agrihil.commands.record import _rerun
        from agrihil.logging.view import bus_bridge

        rt.add(bus_bridge(_rerun(True, None), vehicle))
    watch = DeviceWatch(rt, list(vehicle.devices))

    def command(action: str, source: str) -> None:
        rt.scheduler.call_soon(rt.bus.publish, COMMAND_TOPIC,
                               SafetyCommand(rt.clock.now_ns(), action, source), owner="run")

    print(f"running {vehicle.name}: {len(vehicle.devices)} device(s), control "
          f"{vehicle.control.mode.value}" + (f", recording into {record}" if record else "")
          + " — Ctrl-C stops the vehicle and exits", flush=True)
    old_usr1 = signal.signal(signal.SIGUSR1, lambda *_: command("estop", "SIGUSR1"))
    t_end = None if duration is None else to_ns(duration)
    with StopOnSignals(rt) as stop:
        try:
            rt.start()
            t0 = rt.clock.now_ns()
            if sys.stdin.isatty():
                threading.Thread(target=_operator, args=(command,), daemon=True).start()
            checked = False
            while stop.received is None and (t_end is None or rt.clock.now_ns() - t0 < t_end):
                rt.scheduler.run(rt.clock.now_ns() + to_ns(SLICE_S))
                if not checked and rt.clock.now_ns() - t0 >= to_ns(startup):
                    checked = True
                    _startup_check(watch, sup, arm, command)
        except KeyboardInterrupt:
            stop.received = "Ctrl-C"
        finally:
            try:
                _stop_vehicle(rt, sup, stop.received or "end of --duration", command)
            finally:
                signal.signal(signal.SIGUSR1, old_usr1)
                rt.stop()
    if stop.received is not None:
        print(f"{stop.received} received: vehicle stopped through the supervisor"
              + (", recording finalised" if rec else ""))
    if sup is not None:
        print(f"safety: {sup.state.value}" + (f" ({sup.reason})" if sup.reason else ""))


def _startup_check(watch: DeviceWatch, sup: Any, arm: bool, command: Any) -> None:
    missing = watch.missing()
    for dev in missing:
        print(f"device {dev}: nothing received since start; supervisor stays idle "
              "(check the cable, the URL, `agrihil doctor`)", flush=True)
    if sup is None:
        return
    if arm and not missing:
        command("arm", "cli --arm")
    elif not missing:
        print("all devices deliver; type 'arm' to arm the safety supervisor", flush=True)


def _operator(command: Any) -> None:
    """Terminal lines → SafetyCommand (the CLI path for arm, resume, stop and e-stop)."""
    for line in sys.stdin:
        action = line.strip().lower()
        if action in ("arm", "resume", "stop", "estop"):
            command(action, "cli")
        elif action:
            print(f"unknown command {action!r}: arm, resume, stop or estop", flush=True)


def _stop_vehicle(rt: Any, sup: Any, why: str, command: Any) -> None:
    """A supervised stop: ask for ``stop`` and run until the vehicle stands (bounded wait)."""
    from agrihil.clock import to_ns
    from agrihil.messages import SafetyLevel

    if sup is None or sup.state not in (SafetyLevel.ARMED, SafetyLevel.ACTIVE,
                                        SafetyLevel.STOPPING, SafetyLevel.FAULT):
        return
    command("stop", why)
    t0 = rt.clock.now_ns()
    while rt.clock.now_ns() - t0 < to_ns(STOP_WAIT_S):
        try:
            rt.scheduler.run(rt.clock.now_ns() + to_ns(SLICE_S))
        except KeyboardInterrupt:  # a second Ctrl-C: stop now
            return
        if sup.speed <= 0.0 and sup.state != SafetyLevel.STOPPING:
            return
