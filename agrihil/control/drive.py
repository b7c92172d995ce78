"""Drive kinematics and the ``Drive`` component between control and the motor drivers.

Pure kinematics (REP-103 base_link: x forward, y left, yaw counter-clockwise):

- differential (seed 003's two driven front wheels; base_link on the drive axle):
  ``v_l = v − ω·b/2``, ``v_r = v + ω·b/2`` (track ``b``), wheel rate = v/r; back:
  ``v = (v_r + v_l)/2``, ``ω = (v_r − v_l)/b``;
- Ackermann (seed 004's tractor; bicycle model, base_link under the rear axle, wheelbase
  ``L``): ``ω = v·tan δ / L``, ``δ = atan(ω·L / v)``; the traction joint turns the rear wheels.

Odometry integrates wheel *position* increments (encoder counts, so nothing is lost between
states) with the midpoint rule: ``x += Δs·cos(yaw + Δyaw/2)``.

The ``Drive`` component subscribes ``SteeringCommand`` on ``/control/steering``, limits
speed, acceleration, yaw rate, steering angle and steering rate from ``DriveConfig`` /
``Dimensions``, and publishes ``MotorCommand`` on ``/<device>/command`` for the devices the
``drive`` section names (``device`` or ``device:channel``). It subscribes their
``/<device>/state`` and publishes ``Odometry`` on ``/odom``. It knows the motor drivers only
by those bus messages. A new steering command is sent at once (issue 19's latency budget: the
50 Hz tick alone would add up to 20 ms); the tick keeps the ramps going, the watchdog and the
odometry, and each send limits by the time since the last one. A stale steering command (older than ``control.watchdog_s``) ramps
the speed to zero; a motor in FAULT makes the drive command zero until it recovers.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from agrihil.config import Vehicle, VehicleKind
from agrihil.messages import (
    DiagnosticLevel,
    DriveState,
    MotorCommand,
    MotorMode,
    MotorState,
    Odometry,
    SteeringCommand,
)
from agrihil.runtime import Component

# --------------------------------------------------------------------------- kinematics


def diff_wheel_speeds(v: float, w: float, track_m: float) -> tuple[float, float]:
    """(left, right) wheel ground speeds in m/s for body speed v (m/s) and yaw rate w (rad/s)."""
    half = track_m / 2.0
    return v - w * half, v + w * half


def diff_body_speed(v_left: float, v_right: float, track_m: float) -> tuple[float, float]:
    """(v, w) from wheel ground speeds."""
    return (v_left + v_right) / 2.0, (v_right - v_left) / track_m


def ackermann_yaw_rate(v: float, steer_rad: float, wheelbase_m: float) -> float:
    return v * math.tan(steer_rad) / wheelbase_m


def ackermann_steer_angle(v: float, w: float, wheelbase_m: float) -> float | None:
    """Steering angle for (v, w); None when standing still (any angle turns on the spot 0)."""
    if abs(v) < 1e-6:
        return None
    return math.atan(w * wheelbase_m / v)


@dataclass
class Pose2D:
    x: float = 0.0
    y: float = 0.0
    yaw: float = 0.0

    def advance(self, ds: float, dyaw: float) -> None:
        mid = self.yaw + dyaw / 2.0
        self.x += ds * math.cos(mid)
        self.y += ds * math.sin(mid)
        self.yaw = math.atan2(math.sin(self.yaw + dyaw), math.cos(self.yaw + dyaw))


def diff_increment(d_left_m: float, d_right_m: float, track_m: float) -> tuple[float, float]:
    """(Δs, Δyaw) from wheel travel increments."""
    return (d_left_m + d_right_m) / 2.0, (d_right_m - d_left_m) / track_m


def ackermann_increment(d_m: float, steer_rad: float, wheelbase_m: float) -> tuple[float, float]:
    return d_m, d_m * math.tan(steer_rad) / wheelbase_m


def rate_limit(current: float, target: float, max_rate: float, dt: float) -> float:
    step = max_rate * dt
    return current + max(-step, min(step, target - current))


# --------------------------------------------------------------------------- component


def _ref(ref: str | None) -> tuple[str, int] | None:
    if ref is None:
        return None
    dev, _, ch = ref.partition(":")
    return dev, int(ch) if ch else 1


class Drive(Component):
    """SteeringCommand → limited MotorCommands; MotorStates → Odometry."""

    def __init__(self, vehicle: Vehicle, name: str = "drive", rate_hz: float = 50.0) -> None:
        super().__init__(name)
        if vehicle.drive is None:
            raise ValueError(f"vehicle {vehicle.name} has no drive section")
        self.cfg = vehicle.drive
        self.dims = vehicle.dimensions
        self.kind = vehicle.kind
        self.rate_hz = rate_hz
        self.watchdog_ns = int(vehicle.control.watchdog_s * 1e9)
        self.radius = self.dims.wheel_radius_m
        if self.kind == VehicleKind.DIFFERENTIAL:
            self.joints = {"left": _ref(self.cfg.left), "right": _ref(self.cfg.right)}
        else:
            self.joints = {"traction": _ref(self.cfg.traction), "steering": _ref(self.cfg.steering)}
        self.max_steer = math.radians(self.dims.max_steer_deg or 35.0)
        self.cmd: SteeringCommand | None = None
        self.cmd_ns = 0
        self.speed = 0.0  # limited, as sent
        self.yaw_rate = 0.0
        self.steer = 0.0
        self.pose = Pose2D()
        self.states: dict[tuple[str, int], MotorState] = {}
        self._last_pos: dict[str, float] = {}
        self._sent_ns: int | None = None
        self.faulted = False

    def on_start(self) -> None:
        self.subscribe("/control/steering", self.on_steering)
        for dev in {j[0] for j in self.joints.values() if j}:
            self.subscribe(f"/{dev}/state", self.on_state)
        self.every(1.0 / self.rate_hz, self.tick)

    def on_steering(self, cmd: SteeringCommand) -> None:
        if not all(math.isfinite(v) for v in (cmd.speed_mps, cmd.yaw_rate_rad_s)):
            self.report(DiagnosticLevel.WARN, "SteeringCommand with a non-finite speed or yaw rate ignored")
            return
        self.cmd, self.cmd_ns = cmd, self.now_ns()
        self._command()

    def on_state(self, s: MotorState) -> None:
        self.states[(s.device, s.channel)] = s

    # -- limits ----------------------------------------------------------------------
    def _wanted(self) -> tuple[float, float, float | None]:
        c = self.cmd
        if c is None or self.now_ns() - self.cmd_ns > self.watchdog_ns or self.faulted:
            return 0.0, 0.0, None
        v = max(-self.cfg.max_speed_mps, min(self.cfg.max_speed_mps, c.speed_mps))
        w = max(-self.cfg.max_yaw_rate_rad_s, min(self.cfg.max_yaw_rate_rad_s, c.yaw_rate_rad_s))
        return v, w, c.steering_angle_rad

    def tick(self) -> None:
        self._command()
        self._odometry(self.now_ns())

    def _command(self) -> None:
        """The limited motor commands now; the limits ramp over the time since the last send."""
        now = self.now_ns()
        period = 1.0 / self.rate_hz
        dt = period if self._sent_ns is None else min(period, (now - self._sent_ns) / 1e9)
        self._sent_ns = now
        self.faulted = any(s.state in (DriveState.FAULT, DriveState.OFFLINE)
                           for s in self.states.values())
        v, w, steer = self._wanted()
        self.speed = rate_limit(self.speed, v, self.cfg.max_accel_mps2, dt)
        if self.kind == VehicleKind.DIFFERENTIAL:
            # yaw rate scales with the ramped speed so the path curvature is kept while
            # accelerating; a turn on the spot (v = 0) is rate-limited on its own
            if abs(v) > 1e-6:
                w_eff = w * self.speed / v
            else:
                w_eff = rate_limit(self.yaw_rate, w, self.cfg.max_accel_mps2 * 2 / self.dims.track_m, dt)
            self.yaw_rate = w_eff
            vl, vr = diff_wheel_speeds(self.speed, w_eff, self.dims.track_m)
            self._send("left", MotorMode.VELOCITY, vl / self.radius, now)
            self._send("right", MotorMode.VELOCITY, vr / self.radius, now)
        else:
            if steer is None:
                steer = ackermann_steer_angle(v, w, self.dims.wheelbase_m or 1.0)
            if steer is not None:
                steer = max(-self.max_steer, min(self.max_steer, steer))
                self.steer = rate_limit(self.steer, steer, math.radians(self.cfg.max_steer_rate_deg_s), dt)
            self._send("traction", MotorMode.VELOCITY, self.speed / self.radius, now)
            self._send("steering", MotorMode.POSITION, self.steer, now)

    def _send(self, role: str, mode: MotorMode, value: float, now: int) -> None:
        j = self.joints.get(role)
        if j is None:
            return
        self.publish(f"/{j[0]}/command", MotorCommand(now, j[0], j[1], mode, value))

    # -- odometry --------------------------------------------------------------------
    def _joint(self, role: str) -> MotorState | None:
        j = self.joints.get(role)
        return self.states.get(j) if j else None

    def _delta(self, role: str, s: MotorState) -> float:
        last = self._last_pos.get(role)
        self._last_pos[role] = s.position_rad
        return 0.0 if last is None else s.position_rad - last

    def _odometry(self, now: int) -> None:
        if self.kind == VehicleKind.DIFFERENTIAL:
            left, right = self._joint("left"), self._joint("right")
            if left is None or right is None:
                return
            dl = self._delta("left", left) * self.radius
            dr = self._delta("right", right) * self.radius
            ds, dyaw = diff_increment(dl, dr, self.dims.track_m)
            v, w = diff_body_speed(left.velocity_rad_s * self.radius,
                                   right.velocity_rad_s * self.radius, self.dims.track_m)
            steer = None
        else:
            trac, st = self._joint("traction"), self._joint("steering")
            if trac is None:
                return
            steer = st.position_rad if st is not None else self.steer
            d = self._delta("traction", trac) * self.radius
            ds, dyaw = ackermann_increment(d, steer, self.dims.wheelbase_m or 1.0)
            v = trac.velocity_rad_s * self.radius
            w = ackermann_yaw_rate(v, steer, self.dims.wheelbase_m or 1.0)
        self.pose.advance(ds, dyaw)
        self.publish("/odom", Odometry(now, self.pose.x, self.pose.y, self.pose.yaw, v, w, steer))
