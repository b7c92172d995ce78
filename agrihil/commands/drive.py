"""`agrihil drive VEHICLE.yaml --twist V,W --seconds S`: move the vehicle by hand, through
the stack's own ``Drive`` component (speed, acceleration and yaw-rate limits of the config's
``drive`` section, the ``control.watchdog_s`` dead-man) and the real motor drivers, and show
the drives' state and the wheel odometry while it moves.

The scripted move sends the twist for ``S`` seconds, then zero until the vehicle has stopped
(the ramp down is the config's deceleration). ``--emulate`` runs the drive's motor
controllers as emulators on the lockstep CAN bus (no hardware, faster than real time);
without it the devices open as ``record`` opens them. Keyboard teleoperation is not built.
"""

from __future__ import annotations

import math
from typing import Any

import typer

from agrihil.clock import NS_PER_S
from agrihil.errors import UserError
from agrihil.messages import MotorState, Odometry, SteeringCommand

STEER_PERIOD_S = 0.1  # a teleop source sends 10 commands a second, well inside the watchdog
SETTLE_S = 0.5  # after the ramp down: the drives report standstill


def parse_twist(text: str) -> tuple[float, float]:
    try:
        v, w = (float(x) for x in text.split(","))
    except ValueError:
        raise UserError(f"--twist {text!r}: expected V,W (m/s, rad/s), e.g. 0.3,0.1") from None
    if not (math.isfinite(v) and math.isfinite(w)):
        raise UserError(f"--twist {text!r}: speeds must be finite numbers")
    return v, w


def _drive_devices(vehicle: Any) -> dict[str, Any]:
    if vehicle.drive is None:
        raise UserError(f"vehicle {vehicle.name} has no drive section: nothing to drive")
    names = {ref.split(":")[0] for ref in (vehicle.drive.left, vehicle.drive.right,
                                           vehicle.drive.traction, vehicle.drive.steering) if ref}
    return {n: vehicle.devices[n] for n in sorted(names)}


def build_runtime(vehicle: Any, emulate: bool) -> Any:
    """A runtime with the drive's motor drivers (and, emulated, their twins) and ``Drive``."""
    from agrihil.control.drive import Drive
    from agrihil.drivers.canopen_motor.bus import parse_can_url
    from agrihil.drivers.registry import build_driver, build_emulator
    from agrihil.runtime import Runtime

    devices = _drive_devices(vehicle)
    if emulate:
        rt = Runtime("lockstep")
        for name, dev in devices.items():
            try:
                channel = parse_can_url(dev.url).channel_name
            except ValueError as exc:
                raise UserError(f"device {name}: {exc}") from None
            lock = dev.model_copy(update={"url": f"can://lockstep/{channel}"})
            rt.add(build_emulator(f"{name}_emulator", lock, None))
            rt.add(build_driver(name, lock))
    else:
        from agrihil.stack import add_devices

        rt = Runtime("live")
        add_devices(rt, vehicle.model_copy(update={"devices": devices}))
    rt.add(Drive(vehicle))
    return rt


class Watch:
    """Latest odometry and drive states, the largest speed seen, the line shown meanwhile."""

    def __init__(self, rt: Any) -> None:
        self.odom: Odometry | None = None
        self.states: dict[tuple[str, int], MotorState] = {}
        self.max_speed = 0.0
        rt.bus.subscribe("/odom", self._odom)
        rt.bus.subscribe_pattern("/*/state", lambda _t, s: self._state(s))

    def _odom(self, o: Odometry) -> None:
        self.odom = o
        self.max_speed = max(self.max_speed, abs(o.linear_mps))

    def _state(self, s: Any) -> None:
        if isinstance(s, MotorState):
            self.states[(s.device, s.channel)] = s

    def line(self, t_s: float) -> str:
        o = self.odom
        pose = ("no odometry yet" if o is None else
                f"v {o.linear_mps:+.2f} m/s  w {o.angular_rad_s:+.2f} rad/s  "
                f"x {o.x:+.2f} y {o.y:+.2f} m  yaw {math.degrees(o.yaw):+.1f}°")
        drives = " ".join(f"{d}:{c} {s.state.value}" for (d, c), s in sorted(self.states.items()))
        return f"t {t_s:5.1f} s  {pose}  [{drives}]"


def drive(
    config: str = typer.Argument(..., help="Vehicle YAML with a drive section"),
    twist: str = typer.Option(..., "--twist", help="V,W: speed (m/s) and yaw rate (rad/s)"),
    seconds: float = typer.Option(2.0, "--seconds", min=0.1, help="How long to hold the twist"),
    emulate: bool = typer.Option(False, "--emulate", help="Emulated motor controllers on the "
                                 "lockstep CAN bus instead of the real ones"),
    as_json: bool = typer.Option(False, "--json", help="Print the figures as one JSON object."),
) -> None:
    """Scripted move: hold a twist for --seconds, then stop; show drive states and odometry."""
    from agrihil.config import load_vehicle
    from agrihil.figures import Figures

    import logging

    logging.getLogger("canopen").setLevel(logging.WARNING)  # one INFO line per PDO entry
    vehicle = load_vehicle(config)
    v, w = parse_twist(twist)
    rt = build_runtime(vehicle, emulate)
    watch = Watch(rt)
    cfg = vehicle.drive
    stop_s = abs(min(v, cfg.max_speed_mps)) / cfg.max_accel_mps2 + SETTLE_S
    t0 = rt.clock.now_ns()
    hold_end = t0 + int(seconds * NS_PER_S)
    end = hold_end + int(stop_s * NS_PER_S)

    def send() -> None:
        now = rt.clock.now_ns()
        held = now < hold_end
        rt.bus.publish("/control/steering", SteeringCommand(now, "teleop", v if held else 0.0,
                                                            w if held else 0.0))

    rt.scheduler.call_every(int(STEER_PERIOD_S * NS_PER_S), send, owner="teleop")
    try:
        rt.start()
        step = NS_PER_S // 2
        while rt.clock.now_ns() < end:
            rt.scheduler.run(min(end, rt.clock.now_ns() + step))
            if not as_json:
                typer.echo(watch.line((rt.clock.now_ns() - t0) / NS_PER_S))
    except KeyboardInterrupt:
        pass
    finally:
        rt.stop()
    fig = Figures("drive", inputs={"config": config, "twist": [v, w], "seconds": seconds,
                                   "emulate": emulate})
    o = watch.odom
    if o is not None:
        fig.add("x_m", round(o.x, 4))
        fig.add("y_m", round(o.y, 4))
        fig.add("yaw_deg", round(math.degrees(o.yaw), 3))
        fig.add("final_speed_mps", round(o.linear_mps, 4))
    fig.add("max_speed_mps", round(watch.max_speed, 4))
    fig.add("drives_count", len(watch.states))
    for (d, c), s in sorted(watch.states.items()):
        fig.add("faults_count", len(s.faults), method=f"{d}:{c} {s.state.value}")
    fig.print(as_json)
    if o is None:
        raise UserError("no odometry: the drives never reported a state (see the log above)")
