"""The simulated vehicle: differential robot and Ackermann tractor kinematics on the terrain.

Two ways to move, one interface (``poses(t_s)`` for any past or present time, vectorised, so
a LiDAR asks for one pose per step):

- ``ScriptedVehicle``: follows the scenario's path (rows with offset/angle/weave, or the
  leader's path behind it) with an acceleration-limited speed profile. The pose is a pure
  function of time. The wheels it *would* turn, slip included, are ``joint_velocities(t)``
  so motor emulators can report plausible encoder speeds.
- ``DrivenVehicle``: integrates wheel joint speeds read from the emulated motor controllers
  (``joint_reader()``), with wheel slip noise, at a fixed step; poses between steps are
  interpolated from its history.

Pose on terrain: z, roll and pitch come from the ground under four wheel contacts
(``terrain.pose_on_ground``). Geometry: base_link on the ground under the rear axle
(Ackermann, front axle ``wheelbase_m`` ahead) or the drive axle (differential; the support
wheels are taken 0.7·length behind it, as on seed 003's robot with its driven front wheels).

Slip: the ground moves by (1 − s) of what a wheel turns; s is a per-wheel first-order
Gauss–Markov process (mean, sigma, time constant from ``sensors.wheels``), sampled on a
fixed 10 ms grid from its own seeded generator, so it is the same in every run.
"""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np

from agrihil.config import Vehicle, VehicleKind
from agrihil.sim.paths import Polyline, distance_travelled
from agrihil.sim.scenario import Scenario, WheelModel
from agrihil.sim.terrain import pose_on_ground
from agrihil.sim.world import Poses, World

SLIP_STEP_S = 0.01


class Slip:
    """Per-wheel slip ratio s(t) on a fixed grid (deterministic, extended on demand)."""

    def __init__(self, model: WheelModel, n_wheels: int, rng: np.random.Generator) -> None:
        self.m = model
        self.n = n_wheels
        self.rng = rng
        self.phi = math.exp(-SLIP_STEP_S / model.slip_tau_s)
        self.values = np.zeros((1, n_wheels))
        self.values[0] = rng.normal(0, 1, n_wheels)

    def at(self, t_s: float) -> np.ndarray:
        k = max(0, int(t_s / SLIP_STEP_S))
        while len(self.values) <= k:
            grow = max(256, k + 1 - len(self.values))
            w = self.rng.normal(0, 1, (grow, self.n)) * math.sqrt(1 - self.phi**2)
            vals = np.empty((grow, self.n))
            prev = self.values[-1]
            for i in range(grow):
                prev = self.phi * prev + w[i]
                vals[i] = prev
            self.values = np.concatenate([self.values, vals])
        return self.m.slip_mean_ratio + self.m.slip_sigma_ratio * self.values[k]


class SimVehicle:
    """Shared geometry and the pose-on-terrain step."""

    def __init__(self, world: World, cfg: Vehicle, scenario: Scenario) -> None:
        self.world = world
        self.cfg = cfg
        self.kind = cfg.kind
        d = cfg.dimensions
        self.track = d.track_m
        self.wheel_radius = d.wheel_radius_m
        if cfg.kind == VehicleKind.ACKERMANN:
            self.wheelbase = float(d.wheelbase_m or 0.6 * d.length_m)
            self.support = self.wheelbase
        else:
            self.wheelbase = float(d.wheelbase_m or 0.7 * d.length_m)
            self.support = -self.wheelbase  # support wheels behind the drive axle
        self.max_steer = math.radians(d.max_steer_deg or 35.0)
        self.slip = Slip(scenario.sensors.wheels, 2, world.rng("wheel_slip"))

    def _on_ground(self, x: np.ndarray, y: np.ndarray, yaw: np.ndarray) -> Poses:
        z, roll, pitch = pose_on_ground(self.world.ground_height, x, y, yaw, self.support,
                                        self.track)
        return Poses.from_xyz_rpy(x, y, z, roll, pitch, yaw)

    def poses(self, t_s: np.ndarray | float) -> Poses:
        raise NotImplementedError

    def pose(self, t_s: float) -> Poses:
        return self.poses(np.array([t_s]))

    def rate_window(self, t_s: float, h: float = 0.01) -> tuple[float, float]:
        """The times a finite difference of the pose at ``t_s`` uses: centred on a script,
        backward on a driven vehicle's history, ending where that history ends (a sensor or
        the truth sampled before the stepper reached ``t_s`` would otherwise difference a
        clamped pose and read about half the speed)."""
        if isinstance(self, ScriptedVehicle):
            return max(0.0, t_s - h), t_s + h
        t1 = min(t_s, self.known_until_s)
        return max(0.0, t1 - h), t1

    @property
    def known_until_s(self) -> float:
        """The latest time :meth:`poses` knows without extrapolating."""
        return math.inf

    def planar_rates(self, t_s: float, h: float = 0.01) -> tuple[float, float]:
        """(forward speed m/s, yaw rate rad/s) by finite difference of the planar pose."""
        t0, t1 = self.rate_window(t_s, h)
        P = self.poses(np.array([t0, t1]))
        dt = max(t1 - t0, 1e-9)
        dx, dy = P.p[1, :2] - P.p[0, :2]
        yaw = P.rpy[:, 2]
        fwd = math.cos(yaw[0]) * dx + math.sin(yaw[0]) * dy
        dyaw = (yaw[1] - yaw[0] + math.pi) % (2 * math.pi) - math.pi
        return fwd / dt, dyaw / dt


class ScriptedVehicle(SimVehicle):
    """Drives the scenario's path; the pose is a pure function of time."""

    def __init__(self, world: World, cfg: Vehicle, scenario: Scenario) -> None:
        super().__init__(world, cfg, scenario)
        p = scenario.path
        self.spec = p
        if p.follow_leader:
            assert world.leader_path is not None
            lp = world.leader_path
            lat = p.lateral_m + p.weave_amplitude_m * np.sin(2 * math.pi * lp.s / p.weave_wavelength_m)
            self.path = lp.offset(lat)
            self.start_s = world.scenario.leader.wait_s  # type: ignore[union-attr]
        else:
            self.path = self._row_path(world, scenario)
            self.start_s = p.wait_s

    @staticmethod
    def _row_path(world: World, scenario: Scenario) -> Polyline:
        p = scenario.path
        sign = -1.0 if p.reverse else 1.0
        end = world.extent[0] + 1.0 if p.reverse else world.extent[1] - 1.0
        d = np.arange(0.0, max(1.0, sign * (end - p.start_x_m)), 0.05)
        x = p.start_x_m + sign * d
        y = (p.lateral_m + math.tan(math.radians(p.heading_offset_deg)) * d
             + p.weave_amplitude_m * np.sin(2 * math.pi * d / p.weave_wavelength_m))
        if world.rows is not None:
            y = y + world.rows.curve(x)  # the path follows curved rows
        return Polyline(np.stack([x, y], 1))

    def s(self, t_s: np.ndarray | float) -> np.ndarray:
        p = self.spec
        s = distance_travelled(t_s, self.start_s, p.speed_mps, p.accel_mps2)
        if p.follow_leader and self.world.leader is not None:
            s = np.minimum(s, np.maximum(0.0, self.world.leader.s(t_s) - p.min_gap_m))
        return s

    def poses(self, t_s: np.ndarray | float) -> Poses:
        fx, fy, fyaw = self.path.at(self.s(np.atleast_1d(np.asarray(t_s, float))))
        x, y, yaw = self.world.field_to_world_pose(fx, fy, fyaw)
        return self._on_ground(x, y, yaw)

    def joint_velocities(self, t_s: float) -> dict[str, float]:
        """What each driven joint turns at t: wheel rad/s (slip included), steering angle rad."""
        v, w = self.planar_rates(t_s)
        s = self.slip.at(t_s)
        r = self.wheel_radius
        if self.kind == VehicleKind.ACKERMANN:
            steer = math.atan2(w * self.wheelbase, v) if abs(v) > 1e-3 else 0.0
            return {"traction": v / (r * (1 - s[0])), "steering": steer}
        vl = v - w * self.track / 2
        vr = v + w * self.track / 2
        return {"left": vl / (r * (1 - s[0])), "right": vr / (r * (1 - s[1]))}


Joints = dict[str, float]


class DrivenVehicle(SimVehicle):
    """Moved by wheel joint speeds from the motor emulators, integrated at ``step_s``.

    ``joint_reader()`` returns ``{"left": rad/s, "right": rad/s}`` (differential) or
    ``{"traction": rad/s, "steering": rad}`` (Ackermann), as the emulated drives move them.
    """

    def __init__(self, world: World, cfg: Vehicle, scenario: Scenario,
                 joint_reader: Callable[[], Joints], start: tuple[float, float, float] | None = None,
                 step_s: float = 0.005) -> None:
        super().__init__(world, cfg, scenario)
        self.joint_reader = joint_reader
        self.step_s = step_s
        if start is None:
            P = ScriptedVehicle(world, cfg, scenario).pose(0.0)
            start = (float(P.p[0, 0]), float(P.p[0, 1]), float(P.rpy[0, 2]))
        # history in growing numpy buffers (amortised doubling): poses(t) interpolates in it
        self._hist = np.zeros((1024, 4))  # t, x, y, yaw
        self._hist[0] = (0.0, start[0], start[1], start[2])
        self._n = 1

    @property
    def t_s(self) -> float:
        return float(self._hist[self._n - 1, 0])

    @property
    def known_until_s(self) -> float:
        return self.t_s

    def step(self) -> None:
        """Advance one fixed step with the joints as they are now (midpoint heading)."""
        j = self.joint_reader()
        t, x, y, yaw = self._hist[self._n - 1]
        s = self.slip.at(t)
        r = self.wheel_radius
        if self.kind == VehicleKind.ACKERMANN:
            v = j.get("traction", 0.0) * r * (1 - s[0])
            steer = max(-self.max_steer, min(self.max_steer, j.get("steering", 0.0)))
            w = v * math.tan(steer) / self.wheelbase
        else:
            vl = j.get("left", 0.0) * r * (1 - s[0])
            vr = j.get("right", 0.0) * r * (1 - s[1])
            v, w = 0.5 * (vl + vr), (vr - vl) / self.track
        dt = self.step_s
        mid = yaw + 0.5 * w * dt
        if self._n == len(self._hist):
            self._hist = np.concatenate([self._hist, np.zeros_like(self._hist)])
        self._hist[self._n] = (t + dt, x + v * dt * math.cos(mid), y + v * dt * math.sin(mid),
                               yaw + w * dt)
        self._n += 1

    def advance_to(self, t_s: float) -> None:
        while self.t_s + self.step_s <= t_s + 1e-12:
            self.step()

    def poses(self, t_s: np.ndarray | float) -> Poses:
        t = np.atleast_1d(np.asarray(t_s, float))
        h = self._hist[: self._n]
        x = np.interp(t, h[:, 0], h[:, 1])
        y = np.interp(t, h[:, 0], h[:, 2])
        yaw = np.interp(t, h[:, 0], h[:, 3])
        return self._on_ground(x, y, yaw)
