"""`agrihil drive VEHICLE.yaml [--twist V,W --seconds S]`: move the vehicle by hand, through
the stack's own ``Drive`` component (speed, acceleration and yaw-rate limits of the config's
``drive`` section, the ``control.watchdog_s`` dead-man) and the real motor drivers, and show
the drives' state and the wheel odometry while it moves.

The scripted move sends the twist for ``S`` seconds, then zero until the vehicle has stopped
(the ramp down is the config's deceleration). Without ``--twist`` the keyboard drives
(``agrihil.control.teleop``: WASD or arrows, dead-man 0.5 s, ``q`` quits) and the run follows
the wall clock. ``--emulate`` runs the drive's motor controllers as emulators on the lockstep
CAN bus (no hardware; a scripted move runs faster than real time); without it the devices
open as ``record`` opens them.
"""

from __future__ import annotations

import math
import os
import sys
import time
from typing import Any

import typer

from agrihil.clock import NS_PER_S
from agrihil.errors import UserError
from agrihil.messages import MotorState, Odometry, SteeringCommand

STEER_PERIOD_S = 0.1  # a teleop source sends 10 commands a second, well inside the watchdog
SETTLE_S = 0.5  # after the ramp down: the drives report standstill
STANDSTILL = 0.01  # m/s and rad/s below which the odometry counts as stopped
KEY_HELP = ("keys: W/↑ forward  S/↓ back  A/← left  D/→ right (hold; stops 0.5 s after the "
            "last key)  space stop  +/- speed  q quit")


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


def add_supervisor(rt: Any, vehicle: Any) -> Any:
    """The safety supervisor between the keyboard and ``Drive``, armed once the drives answer.

    Teleop needs no perception: the supervisor watches the requests' age (``watchdog_s``),
    the limits and the drives (a fault, heartbeat loss or EMCY stops the vehicle). Starting
    ``agrihil drive`` is the operator's arming; after a stop, quit and start again. The
    scripted ``--twist`` move goes to ``Drive`` directly, which clips it to the limits (a
    twist beyond them is a test of those limits, not a reason to stop)."""
    from agrihil.config import ControlMode
    from agrihil.control.safety import COMMAND_TOPIC, SafetySupervisor
    from agrihil.messages import SafetyCommand, SafetyLevel

    teleop = vehicle.model_copy(update={"control": vehicle.control.model_copy(
        update={"mode": ControlMode.NONE})})
    sup = rt.add(SafetySupervisor(teleop))
    armed = [False]

    def arm() -> None:
        if not armed[0] and sup.state == SafetyLevel.IDLE:
            rt.bus.publish(COMMAND_TOPIC, SafetyCommand(rt.clock.now_ns(), "arm", "drive"))
        armed[0] = armed[0] or sup.state != SafetyLevel.IDLE

    rt.scheduler.call_every(NS_PER_S // 4, arm, owner="drive")
    return sup


class Watch:
    """Latest odometry and drive states, the largest speed seen, the line shown meanwhile."""

    def __init__(self, rt: Any) -> None:
        self.odom: Odometry | None = None
        self.states: dict[tuple[str, int], MotorState] = {}
        self.max_speed = 0.0
        self.moving_ns: int | None = None  # the last odometry that was not standstill
        rt.bus.subscribe("/odom", self._odom)
        rt.bus.subscribe_pattern("/*/state", lambda _t, s: self._state(s))

    def _odom(self, o: Odometry) -> None:
        self.odom = o
        self.max_speed = max(self.max_speed, abs(o.linear_mps))
        if abs(o.linear_mps) > STANDSTILL or abs(o.angular_rad_s) > STANDSTILL:
            self.moving_ns = o.stamp_ns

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
    twist: str | None = typer.Option(None, "--twist", help="V,W: speed (m/s) and yaw rate "
                                     "(rad/s) of a scripted move; without it the keyboard drives"),
    seconds: float = typer.Option(2.0, "--seconds", min=0.1, help="How long to hold the twist"),
    speed: float | None = typer.Option(None, "--speed", min=0.0, help="Keyboard: the speed "
                                       "setting (m/s, at most the config's max; default half)"),
    emulate: bool = typer.Option(False, "--emulate", help="Emulated motor controllers on the "
                                 "lockstep CAN bus instead of the real ones"),
    as_json: bool = typer.Option(False, "--json", help="Print the figures as one JSON object."),
) -> None:
    """Keyboard teleoperation (WASD/arrows, dead-man 0.5 s), or a scripted move with --twist;
    shows the drive states and odometry."""
    from agrihil.config import load_vehicle
    from agrihil.figures import Figures

    import logging

    logging.getLogger("canopen").setLevel(logging.WARNING)  # one INFO line per PDO entry
    vehicle = load_vehicle(config)
    v_w = parse_twist(twist) if twist is not None else None
    if v_w is None and not os.isatty(sys.stdin.fileno()):
        raise UserError("keyboard teleop needs a terminal on stdin; "
                        "hint: --twist V,W --seconds S for a scripted move")
    rt = build_runtime(vehicle, emulate)
    watch = Watch(rt)
    if v_w is None:
        fig = Figures("drive", inputs={"config": config, "keyboard": True, "speed": speed,
                                       "emulate": emulate})
        _keyboard(rt, watch, vehicle, speed, as_json, fig)
    else:
        fig = Figures("drive", inputs={"config": config, "twist": list(v_w), "seconds": seconds,
                                       "emulate": emulate})
        _scripted(rt, watch, vehicle, v_w, seconds, as_json)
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


def _scripted(rt: Any, watch: Watch, vehicle: Any, v_w: tuple[float, float], seconds: float,
              as_json: bool) -> None:
    v, w = v_w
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


def _keyboard(rt: Any, watch: Watch, vehicle: Any, speed: float | None, as_json: bool,
              fig: Any) -> None:
    """Drive from the terminal until ``q`` (then zero until stopped) or Ctrl-C."""
    from agrihil.commands.terminal_keys import TerminalKeys
    from agrihil.control.teleop import KeyboardTeleop

    redraw = sys.stdout.isatty()
    with TerminalKeys(sys.stdin.fileno()) as keys:
        # keys → /control/request → the safety supervisor → /control/steering → Drive
        tele = KeyboardTeleop(vehicle.drive, keys, speed_mps=speed)
        rt.add(tele)
        sup = add_supervisor(rt, vehicle)
        typer.echo(KEY_HELP, err=True)
        t0 = rt.clock.now_ns()
        wall0 = time.monotonic()
        shown = t0
        end: int | None = None
        try:
            rt.start()
            while end is None or rt.clock.now_ns() < end:
                _follow_wall_clock(rt, t0, wall0)
                now = rt.clock.now_ns()
                if end is None and tele.teleop.quit:
                    v = abs(watch.odom.linear_mps) if watch.odom else 0.0
                    end = now + int((v / vehicle.drive.max_accel_mps2 + SETTLE_S) * NS_PER_S)
                if not as_json and now - shown >= NS_PER_S // 2:
                    shown = now
                    line = f"{watch.line((now - t0) / NS_PER_S)}  set {tele.teleop.speed:.2f} m/s"
                    sys.stdout.write(f"\r{line}\x1b[K" if redraw else line + "\n")
                    sys.stdout.flush()
        except KeyboardInterrupt:
            pass
        finally:
            rt.stop()
            if redraw and not as_json:
                sys.stdout.write("\n")
    fig.add("keys_count", tele.keys_count)
    fig.figures["safety_events"] = sup.figures()
    last = tele.teleop.last_motion_ns
    if last is not None:
        fig.add("last_motion_key_s", round((last - t0) / NS_PER_S, 3))
        if tele.zero_after_motion_ns is not None:
            # last motion key → the first zero command (the dead-man, or space/q)
            fig.add("deadman_zero_s", round((tele.zero_after_motion_ns - last) / NS_PER_S, 3))
        if watch.moving_ns is not None:
            # last motion key → the last odometry above standstill
            fig.add("stopped_after_key_s", round(max(0, watch.moving_ns - last) / NS_PER_S, 3))


def _follow_wall_clock(rt: Any, t0: int, wall0: float) -> None:
    """Advance the stack by the wall time gone: a lockstep (emulated) run is paced to it so
    keys act when they are typed; a live run already waits on the wall clock."""
    if rt.mode == "lockstep":
        rt.scheduler.run(t0 + int((time.monotonic() - wall0) * NS_PER_S))
        time.sleep(0.01)
    else:
        rt.scheduler.run(rt.clock.now_ns() + NS_PER_S // 20)
