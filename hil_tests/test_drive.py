"""Drive kinematics, limits, and the closed loop command → emulated motors → odometry."""

from __future__ import annotations

import math

import pytest

from agrihil.config import load_vehicle
from agrihil.control.drive import (
    Drive,
    Pose2D,
    ackermann_increment,
    ackermann_steer_angle,
    ackermann_yaw_rate,
    diff_body_speed,
    diff_increment,
    diff_wheel_speeds,
)
from agrihil.drivers.registry import build_driver, build_emulator
from agrihil.messages import DriveState, MotorCommand, Odometry, SteeringCommand
from agrihil.runtime import Runtime


def test_kinematics_round_trip():
    for v in (-1.0, 0.0, 0.3, 2.5):
        for w in (-0.8, 0.0, 0.25):
            vl, vr = diff_wheel_speeds(v, w, 0.93)
            assert diff_body_speed(vl, vr, 0.93) == pytest.approx((v, w), abs=1e-12)
            if v:
                d = ackermann_steer_angle(v, w, 1.95)
                assert ackermann_yaw_rate(v, d, 1.95) == pytest.approx(w, abs=1e-12)
    assert ackermann_steer_angle(0.0, 0.3, 1.95) is None
    # a full circle of radius 2 m: 4π m of travel at curvature 0.5 gives yaw 2π, back home
    p = Pose2D()
    for _ in range(1000):
        ds, dyaw = diff_increment(*[x * 4 * math.pi / 1000 for x in
                                    diff_wheel_speeds(1.0, 0.5, 0.93)], 0.93)
        p.advance(ds, dyaw)
    assert (p.x, p.y) == pytest.approx((0.0, 0.0), abs=1e-9)
    ds, dyaw = ackermann_increment(1.0, math.atan(1.95 / 4.0), 1.95)
    assert dyaw == pytest.approx(0.25)


class Loop:
    def __init__(self, config: str, configs_dir) -> None:
        self.vehicle = load_vehicle(configs_dir / config)
        self.rt = Runtime("lockstep", strict=True)
        self.emus = {}
        self.drivers = {}
        for name, dev in self.vehicle.devices.items():
            if dev.driver.value in ("cia402", "roboteq"):
                self.emus[name] = self.rt.add(build_emulator(f"{name}_emu", dev, None))
                self.drivers[name] = self.rt.add(build_driver(name, dev))
        self.drive = self.rt.add(Drive(self.vehicle))
        self.odom: list[Odometry] = []
        self.cmds: list[MotorCommand] = []
        self.rt.bus.subscribe("/odom", self.odom.append)
        self.rt.bus.subscribe_pattern("/*/command", lambda t, m: self.cmds.append(m))

    def steer(self, seconds: float, **kw) -> None:
        for _ in range(round(seconds / 0.05)):
            self.rt.bus.publish("/control/steering",
                                SteeringCommand(self.rt.clock.now_ns(), "test", **kw))
            self.rt.run_for(0.05)

    def close(self) -> None:
        self.rt.stop()


@pytest.fixture
def loop(configs_dir):
    made = []

    def make(config):
        lp = Loop(config, configs_dir)
        made.append(lp)
        return lp

    yield make
    for lp in made:
        lp.close()


def _truth_diff(lp: Loop, dev_l: tuple, dev_r: tuple) -> tuple[float, float]:
    """Wheel travel the emulators really made (the simulator's view)."""
    r = lp.vehicle.dimensions.wheel_radius_m
    return lp.emus[dev_l[0]].joint_state(dev_l[1])[1] * r, lp.emus[dev_r[0]].joint_state(dev_r[1])[1] * r


def test_differential_roboteq_round_trip(loop):
    """Strawberry robot (seed 003): one Roboteq, channel 1 left, 2 right, track 0.93 m.
    Tolerances: speed ±0.01 m/s, yaw rate ±0.01 rad/s once settled; curvature within 1 %;
    odometry pose within 1 cm / 0.2° of the emulated wheels' own travel."""
    lp = loop("strawberry_robot.yaml")
    lp.rt.run_for(0.3)
    lp.steer(6.0, speed_mps=0.5, yaw_rate_rad_s=0.3)
    o = lp.odom[-1]
    assert o.linear_mps == pytest.approx(0.5, abs=0.01)
    assert o.angular_rad_s == pytest.approx(0.3, abs=0.01)
    dl, dr = _truth_diff(lp, ("drive_controller", 1), ("drive_controller", 2))
    s_true, yaw_true = (dl + dr) / 2, (dr - dl) / 0.93
    assert o.yaw == pytest.approx(yaw_true, abs=math.radians(0.2))
    dist = sum(math.hypot(b.x - a.x, b.y - a.y) for a, b in zip(lp.odom, lp.odom[1:]))
    assert dist == pytest.approx(s_true, abs=0.01)
    assert o.yaw / dist == pytest.approx(0.3 / 0.5, rel=0.01)  # path curvature kept
    # the acceleration limit (0.4 m/s²) shaped the start: 0.5 m/s after ≥ 1.25 s
    t0 = lp.odom[0].stamp_ns
    early = [x for x in lp.odom if x.stamp_ns - t0 < 0.6e9 and x.linear_mps > 0]
    assert max(x.linear_mps for x in early) < 0.4 * 0.75 + 0.02


def test_differential_cia402_pair_and_limits(loop):
    """Rice weeder: two CiA 402 drives on one can0 (one SYNC for both), speed limit 0.6 m/s."""
    lp = loop("rice_weeder.yaml")
    lp.rt.run_for(0.3)
    lp.steer(4.0, speed_mps=3.0, yaw_rate_rad_s=-5.0)  # both beyond the limits
    o = lp.odom[-1]
    assert o.linear_mps == pytest.approx(0.6, abs=0.01)  # max_speed_mps
    assert o.angular_rad_s == pytest.approx(-1.0, abs=0.01)  # max_yaw_rate_rad_s default
    port = lp.drivers["left_drive"].port
    assert port is lp.drivers["right_drive"].port
    assert lp.emus["left_drive"].sync_count == lp.emus["right_drive"].sync_count == port.sync_count
    # a faulted motor: the drive ramps to zero at its acceleration limit (0.5 m/s²)
    before = [c for c in lp.cmds if c.device == "left_drive"][-1].value
    assert before == pytest.approx((0.6 + 1.0 * 0.9 / 2) / 0.35)
    lp.emus["right_drive"].inject("emcy")
    lp.rt.run_for(0.01)  # the EMCY reaches the drive before the next request (sent at once)
    lp.steer(0.2, speed_mps=0.5, yaw_rate_rad_s=0.0)
    last = [c for c in lp.cmds if c.device == "left_drive"][-1]
    assert last.value == pytest.approx(before * (0.6 - 0.5 * 0.2) / 0.6, rel=0.03)
    lp.steer(2.0, speed_mps=0.5, yaw_rate_rad_s=0.0)
    assert [c for c in lp.cmds if c.device == "left_drive"][-1].value == 0.0


def test_ackermann_tractor_round_trip(loop):
    """Follower tractor (seed 004): traction + steering CiA 402 on can0, wheelbase 1.95 m,
    steering rate limit 20°/s. Tolerances: steering angle ±0.002 rad, speed ±0.01 m/s,
    yaw rate ±0.01 rad/s, curvature 1 %."""
    lp = loop("follower_tractor.yaml")
    lp.rt.run_for(0.3)
    lp.steer(1.0, speed_mps=1.0, yaw_rate_rad_s=0.0, steering_angle_rad=0.2)
    # rate limit: 0.2 rad at 20°/s takes 0.57 s; never faster
    steer_cmds = [c.value for c in lp.cmds if c.device == "steering"]
    steps = [abs(b - a) for a, b in zip(steer_cmds, steer_cmds[1:])]
    assert max(steps) <= math.radians(20) / 50 + 1e-9
    lp.steer(4.0, speed_mps=1.0, yaw_rate_rad_s=0.0, steering_angle_rad=0.2)
    o = lp.odom[-1]
    assert o.steering_angle_rad == pytest.approx(0.2, abs=0.002)
    assert o.linear_mps == pytest.approx(1.0, abs=0.01)
    assert o.angular_rad_s == pytest.approx(math.tan(0.2) / 1.95, abs=0.01)
    tail = [x for x in lp.odom if x.stamp_ns > lp.odom[-1].stamp_ns - 2e9]
    dist = sum(math.hypot(b.x - a.x, b.y - a.y) for a, b in zip(tail, tail[1:]))
    dyaw = tail[-1].yaw - tail[0].yaw
    assert dyaw / dist == pytest.approx(math.tan(0.2) / 1.95, rel=0.01)
    # steering from yaw rate alone (no angle given): δ = atan(ω L / v)
    lp.steer(3.0, speed_mps=1.0, yaw_rate_rad_s=-0.1)
    assert lp.odom[-1].steering_angle_rad == pytest.approx(math.atan(-0.1 * 1.95), abs=0.003)
    assert all(s.state == DriveState.ENABLED for s in lp.drive.states.values())
