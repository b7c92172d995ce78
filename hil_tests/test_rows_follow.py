"""Row following: pure pursuit and seed 003's command, latency compensation, fusion, headland.

The loop here is the controller alone against a unicycle integrated in the test (no motors, no
perception), so each figure below is the controller's own."""

from __future__ import annotations

import math

import pytest

from agrihil.config import load_vehicle
from agrihil.control.rows_follow import (
    Line,
    RowFollower,
    pure_pursuit_curvature,
    seed003_command,
)
from agrihil.messages import Odometry, RowEstimate, RowLine, SafetyState, SteeringCommand
from agrihil.runtime import Component, Runtime


def test_pure_pursuit_geometry():
    # on the row, aligned: straight on
    assert pure_pursuit_curvature(Line(0.0, 0.0, 0.0), 2.0) == 0.0
    # row 0.3 m to the left, parallel: target (√(4 − 0.09), 0.3), κ = 2·0.3/4
    assert pure_pursuit_curvature(Line(5.0, 0.3, 0.0), 2.0) == pytest.approx(0.15)
    # a row farther than the look-ahead: head for its nearest point, κ = 2/y
    assert pure_pursuit_curvature(Line(0.0, -3.0, 0.0), 2.0) == pytest.approx(-2 / 3)
    # a row pointing backwards in the estimate is followed forwards
    assert pure_pursuit_curvature(Line(0.0, 0.3, math.pi), 2.0) == pytest.approx(0.15)


def test_seed003_command_saturates_at_one_metre():
    assert seed003_command(Line(0.0, 0.1, math.atan(0.1)), 2.0) == pytest.approx(0.3)
    assert seed003_command(Line(0.0, -2.0, 0.0), 2.0) == -1.0
    assert seed003_command(Line(0.0, 5.0, 0.0), 2.0) == 1.0


class Unicycle(Component):
    """Integrates the requests; publishes /odom (odometry frame = world here) and row estimates
    of a straight row along world y = ``row_y`` that ends at ``row_end_x``, ``delay_s`` old."""

    def __init__(self, row_y: float = 0.3, row_end_x: float = 1e9, delay_s: float = 0.0,
                 source: str = "gridmap", bias_m: float = 0.0, rate_hz: float = 10.0) -> None:
        super().__init__(f"unicycle_{source}")
        self.x = self.y = self.yaw = 0.0
        self.v = self.w = 0.0
        self.row_y, self.row_end_x, self.delay_s = row_y, row_end_x, delay_s
        self.source, self.bias, self.rate_hz = source, bias_m, rate_hz
        self.history: list[tuple[int, float, float, float]] = []
        self.odometry = True

    def on_start(self) -> None:
        self.subscribe("/control/request", self.on_cmd)
        if self.odometry:
            self.every(0.02, self.step)
        self.every(1.0 / self.rate_hz, self.detect)

    def on_cmd(self, c: SteeringCommand) -> None:
        self.v, self.w = c.speed_mps, c.yaw_rate_rad_s
        self.last_cmd_x = self.x

    def step(self) -> None:
        dt = 0.02
        self.x += self.v * dt * math.cos(self.yaw + self.w * dt / 2)
        self.y += self.v * dt * math.sin(self.yaw + self.w * dt / 2)
        self.yaw += self.w * dt
        now = self.now_ns()
        self.history.append((now, self.x, self.y, self.yaw))
        self.publish("/odom", Odometry(now, self.x, self.y, self.yaw, self.v, self.w))

    def detect(self) -> None:
        t = self.now_ns() - int(self.delay_s * 1e9)
        past = [h for h in self.history if h[0] <= t]
        if not past:
            return
        _, x, y, yaw = past[-1]
        if x > self.row_end_x:
            self.publish(f"/rows/{self.source}", RowEstimate(t, self.source, (), False))
            return
        c, s = math.cos(yaw), math.sin(yaw)
        # the row's crossing of base_link's y axis, in base_link
        lat = (self.row_y + self.bias - y) / c
        row = RowLine(0, (0.0, lat, 0.0), (c, -s, 0.0))
        self.publish(f"/rows/{self.source}", RowEstimate(t, self.source, (row,), True, lat, -yaw))


def _loop(configs_dir, seconds: float = 20.0, *, control=None, feeds=None):
    v = load_vehicle(configs_dir / "strawberry_robot.yaml")
    if control:
        v = v.model_copy(update={"control": v.control.model_copy(update=control)})
    rt = Runtime("lockstep", strict=True)
    feeds = feeds or [Unicycle()]
    for f in feeds:
        rt.add(f)
    follower = rt.add(RowFollower(v))
    stops: list[SafetyState] = []
    rt.bus.subscribe("/control/rows/stop", stops.append)
    rt.run_for(seconds)
    return feeds[0], follower, stops


@pytest.mark.parametrize("steering", ["pure_pursuit", "seed003"])
def test_converges_onto_the_row(configs_dir, steering):
    robot, f, _ = _loop(configs_dir, 30.0, control={"steering": steering})
    assert robot.y == pytest.approx(0.3, abs=0.01) and abs(robot.yaw) < 0.01
    assert robot.v == pytest.approx(0.4)  # control.speed_mps
    assert f.counts["used"] > 500


def test_detector_latency_is_compensated(configs_dir):
    # estimates 0.3 s old: the line is placed with the pose of its stamp, not today's
    robot, _, _ = _loop(configs_dir, 30.0, feeds=[Unicycle(delay_s=0.3)])
    assert robot.y == pytest.approx(0.3, abs=0.01)
    ys = [h[2] for h in robot.history]
    assert max(ys) < 0.3 + 0.03  # no overshoot beyond 3 cm from a 30 cm start


def test_speed_ramps_at_the_drive_limit(configs_dir):
    robot, f, _ = _loop(configs_dir, 0.6, feeds=[Unicycle(row_y=0.0)])
    # 0.4 m/s² (drive.max_accel_mps2): after ~0.5 s of commands, about 0.2 m/s
    assert 0.15 <= robot.v <= 0.25


def test_headland_stops_with_its_reason(configs_dir):
    robot, f, stops = _loop(configs_dir, 20.0, feeds=[Unicycle(row_y=0.0, row_end_x=3.0)])
    assert len(stops) == 1
    assert stops[0].reason == ("headland: no crop row in view for 13 frames of /rows/gridmap "
                               "over 0.5 m (end of the rows)")
    # requests end after 0.5 m without rows (HEADLAND_M) past the row's end; the supervisor
    # stops the vehicle on the stop request
    assert 3.0 + 0.45 <= robot.last_cmd_x < 3.0 + 0.6
    assert f.headland


def test_empty_frames_at_standstill_are_no_headland(configs_dir):
    robot, f, stops = _loop(configs_dir, 20.0, control={"speed_mps": 0.01},
                            feeds=[Unicycle(row_y=0.0, row_end_x=0.05)])
    assert robot.x > 0.1 and not stops and not f.headland


def test_fused_mean_of_two_sources_and_disagreement(configs_dir):
    base = dict(row_source="fused")
    a = Unicycle(row_y=0.0, source="gridmap", bias_m=0.04)
    b = Unicycle(row_y=0.0, source="lidar", bias_m=-0.02)
    b.odometry = False  # one vehicle: a's odometry, b only detects from a's history
    b.history = a.history
    v = load_vehicle(configs_dir / "strawberry_robot.yaml")
    v = v.model_copy(update={"pipelines": ["rows_gridmap", "rows_lidar"],
                             "control": v.control.model_copy(update=base)})
    rt = Runtime("lockstep", strict=True)
    rt.add(a)
    rt.add(b)
    f = rt.add(RowFollower(v))
    rt.run_for(30.0)
    assert f.sources == ["gridmap", "lidar"]
    assert a.y == pytest.approx(0.01, abs=0.005)  # the mean of +4 cm and −2 cm
    # 30 cm apart: neither is followed
    b.bias = 0.3
    used = f.counts["used"]
    rt.run_for(2.0)
    assert f.counts["disagreed"] > 30 and f.counts["used"] <= used + 4  # until b's next frame
