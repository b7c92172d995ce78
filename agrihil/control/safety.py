"""The safety supervisor: every motion request passes through one state machine.

States (``SafetyLevel``) and what moves between them::

    idle ──arm──▶ armed ──inputs fresh, perception valid, a request──▶ active
      ▲                                                                  │ a stop condition
      │                                   stopping ◀─────────────────────┘ (or stop/estop)
      │                                      │ speed reached 0
      │                 resume (operator) ◀─ stopped
      └── (never automatic)                  fault ◀── drive fault / heartbeat loss / EMCY

- **requests**: ``SteeringCommand`` on ``/control/request`` (any controller: ``rows``,
  ``leader``, ``teleop``). Passed on to ``/control/steering`` (what ``Drive`` consumes) only
  in ``active``; a request beyond a limit (``drive.max_speed_mps``, ``max_yaw_rate_rad_s``,
  reverse, non-finite) is not passed on and stops the vehicle.
- **acquisition** (row following with ``control.acquire_distance_m`` > 0): until the first
  valid row estimate the supervisor sees (a resume does not start it again), failed frames
  are counted (``failed_before_rows``) but not towards ``max_invalid_frames`` — a vehicle
  standing with its scan line between the plants has not lost its rows, it has not found
  them. What may move it then is only the row follower's acquisition creep: a request faster
  than ``acquire_speed_mps`` or with a yaw rate or steering angle stops the vehicle, and so
  does no valid estimate within ``acquire_time_s`` of the creep's start ("no rows acquired in
  10 s of acquisition creep"; the follower stops it after ``acquire_distance_m``). The first
  valid estimate is a transition (``active``, "rows acquired on /rows/lidar"); from then on
  every failed frame counts, on every row topic.
- **stop conditions** in ``armed``/``active``: a required input older than its age limit
  (``control.input_max_age_s`` plus the mode's own: the request topic at ``watchdog_s``, the
  row or leader topic at three times that); ``control.max_invalid_frames`` consecutive
  failed perception frames (``RowEstimate.valid`` false, ``LeaderEstimate.detected`` false;
  seed 003 §3.2.4: "if the detection has failed several times consecutively, the robot needs
  to be stopped"); a stop request of a component (``SafetyState`` on ``/rows/gridmap/stop``,
  ``/control/rows/stop``, ...); an operator ``stop``/``estop`` on ``/safety/command``.
- **faults**: a drive's ``MotorState`` in FAULT or OFFLINE (the CANopen driver latches
  heartbeat loss, EMCY, bus-off into it at once) or an ERROR Diagnostic of a drive naming
  heartbeat or EMCY → ``fault``; the output still ramps down, since a drive that still
  answers should not be left running.
- **bounded deceleration**: in ``stopping``/``fault`` the speed ramps to zero at
  ``control.stop_decel_mps2`` (``estop_decel_mps2`` for an e-stop) with the last request's
  path curvature kept (yaw rate scales with speed), so a stop does not swerve. Stop distance
  from speed v after the decision: v² / (2 a) (0.16 m from 0.4 m/s at 0.5 m/s²).
- **resume** only on an operator ``resume`` (``/safety/command``), and only when no drive
  is faulted: → ``armed``, which goes ``active`` again once its inputs are fresh.

Every transition is published as ``SafetyState`` on ``/safety/state`` with its reason (the
recorder records it), and kept in :attr:`SafetySupervisor.events` for figures. A drive or
input missing at ``arm`` leaves the supervisor ``idle`` with the reason said in one line.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

from agrihil.clock import to_ns
from agrihil.config import ControlMode, Vehicle
from agrihil.messages import (
    DiagnosticLevel,
    Diagnostic,
    DriveState,
    LeaderEstimate,
    MotorState,
    RowEstimate,
    SafetyAction,
    SafetyCommand,
    SafetyLevel,
    SafetyState,
    SteeringCommand,
)
from agrihil.runtime import Component

REQUEST_TOPIC = "/control/request"
STEERING_TOPIC = "/control/steering"
STATE_TOPIC = "/safety/state"
COMMAND_TOPIC = "/safety/command"
STOP_REQUEST_TOPICS = ("/rows/gridmap/stop", "/control/rows/stop", "/control/leader/stop")
MOVING = (SafetyLevel.ACTIVE, SafetyLevel.STOPPING, SafetyLevel.FAULT)


def stop_distance_m(speed_mps: float, decel_mps2: float, delay_s: float = 0.0) -> float:
    """Distance covered from the moment a stop is due: ``v·delay + v²/(2a)``."""
    return speed_mps * delay_s + speed_mps * speed_mps / (2.0 * decel_mps2)


@dataclass(frozen=True)
class SafetyEvent:
    """One transition, as figures list it."""

    t_s: float
    state: str
    reason: str

    def as_dict(self) -> dict[str, Any]:
        return {"t_s": round(self.t_s, 3), "state": self.state, "reason": self.reason}


def required_inputs(vehicle: Vehicle) -> dict[str, float]:
    """Topic → age limit (s) the vehicle's control mode needs, plus ``input_max_age_s``."""
    c = vehicle.control
    need: dict[str, float] = {REQUEST_TOPIC: c.watchdog_s}
    for topic in perception_topics(vehicle):
        need[topic] = 3.0 * c.watchdog_s
    need.update(c.input_max_age_s)
    return need


def perception_topics(vehicle: Vehicle) -> list[str]:
    c = vehicle.control
    if c.mode == ControlMode.ROW_FOLLOWING:
        if c.row_source == "fused":
            return [f"/rows/{s}" for s in fused_sources(vehicle)]
        return [f"/rows/{c.row_source}"]
    if c.mode == ControlMode.LEADER_FOLLOWING:
        return ["/leader"]
    return []


def fused_sources(vehicle: Vehicle) -> list[str]:
    """The row sources whose pipelines the vehicle runs (``rows_lidar`` → ``lidar``)."""
    return [p.removeprefix("rows_") for p in vehicle.pipelines
            if p in ("rows_lidar", "rows_gridmap", "rows_camera")]


def drive_devices(vehicle: Vehicle) -> list[str]:
    d = vehicle.drive
    if d is None:
        return []
    refs = (d.left, d.right, d.traction, d.steering)
    return sorted({r.split(":")[0] for r in refs if r})


class SafetySupervisor(Component):
    """``/control/request`` → ``/control/steering`` through the state machine above."""

    def __init__(self, vehicle: Vehicle, name: str = "safety", rate_hz: float = 50.0) -> None:
        super().__init__(name)
        c = vehicle.control
        self.max_speed = vehicle.drive.max_speed_mps if vehicle.drive else c.speed_mps
        self.max_yaw_rate = vehicle.drive.max_yaw_rate_rad_s if vehicle.drive else 1.0
        self.stop_decel = c.stop_decel_mps2
        self.estop_decel = c.estop_decel_mps2
        self.max_invalid = c.max_invalid_frames
        self.ages = {t: int(a * 1e9) for t, a in required_inputs(vehicle).items()}
        self.perception = perception_topics(vehicle)
        self.drives = drive_devices(vehicle)
        self.rate_hz = rate_hz
        self.state = SafetyLevel.IDLE
        self.reason = ""
        self.events: list[SafetyEvent] = []
        self.last_seen: dict[str, int] = {}
        self.invalid: dict[str, int] = {t: 0 for t in self.perception}
        self.drive_faults: dict[str, str] = {}
        self.request: SteeringCommand | None = None
        self.speed = 0.0  # what was last sent
        self.curvature = 0.0
        self.decel = self.stop_decel
        self.counts = {"requests": 0, "passed": 0, "refused": 0, "failed_before_rows": 0}
        creeps = c.mode == ControlMode.ROW_FOLLOWING and c.acquire_distance_m > 0
        self.creep_speed = c.acquire_speed_mps if creeps else None  # None: no creep allowed
        self.creep_time_ns = to_ns(c.acquire_time_s)
        self.acquired = False  # a valid perception frame seen (in any state, kept on resume)
        self.creep_since: int | None = None

    # -- wiring ----------------------------------------------------------------------
    def on_start(self) -> None:
        self.subscribe(REQUEST_TOPIC, self.on_request)
        self.subscribe(COMMAND_TOPIC, self.on_command)
        for topic in self.ages:
            if topic != REQUEST_TOPIC:
                self.subscribe(topic, lambda m, t=topic: self.on_input(t, m))
        for topic in STOP_REQUEST_TOPICS:
            self.subscribe(topic, self.on_stop_request)
        for dev in self.drives:
            self.subscribe(f"/{dev}/state", self.on_motor)
        self.subscribe("/diagnostics", self.on_diagnostic)
        self.every(1.0 / self.rate_hz, self.tick)
        self._transition(SafetyLevel.IDLE, "started")

    # -- inputs ----------------------------------------------------------------------
    def on_input(self, topic: str, msg: Any) -> None:
        self.last_seen[topic] = self.now_ns()
        ok = None
        if isinstance(msg, RowEstimate):
            ok = msg.valid
        elif isinstance(msg, LeaderEstimate):
            ok = msg.detected
        if ok is None or topic not in self.invalid:
            return
        if not self.acquired and self.creep_speed is not None:
            if not ok:
                self.counts["failed_before_rows"] += 1
                return
            self.acquired = True
            if self.state == SafetyLevel.ACTIVE:
                self._transition(SafetyLevel.ACTIVE, f"rows acquired on {topic}; following "
                                 f"{self.request.source if self.request else 'rows'}")
        self.invalid[topic] = 0 if ok else self.invalid[topic] + 1
        if all(n >= self.max_invalid for n in self.invalid.values()):
            self._stop(f"{topic}: {self.invalid[topic]} consecutive failed perception frames "
                       f"(limit {self.max_invalid})")

    def on_stop_request(self, msg: SafetyState) -> None:
        self._stop(f"stop requested: {msg.reason}")

    def on_motor(self, s: MotorState) -> None:
        key = f"{s.device}:{s.channel}"
        if s.state in (DriveState.FAULT, DriveState.OFFLINE):
            why = "; ".join(s.faults) or s.state.value
            self.drive_faults[key] = why
            self._fault(f"drive {key} {s.state.value}: {why}")
        else:
            self.drive_faults.pop(key, None)

    def on_diagnostic(self, d: Diagnostic) -> None:
        if d.name in self.drives and d.level >= DiagnosticLevel.ERROR:
            text = d.message.lower()
            if "heartbeat" in text or "emcy" in text or "emergency" in text:
                self.drive_faults.setdefault(d.name, d.message)
                self._fault(f"drive {d.name}: {d.message}")

    def on_command(self, cmd: SafetyCommand) -> None:
        who = f" ({cmd.source})" if cmd.source else ""
        if cmd.action == SafetyAction.ARM:
            self._arm("arm", f"armed{who}", SafetyLevel.IDLE)
        elif cmd.action == SafetyAction.RESUME:
            self._arm("resume", f"resumed{who}", SafetyLevel.STOPPED, SafetyLevel.FAULT)
        elif cmd.action == SafetyAction.STOP:
            self._stop(f"operator stop{who}")
        elif cmd.action == SafetyAction.ESTOP:
            self.decel = self.estop_decel
            self._stop(f"e-stop{who}", force=True)
        else:
            self.report(DiagnosticLevel.WARN, f"/safety/command: unknown action {cmd.action!r} "
                        "(expected arm, resume, stop or estop)")

    def on_request(self, cmd: SteeringCommand) -> None:
        self.counts["requests"] += 1
        self.last_seen[REQUEST_TOPIC] = self.now_ns()
        bad = self._over_limit(cmd)
        if bad and self.state in (SafetyLevel.ARMED, SafetyLevel.ACTIVE):
            self._stop(f"request from {cmd.source or '?'} beyond a limit: {bad}")
            return
        if bad:
            self.counts["refused"] += 1
            return
        creeping = self.creep_speed is not None and not self.acquired
        moves = self.state == SafetyLevel.ACTIVE or (self.state == SafetyLevel.ARMED
                                                     and self._ready() is None)
        if creeping and moves:
            bad = self._over_creep(cmd)
            if bad:
                self._stop(f"request from {cmd.source or '?'} before rows were acquired: {bad}")
                return
        self.request = cmd
        if self.state == SafetyLevel.ARMED and moves:
            if creeping:
                self.creep_since = self.now_ns()
                self._transition(SafetyLevel.ACTIVE, f"inputs fresh; {cmd.source} creeping to "
                                 f"acquire rows (≤ {self.creep_speed:g} m/s straight ahead)")
            else:
                self._transition(SafetyLevel.ACTIVE, f"inputs fresh; following {cmd.source}")
        if self.state == SafetyLevel.ACTIVE:
            self._pass(cmd)

    # -- decisions -------------------------------------------------------------------
    def _over_limit(self, c: SteeringCommand) -> str | None:
        if not all(math.isfinite(v) for v in (c.speed_mps, c.yaw_rate_rad_s)):
            return "non-finite speed or yaw rate"
        if c.speed_mps < -1e-9:
            return f"reverse speed {c.speed_mps:.2f} m/s"
        if c.speed_mps > self.max_speed * 1.001:
            return f"speed {c.speed_mps:.2f} m/s > {self.max_speed:.2f} m/s"
        if abs(c.yaw_rate_rad_s) > self.max_yaw_rate * 1.001:
            return f"yaw rate {c.yaw_rate_rad_s:.2f} rad/s > {self.max_yaw_rate:.2f} rad/s"
        return None

    def _over_creep(self, c: SteeringCommand) -> str | None:
        """The acquisition creep's limits: slow, straight ahead."""
        if c.speed_mps > self.creep_speed * 1.001:
            return f"speed {c.speed_mps:.2f} m/s > acquisition creep {self.creep_speed:.2f} m/s"
        if abs(c.yaw_rate_rad_s) > 1e-6 or abs(c.steering_angle_rad or 0.0) > 1e-6:
            return "steering (the acquisition creep goes straight ahead)"
        return None

    def _stale(self) -> str | None:
        now = self.now_ns()
        for topic, limit in self.ages.items():
            seen = self.last_seen.get(topic)
            if seen is None:
                return f"{topic}: nothing received yet"
            if now - seen > limit:
                return (f"{topic}: no message for {(now - seen) / 1e9:.2f} s "
                        f"(limit {limit / 1e9:.2f} s)")
        return None

    def _ready(self) -> str | None:
        """Why the vehicle may not move now (None: it may)."""
        if self.drive_faults:
            k, why = next(iter(sorted(self.drive_faults.items())))
            return f"drive {k}: {why}"
        failed = [t for t, n in self.invalid.items() if n >= self.max_invalid]
        if failed:
            return f"{failed[0]}: perception failing"
        return self._stale()

    def _arm(self, action: str, reason: str, *from_states: SafetyLevel) -> None:
        if self.state not in from_states:
            self.report(DiagnosticLevel.WARN, f"{action} refused in state "
                        f"{self.state.value} (allowed in {', '.join(s.value for s in from_states)})")
            return
        if self.drive_faults:
            k, why = next(iter(sorted(self.drive_faults.items())))
            self._refuse(f"{action} refused: drive {k}: {why}")
            return
        self.decel = self.stop_decel
        self.invalid = {t: 0 for t in self.invalid}
        self.creep_since = None
        self._transition(SafetyLevel.ARMED, reason)

    def _refuse(self, reason: str) -> None:
        self.reason = reason
        self.publish(STATE_TOPIC, SafetyState(self.now_ns(), self.state, reason))
        self.events.append(SafetyEvent(self.now_ns() / 1e9, self.state.value, reason))
        self.report(DiagnosticLevel.WARN, reason)

    def _stop(self, reason: str, force: bool = False) -> None:
        if self.state in (SafetyLevel.ACTIVE, SafetyLevel.ARMED) or (
                force and self.state == SafetyLevel.STOPPING):
            nxt = SafetyLevel.STOPPING if self.speed > 1e-6 else SafetyLevel.STOPPED
            self._transition(nxt, reason)

    def _fault(self, reason: str) -> None:
        if self.state in (SafetyLevel.ARMED, SafetyLevel.ACTIVE, SafetyLevel.STOPPING,
                          SafetyLevel.STOPPED):  # idle: not moving; fault: said already
            self._transition(SafetyLevel.FAULT, reason)  # the first reason stays

    def _transition(self, state: SafetyLevel, reason: str) -> None:
        if state == self.state and reason == self.reason:
            return
        self.state, self.reason = state, reason
        now = self.now_ns()
        self.events.append(SafetyEvent(now / 1e9, state.value, reason))
        self.publish(STATE_TOPIC, SafetyState(now, state, reason))
        level = DiagnosticLevel.WARN if state in (SafetyLevel.STOPPING, SafetyLevel.STOPPED,
                                                  SafetyLevel.FAULT) else DiagnosticLevel.OK
        self.report(level, f"{state.value}: {reason}", state=state.value)

    # -- output ----------------------------------------------------------------------
    def _pass(self, cmd: SteeringCommand) -> None:
        self.counts["passed"] += 1
        self.speed = cmd.speed_mps
        self.curvature = cmd.yaw_rate_rad_s / cmd.speed_mps if cmd.speed_mps > 1e-6 else 0.0
        self.publish(STEERING_TOPIC, cmd)

    def tick(self) -> None:
        if self.state in (SafetyLevel.ARMED, SafetyLevel.ACTIVE):
            why = self._stale()
            if why is not None and self.state == SafetyLevel.ACTIVE:
                self._stop(why)
            if (self.state == SafetyLevel.ACTIVE and not self.acquired
                    and self.creep_since is not None
                    and self.now_ns() - self.creep_since > self.creep_time_ns):
                self._stop(f"no rows acquired in {self.creep_time_ns / 1e9:g} s of "
                           "acquisition creep")
        if self.state == SafetyLevel.ACTIVE:
            return  # requests pass as they come
        if self.state in (SafetyLevel.STOPPING, SafetyLevel.FAULT):
            self.speed = max(0.0, self.speed - self.decel / self.rate_hz)
            if self.speed <= 0.0 and self.state == SafetyLevel.STOPPING:
                self._transition(SafetyLevel.STOPPED, self.reason)
        else:
            self.speed = 0.0
        self.publish(STEERING_TOPIC, SteeringCommand(
            self.now_ns(), "safety", self.speed, self.speed * self.curvature))

    def figures(self) -> list[dict[str, Any]]:
        return [e.as_dict() for e in self.events]
