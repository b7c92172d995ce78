"""Row following: the guidance row of a row detector → ``SteeringCommand`` on ``/control/request``.

Input: ``RowEstimate`` on ``/rows/<source>`` (``lidar``, ``gridmap``, ``camera``; base_link,
``lateral_offset_m`` = the guidance row's y where it crosses base_link's y axis,
``heading_error_rad`` = its direction, counter-clockwise from base_link x) and wheel odometry
on ``/odom`` (``Drive``).

Each valid estimate's guidance line is put into the odometry frame with the odometry pose *at
the estimate's stamp* (the data's acquisition time), so the detector's latency is not steered
on twice, and a command is computed from it at once and then at ``rate_hz`` with the current odometry
pose — between two camera frames the vehicle keeps steering onto the same line on the ground.

Steering (``control.steering``):

- ``pure_pursuit`` (default; differential and Ackermann): the point of the guidance line at
  ``lookahead_m`` from base_link, κ = 2·y_t / |t|² (t in base_link); ω = v·κ; an Ackermann
  vehicle gets δ = atan(κ·L) (bicycle model, base_link on the rear axle). On a straight row
  the vehicle settles where the *estimated* line crosses its x axis at the look-ahead, so it
  inherits the detector's lateral error that far ahead: the strawberry robot's stereo rows
  are better at 1.2 m than at 2 m (closed loop: p95 1.7 cm against 3.7 cm);
- ``seed003`` (the reference method, seed 003 §3.2.5): the line's lateral offset 2 m ahead
  (``SEED003_AHEAD_M``) mapped to n ∈ [−1, 1] (±1 m and beyond saturate; seed 003's x is
  lateral, here it is base_link y, positive left) and ω = n · ``max_yaw_rate_rad_s``.

Speed: ``control.speed_mps`` (≤ ``drive.max_speed_mps``), lowered so |ω| stays within
``drive.max_yaw_rate_rad_s``, ramped at ``drive.max_accel_mps2``.

**Fused** (``row_source: fused``): every row source the vehicle runs is followed at once. Each
tick takes the lines of the sources whose last valid estimate is fresh (≤ 3 × ``watchdog_s``);
when two or more are fresh their lateral offsets at the look-ahead distance must agree within
``FUSED_AGREEMENT_M`` (seed 003 §3.2.4's rule for its rows: lines that disagree are neglected
as a likely false detection), and the guidance is their mean (offset and heading). One source
alone guides when the others are stale, so losing one sensor does not stop the vehicle.

**Acquisition creep**: a vehicle armed standing sees the rows on one scan line; where that
line falls between the plants of both rows (transplanted hills in phase), no estimate is ever
valid. After ``control.max_invalid_frames`` failed estimates while armed and before any valid
one (where, standing, the supervisor used to stop), the follower requests a slow roll
straight ahead (``acquire_speed_mps``, ramped at ``max_accel_mps2``, yaw rate and steering
angle 0) until the first valid estimate, then follows the rows. No valid estimate within
``acquire_distance_m`` of odometry: a stop request ("no rows acquired after 0.5 m") and no
more requests until the operator resumes (which allows one more creep). The supervisor bounds
the same roll in speed, steering and ``acquire_time_s`` (``safety.py``). A vehicle that
acquires standing within those frames never creeps.

**Headland**: ``control.headland_frames`` consecutive estimates with no crop row in them at
all, over at least ``HEADLAND_M`` of travel (a detector that lost its pose for a few frames
at standstill is not a headland), after rows were followed, mean the rows have ended: a stop
request (``SafetyState``
"stopping" on ``/control/rows/stop``) goes to the safety supervisor and no more requests are
sent. A detector that fails on rows it sees (weeds, disagreement) sends rows with
``valid=False``; the supervisor counts those (seed 003 §3.2.4), not this.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass

from agrihil.config import Vehicle, VehicleKind
from agrihil.control.drive import rate_limit
from agrihil.control.safety import REQUEST_TOPIC, STATE_TOPIC, fused_sources
from agrihil.messages import Odometry, RowEstimate, SafetyLevel, SafetyState, SteeringCommand
from agrihil.runtime import Component

STOP_TOPIC = "/control/rows/stop"
FUSED_AGREEMENT_M = 0.15
HEADLAND_M = 0.5  # travel without any row in view before the rows count as ended
SEED003_FULL_SCALE_M = 1.0  # seed 003 §3.2.5: an offset of ±1 m (and beyond) is ±1
SEED003_AHEAD_M = 2.0  # seed 003 §3.2.5: the offset "2 m in front of the robot"


@dataclass(frozen=True)
class Line:
    """A guidance line: a point on it and its direction angle, in one planar frame."""

    x: float
    y: float
    angle: float

    def to(self, px: float, py: float, yaw: float) -> Line:
        """The same line seen from the pose (px, py, yaw) of that frame."""
        c, s = math.cos(yaw), math.sin(yaw)
        dx, dy = self.x - px, self.y - py
        return Line(c * dx + s * dy, -s * dx + c * dy, _wrap(self.angle - yaw))

    def lateral_at(self, x: float) -> float:
        """y where the line crosses forward distance x (a line in base_link)."""
        c = math.cos(self.angle)
        if abs(c) < 1e-6:
            return math.copysign(math.inf, self.y)
        return self.y + (x - self.x) * math.tan(self.angle)


def _wrap(a: float) -> float:
    return (a + math.pi) % (2 * math.pi) - math.pi


def pure_pursuit_curvature(line: Line, lookahead_m: float) -> float:
    """κ towards the point of ``line`` (base_link) at ``lookahead_m`` ahead: 2·y_t / |t|²."""
    dx, dy = math.cos(line.angle), math.sin(line.angle)
    if dx < 0:  # the row's forward direction is the one ahead of the vehicle
        dx, dy = -dx, -dy
    along = line.x * dx + line.y * dy
    fx, fy = line.x - along * dx, line.y - along * dy  # foot of the perpendicular
    e2 = fx * fx + fy * fy
    s = math.sqrt(max(0.0, lookahead_m * lookahead_m - e2))
    tx, ty = fx + s * dx, fy + s * dy
    d2 = tx * tx + ty * ty
    return 0.0 if d2 < 1e-12 else 2.0 * ty / d2


def seed003_command(line: Line, lookahead_m: float) -> float:
    """Seed 003 §3.2.5: the offset ``lookahead_m`` ahead mapped to [−1, 1] (±1 m saturates)."""
    return max(-1.0, min(1.0, line.lateral_at(lookahead_m) / SEED003_FULL_SCALE_M))


class RowFollower(Component):
    """``/rows/<source>`` + ``/odom`` → ``SteeringCommand`` (source ``rows``)."""

    def __init__(self, vehicle: Vehicle, *, name: str = "rows_follow", rate_hz: float = 20.0,
                 out_topic: str = REQUEST_TOPIC) -> None:
        super().__init__(name)
        c = vehicle.control
        src = c.row_source
        self.sources = fused_sources(vehicle) if src == "fused" else [src]
        if not self.sources:
            raise ValueError(f"vehicle {vehicle.name}: row_source fused, but no rows_* pipeline")
        d = vehicle.drive
        self.max_speed = d.max_speed_mps if d else c.speed_mps
        self.max_accel = d.max_accel_mps2 if d else 0.5
        self.max_yaw_rate = d.max_yaw_rate_rad_s if d else 1.0
        self.cruise = min(c.speed_mps, self.max_speed)
        self.lookahead = c.lookahead_m
        self.method = c.steering
        self.headland_frames = c.headland_frames
        self.fresh_ns = int(3 * c.watchdog_s * 1e9)
        self.ackermann = vehicle.kind == VehicleKind.ACKERMANN
        self.wheelbase = vehicle.dimensions.wheelbase_m or 1.0
        self.max_steer = math.radians(vehicle.dimensions.max_steer_deg or 35.0)
        self.rate_hz = rate_hz
        self.out_topic = out_topic
        self.odom: deque[Odometry] = deque(maxlen=200)  # 4 s at Drive's 50 Hz
        self.travel = 0.0  # odometry path length, m
        self.travel_at_rows = 0.0
        self.lines: dict[str, tuple[int, Line]] = {}  # source → (received, line in odom)
        self.speed = 0.0
        self.followed = False
        self.empty = 0
        self.headland = False
        self.counts = {"estimates": 0, "used": 0, "disagreed": 0, "creep": 0}
        self._last_ns = 0
        self.acquire_m = c.acquire_distance_m
        self.acquire_speed = min(c.acquire_speed_mps, self.max_speed)
        self.standing_frames = c.max_invalid_frames
        self.safety = SafetyLevel.IDLE
        self.unacquired = 0  # failed estimates while armed, before any valid one
        self.creep_from: float | None = None  # odometry travel when the creep began
        self.gave_up = False

    def on_start(self) -> None:
        for s in self.sources:
            self.subscribe(f"/rows/{s}", lambda m, s=s: self.on_rows(s, m))
        self.subscribe("/odom", self.on_odom)
        self.subscribe(STATE_TOPIC, self.on_safety)
        self.every(1.0 / self.rate_hz, self.tick)

    # -- inputs ----------------------------------------------------------------------
    def on_odom(self, o: Odometry) -> None:
        if self.odom:
            self.travel += math.hypot(o.x - self.odom[-1].x, o.y - self.odom[-1].y)
        self.odom.append(o)

    def on_safety(self, s: SafetyState) -> None:
        if s.state == SafetyLevel.ARMED and not self.followed:  # armed, or resumed: creep again
            self.unacquired, self.creep_from, self.gave_up = 0, None, False
        self.safety = s.state

    def _pose_at(self, stamp_ns: int) -> tuple[float, float, float]:
        """Odometry pose at ``stamp_ns`` (the newest one not after it; zero before any)."""
        best = None
        for o in reversed(self.odom):
            best = o
            if o.stamp_ns <= stamp_ns:
                break
        return (best.x, best.y, best.yaw) if best is not None else (0.0, 0.0, 0.0)

    def on_rows(self, source: str, est: RowEstimate) -> None:
        self.counts["estimates"] += 1
        self._headland(est)
        if not est.valid or not (math.isfinite(est.lateral_offset_m)
                                 and math.isfinite(est.heading_error_rad)):
            if not self.followed and self.safety in (SafetyLevel.ARMED, SafetyLevel.ACTIVE):
                self.unacquired += 1
            return
        px, py, yaw = self._pose_at(est.stamp_ns)
        c, s = math.cos(yaw), math.sin(yaw)
        y0 = est.lateral_offset_m
        self.lines[source] = (self.now_ns(), Line(px - s * y0, py + c * y0,
                                                  _wrap(yaw + est.heading_error_rad)))
        self.followed = True
        self.tick()  # a new line is steered on at once, not at the next tick (latency)

    def _headland(self, est: RowEstimate) -> None:
        self.empty = self.empty + 1 if not est.rows and not est.valid else 0
        if self.empty == 0:
            self.travel_at_rows = self.travel
        if (self.followed and not self.headland and self.empty >= self.headland_frames
                and self.travel - self.travel_at_rows >= HEADLAND_M):
            self.headland = True
            why = (f"headland: no crop row in view for {self.empty} frames of /rows/"
                   f"{est.source} over {self.travel - self.travel_at_rows:.1f} m (end of the rows)")
            self.publish(STOP_TOPIC, SafetyState(self.now_ns(), SafetyLevel.STOPPING, why))

    # -- guidance --------------------------------------------------------------------
    def guidance(self) -> Line | None:
        """The line to follow in base_link now (fused when several sources are fresh)."""
        if not self.odom:
            return None
        o = self.odom[-1]
        now = self.now_ns()
        seen = [ln.to(o.x, o.y, o.yaw) for t, ln in self.lines.values() if now - t <= self.fresh_ns]
        if not seen:
            return None
        if len(seen) == 1:
            return seen[0]
        ahead = [ln.lateral_at(self.lookahead) for ln in seen]
        if max(ahead) - min(ahead) > FUSED_AGREEMENT_M:
            self.counts["disagreed"] += 1
            return None
        n = len(seen)
        return Line(0.0, sum(ln.lateral_at(0.0) for ln in seen) / n,
                    sum(ln.angle for ln in seen) / n)

    def command(self, line: Line, dt: float) -> SteeringCommand:
        if self.method == "seed003":
            n = seed003_command(line, SEED003_AHEAD_M)
            want_w = n * self.max_yaw_rate
            kappa = want_w / max(self.speed, 0.05)
        else:
            kappa = pure_pursuit_curvature(line, self.lookahead)
            n = seed003_command(line, SEED003_AHEAD_M)
        v_cap = self.cruise if abs(kappa) < 1e-9 else min(self.cruise,
                                                           self.max_yaw_rate / abs(kappa))
        self.speed = rate_limit(self.speed, v_cap, self.max_accel, dt)
        w = max(-self.max_yaw_rate, min(self.max_yaw_rate, self.speed * kappa))
        steer = None
        if self.ackermann:
            steer = max(-self.max_steer, min(self.max_steer, math.atan(kappa * self.wheelbase)))
        return SteeringCommand(self.now_ns(), "rows", self.speed, w, steering_angle_rad=steer,
                               normalized=n)

    def creep(self, dt: float) -> SteeringCommand | None:
        """The acquisition creep's request now, or None (not due, acquired, or over)."""
        if (self.followed or self.gave_up or self.acquire_m <= 0 or not self.odom
                or self.unacquired < self.standing_frames
                or self.safety not in (SafetyLevel.ARMED, SafetyLevel.ACTIVE)):
            return None
        if self.creep_from is None:
            self.creep_from = self.travel
        crept = self.travel - self.creep_from
        if crept >= self.acquire_m:
            self.gave_up = True
            topics = ", ".join(f"/rows/{s}" for s in self.sources)
            why = (f"no rows acquired after {self.acquire_m:g} m of acquisition creep "
                   f"({topics}: {self.unacquired} estimates, none valid)")
            self.publish(STOP_TOPIC, SafetyState(self.now_ns(), SafetyLevel.STOPPING, why))
            return None
        self.counts["creep"] += 1
        self.speed = rate_limit(self.speed, self.acquire_speed, self.max_accel, dt)
        return SteeringCommand(self.now_ns(), "rows", self.speed, 0.0,
                               steering_angle_rad=0.0 if self.ackermann else None,
                               normalized=0.0)

    def tick(self) -> None:
        if self.headland:
            return
        line = self.guidance()
        now = self.now_ns()
        dt = min(1.0 / self.rate_hz, (now - self._last_ns) / 1e9)
        if line is None:
            cmd = self.creep(dt)
            if cmd is None:
                return
        else:
            self.counts["used"] += 1
            cmd = self.command(line, dt)
        self._last_ns = now
        self.publish(self.out_topic, cmd)
