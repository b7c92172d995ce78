"""A simulated run: the field, the vehicle, every device's emulator and driver in one Runtime.

``build_simulation(scenario, vehicle)`` wires, for each device of the vehicle config:

- sensors (hokuyo, xsens, gnss): the simulator's source → the device's emulator → the wire
  (``mem://`` in lockstep, at the baud rate of the device's URL so bytes take their real
  time — USB CDC ports, ``ttyACM``, at full-speed USB; ``pty``/``tcp`` for real-time HIL) → the unmodified driver, which publishes
  ``/<device>/scan``, ``/imu``, ``/fix`` ... as on the vehicle;
- cameras: ``SimulatedCamera`` fed by the camera source (a camera has no emulatable wire);
- motor controllers (cia402, roboteq): emulator and driver on the lockstep CAN bus; the
  ``Drive`` component turns ``/control/steering`` into motor commands.

How the vehicle moves (``motion``):

- ``"script"``: along the scenario's path, a pure function of time (``agrihil sim``); a
  ``ScriptFeed`` tells the motor controllers (through ``Drive``) what the scripted wheels
  turn, so wheel odometry and motor currents match the path (slip included);
- ``"motors"``: from the emulated motor controllers' joint motion (``joint_state``), so the
  CAN path is in the loop. With no perception/control yet, a ``ScriptPilot`` steers towards the
  scripted path with pure pursuit on the true pose and publishes ``SteeringCommand`` on
  ``/control/steering`` like a controller would (a later issue replaces it with row/leader
  following on perception output).

A device whose emulator class is not available is fed straight onto the bus by a
``SourcePump`` (same topics, no wire) and named in ``Simulation.missing``, so a run still
records what exists. Ground truth goes out through ``TruthPublisher`` (``agrihil.sim.truth``).
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass, field
from typing import Any

from agrihil.config import Device, DriverType, Vehicle
from agrihil.errors import UserError
from agrihil.messages import GnssFix, GnssHeading, ImuSample, LaserScan, RgbdFrame, SteeringCommand
from agrihil.runtime import Component, Runtime
from agrihil.sim.scenario import Scenario
from agrihil.sim.sensors import SENSOR_KINDS, CameraSource, build_sources, device_rate_hz
from agrihil.sim.truth import TruthPublisher
from agrihil.sim.vehicle import DrivenVehicle, ScriptedVehicle, SimVehicle
from agrihil.sim.world import World

log = logging.getLogger("agrihil.sim")

MOTOR_DRIVERS = (DriverType.CIA402, DriverType.ROBOTEQ)
STREAM_OF = {LaserScan: "scan", ImuSample: "imu", GnssFix: "fix", GnssHeading: "heading",
             RgbdFrame: "rgbd"}


class SourcePump(Component):
    """Stand-in for a missing emulator+driver: the source's samples straight onto the bus."""

    def __init__(self, name: str, source: Any, rate_hz: float) -> None:
        super().__init__(f"{name}/sim_pump")
        self.device = name
        self.source = source
        self.rate_hz = rate_hz

    def on_start(self) -> None:
        self.every(1.0 / self.rate_hz, self.tick)

    def tick(self) -> None:
        s = self.source.sample(self.now_ns())
        for m in (s if isinstance(s, tuple) else (s,)):
            if m is not None:
                self.publish(f"/{self.device}/{STREAM_OF.get(type(m), 'data')}", m)


class VehicleStepper(Component):
    """Integrates the motor-driven vehicle up to the clock, at its own fixed step."""

    def __init__(self, vehicle: DrivenVehicle) -> None:
        super().__init__("sim/vehicle")
        self.vehicle = vehicle

    def on_start(self) -> None:
        self.every(self.vehicle.step_s, self.tick)

    def tick(self) -> None:
        self.vehicle.advance_to(self.now_ns() / 1e9)


class ScriptPilot(Component):
    """Pure pursuit on the true pose towards where the scripted vehicle is ``lead_s`` ahead."""

    def __init__(self, script: ScriptedVehicle, vehicle: SimVehicle, cfg: Vehicle,
                 rate_hz: float = 20.0, lead_s: float = 2.0) -> None:
        super().__init__("sim/pilot")
        self.script = script
        self.vehicle = vehicle
        self.rate_hz = rate_hz
        self.lead_s = lead_s
        self.max_speed = cfg.drive.max_speed_mps if cfg.drive else 1.0

    def on_start(self) -> None:
        self.every(1.0 / self.rate_hz, self.tick)

    def command(self, t: float) -> tuple[float, float]:
        P = self.vehicle.pose(t)
        target = self.script.pose(t + self.lead_s).p[0]
        yaw = P.rpy[0, 2]
        dx, dy = target[:2] - P.p[0, :2]
        fx = math.cos(yaw) * dx + math.sin(yaw) * dy
        fy = -math.sin(yaw) * dx + math.cos(yaw) * dy
        d2 = fx * fx + fy * fy
        if d2 < 1e-6 or fx <= 0:
            return 0.0, 0.0
        speed = min(self.max_speed, max(0.0, fx / self.lead_s))
        return speed, speed * 2.0 * fy / d2  # ω = v·κ, κ = 2y / L²

    def tick(self) -> None:
        t = self.now_ns()
        v, w = self.command(t / 1e9)
        self.publish("/control/steering", SteeringCommand(t, "sim_pilot", v, w))


class ScriptFeed(Component):
    """Script mode: the motor controllers are told what the scripted wheels turn (slip
    included, so wheel odometry over-reads distance as on the field), without feedback —
    their encoders and currents then tell the story of the scripted path."""

    def __init__(self, script: ScriptedVehicle, rate_hz: float = 20.0) -> None:
        super().__init__("sim/script_feed")
        self.script = script
        self.rate_hz = rate_hz

    def on_start(self) -> None:
        self.every(1.0 / self.rate_hz, self.tick)

    def command(self, t: float) -> SteeringCommand:
        j = self.script.joint_velocities(t)
        r = self.script.wheel_radius
        t_ns = int(round(t * 1e9))
        if "traction" in j:
            v = j["traction"] * r
            steer = j["steering"]
            return SteeringCommand(t_ns, "sim_script", v, v * math.tan(steer) / self.script.wheelbase,
                                   steering_angle_rad=steer)
        vl, vr = j["left"] * r, j["right"] * r
        return SteeringCommand(t_ns, "sim_script", 0.5 * (vl + vr), (vr - vl) / self.script.track)

    def tick(self) -> None:
        self.publish("/control/steering", self.command(self.now_ns() / 1e9))


@dataclass
class Simulation:
    scenario: Scenario
    vehicle_cfg: Vehicle
    world: World
    vehicle: SimVehicle
    sources: dict[str, Any]
    rt: Runtime
    drivers: dict[str, Any] = field(default_factory=dict)
    emulators: dict[str, Any] = field(default_factory=dict)
    pumps: dict[str, SourcePump] = field(default_factory=dict)
    missing: dict[str, str] = field(default_factory=dict)
    truth: TruthPublisher | None = None
    motion: str = "script"

    def sensor_topics(self) -> dict[str, list[str]]:
        """Per device, the topics its driver (or pump) published so far."""
        out: dict[str, list[str]] = {}
        for name in self.vehicle_cfg.devices:
            out[name] = sorted(t for t in self.rt.bus.counts if t.startswith(f"/{name}/"))
        return out


def _emulator_available(kind: DriverType) -> str | None:
    """None if the emulator and driver classes of this kind import, else the reason."""
    from agrihil.drivers.registry import driver_class, emulator_class

    try:
        emulator_class(kind)
        if SENSOR_KINDS.get(kind) != "camera":
            driver_class(kind)
    except UserError as exc:
        return str(exc)
    return None


def build_simulation(scenario: Scenario, cfg: Vehicle, *, rt: Runtime | None = None,
                     motion: str = "script", wire: str = "mem",
                     render_scale: float | None = None, truth: bool = True,
                     pilot: bool = True) -> Simulation:
    """Everything of one simulated run, added to ``rt`` (a new lockstep Runtime by default).

    ``pilot=False`` leaves ``/control/steering`` to a controller of the caller's (closed-loop
    runs with perception and control); ``Drive`` still turns it into motor commands."""
    if render_scale is not None:
        cam = scenario.sensors.camera.model_copy(update={"render_scale": render_scale})
        scenario = scenario.model_copy(update={"sensors": scenario.sensors.model_copy(update={"camera": cam})})
    rt = rt or Runtime("lockstep", seed=scenario.seed)
    world = World(scenario)
    script = ScriptedVehicle(world, cfg, scenario)
    motors = {n: d for n, d in cfg.devices.items() if d.driver in MOTOR_DRIVERS}
    emulators: dict[str, Any] = {}
    if motion == "motors":
        if not motors or cfg.drive is None:
            raise UserError(f"vehicle {cfg.name} has no motor controllers and drive section; "
                            "use motion 'script'")
        vehicle: SimVehicle = DrivenVehicle(world, cfg, scenario, lambda: _joints(cfg, emulators))
    elif motion == "script":
        vehicle = script
    else:
        raise UserError(f"motion must be 'script' or 'motors', got {motion!r}")
    sources = build_sources(cfg, world, vehicle, scenario)
    sim = Simulation(scenario, cfg, world, vehicle, sources, rt, emulators=emulators, motion=motion)
    if truth:
        sim.truth = TruthPublisher(world, vehicle)
        for s in sources.values():
            if isinstance(s, CameraSource):
                s.truth = rt.bus.publish
        rt.add(sim.truth)
    if isinstance(vehicle, DrivenVehicle):
        rt.add(VehicleStepper(vehicle))
    for name, dev in cfg.devices.items():
        _add_device(sim, name, dev, wire)
    if cfg.drive is not None and any(n in sim.emulators for n in motors):
        from agrihil.control.drive import Drive

        rt.add(Drive(cfg))
        if pilot:
            rt.add(ScriptPilot(script, vehicle, cfg) if motion == "motors" else ScriptFeed(script))
    return sim


def _add_device(sim: Simulation, name: str, dev: Device, wire: str) -> None:
    from agrihil.drivers.registry import build_driver, build_emulator

    rt = sim.rt
    if dev.driver in MOTOR_DRIVERS:
        reason = _emulator_available(dev.driver)
        if reason:
            sim.missing[name] = reason
            return
        sim.emulators[name] = rt.add(build_emulator(f"{name}/emulator", dev, None))
        sim.drivers[name] = rt.add(build_driver(name, dev))
        return
    source = sim.sources.get(name)
    if source is None:
        return
    reason = _emulator_available(dev.driver)
    if reason:
        sim.missing[name] = reason
        sim.pumps[name] = rt.add(SourcePump(name, source, device_rate_hz(dev)))
        return
    if SENSOR_KINDS[dev.driver] == "camera":
        sim.emulators[name] = rt.add(build_emulator(name, dev, source))
        return
    from agrihil.drivers.pairs import build_pair, mem_url

    url = None
    if wire == "mem":  # the bytes take the time the device's serial line needs
        from agrihil.drivers.stream import wire_baudrate
        from agrihil.drivers.transport import parse_url

        # the drivers' own rule (USB CDC ttyACM: full speed; tcp: none), so the time the pipe
        # takes is the time the driver subtracts to find a message's first byte
        url = mem_url(name, baudrate=wire_baudrate(parse_url(dev.url)))
    driver, emulator = build_pair(name, dev, source, wire, url=url, rt=rt)  # type: ignore[arg-type]
    if wire != "tcp":
        rt.add(emulator)
    sim.emulators[name] = emulator
    sim.drivers[name] = rt.add(driver)


def _joints(cfg: Vehicle, emulators: dict[str, Any]) -> dict[str, float]:
    """Wheel joint speeds (rad/s) and steering angle (rad) as the emulated drives move them."""
    out: dict[str, float] = {}
    d = cfg.drive
    if d is None:
        return out
    for role in ("left", "right", "traction", "steering"):
        ref = getattr(d, role)
        if ref is None:
            continue
        dev, _, ch = ref.partition(":")
        emu = emulators.get(dev)
        if emu is None:
            continue
        vel, pos = emu.joint_state(int(ch) if ch else 1)
        out[role] = pos if role == "steering" else vel
    return out


def device_figures(sim: Simulation, duration_s: float) -> dict[str, dict[str, float]]:
    """Per device: frames, rate and decode errors, from the bus and the drivers' counters."""
    out: dict[str, dict[str, float]] = {}
    counts = sim.rt.bus.counts
    for name, dev in sim.vehicle_cfg.devices.items():
        topics = [t for t in counts if t.startswith(f"/{name}/") and not t.endswith("/raw")
                  and not t.endswith("/command")]
        main = max(topics, key=lambda t: counts[t], default=None)
        frames = counts[main] if main else 0
        errors = 0
        drv = sim.drivers.get(name) or sim.emulators.get(name)
        if drv is not None:
            errs = getattr(drv, "errors", None)
            if errs:
                errors += int(sum(errs.values()))
            c = getattr(drv, "counts", None) or {}
            errors += int(sum(v for k, v in dict(c).items()
                              if k in ("bad_frames", "bad_emcy", "bad_command", "tx_error")))
        out[name] = {"frames_count": frames, "rate_hz": frames / duration_s if duration_s else 0.0,
                     "decode_errors_count": errors}
    return out

