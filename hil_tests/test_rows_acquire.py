"""Acquiring the rows from a standing start: the row follower's acquisition creep and the
supervisor's bounds on it, against a unicycle whose detector sees no valid row until the
vehicle has rolled ``rows_from_x`` (a scan line between the plants of both rows), then the
same in the closed loop on a paddy whose standing scan line misses both rows."""

from __future__ import annotations

import pytest
from closed_loop_fixtures import closed_loop, event, paddy_weeder, scenario_file
from test_rows_follow import Unicycle

from agrihil.config import load_vehicle
from agrihil.control.rows_follow import RowFollower
from agrihil.control.safety import SafetySupervisor
from agrihil.messages import RowEstimate, SafetyCommand, SafetyLevel, SafetyState, SteeringCommand
from agrihil.runtime import Runtime

CREEP = "inputs fresh; rows creeping to acquire rows (≤ 0.1 m/s straight ahead)"


class Standing(Unicycle):
    """Drives on what the supervisor passes (``/control/steering``); no valid row before
    ``rows_from_x``. ``stuck``: the wheels turn, the vehicle does not (odometry still)."""

    def __init__(self, rows_from_x: float, stuck: bool = False) -> None:
        super().__init__(row_y=0.0)
        self.rows_from_x, self.stuck = rows_from_x, stuck
        self.passed: list[SteeringCommand] = []

    def on_start(self) -> None:
        self.subscribe("/control/steering", self.on_cmd)
        self.every(0.02, self.step)
        self.every(0.1, self.detect)

    def on_cmd(self, c: SteeringCommand) -> None:
        self.passed.append(c)
        if not self.stuck:
            super().on_cmd(c)

    def detect(self) -> None:
        if self.x < self.rows_from_x:  # rows in the window but none valid: between the hills
            self.publish("/rows/gridmap", RowEstimate(self.now_ns(), "gridmap", (), False))
        else:
            super().detect()


def _run(configs_dir, robot: Standing, seconds: float, **control):
    v = load_vehicle(configs_dir / "strawberry_robot.yaml")
    v = v.model_copy(update={"control": v.control.model_copy(update=control)})
    rt = Runtime("lockstep", strict=True)
    rt.add(robot)
    follower = rt.add(RowFollower(v))
    sup = rt.add(SafetySupervisor(v))
    rt.run_for(0.1)
    rt.bus.publish("/safety/command", SafetyCommand(rt.clock.now_ns(), "arm", "test"))
    rt.run_for(seconds)
    return follower, sup


def _reasons(sup):
    return [(e.state, e.reason) for e in sup.events[2:]]  # after "started" and "armed"


def test_a_standing_start_without_valid_rows_creeps_then_follows(configs_dir):
    robot = Standing(rows_from_x=0.2)
    f, sup = _run(configs_dir, robot, 8.0)
    assert _reasons(sup) == [("active", CREEP),
                             ("active", "rows acquired on /rows/gridmap; following rows")]
    active, acquired = (e.t_s for e in sup.events[2:4])
    # it stood for max_invalid_frames (10) failed frames after arming, then crept
    assert 0.9 <= active - 0.1 <= 1.2
    creep = [c for c in robot.passed if active <= c.stamp_ns / 1e9 < acquired]
    assert creep and max(c.speed_mps for c in creep) <= 0.1 + 1e-9
    assert all(c.yaw_rate_rad_s == 0.0 for c in creep)
    # the failed frames while standing and creeping (~30) never reached the supervisor's 10
    assert sup.counts["failed_before_rows"] >= 25 and sup.state == SafetyLevel.ACTIVE
    assert robot.v == pytest.approx(0.4)  # following at control.speed_mps
    assert f.counts["creep"] > 0 and f.counts["used"] > 50


def test_no_rows_within_the_creep_distance_stop_with_the_reason(configs_dir):
    robot = Standing(rows_from_x=1e9)
    f, sup = _run(configs_dir, robot, 10.0)
    assert sup.events[-2].state == "stopping" and sup.state == SafetyLevel.STOPPED
    assert sup.events[-2].reason.startswith(
        "stop requested: no rows acquired after 0.5 m of acquisition creep (/rows/gridmap: ")
    assert sup.events[-2].reason.endswith(" estimates, none valid)")
    # decided at 0.5 m of odometry; from 0.1 m/s at 0.5 m/s² the stop adds 1 cm
    assert 0.5 <= robot.x <= 0.52


def test_a_creep_that_gets_nowhere_stops_on_the_time_limit(configs_dir):
    robot = Standing(rows_from_x=1e9, stuck=True)
    _, sup = _run(configs_dir, robot, 6.0, acquire_time_s=3.0)
    stop = next(e for e in sup.events if e.state == "stopping")
    assert stop.reason == "no rows acquired in 3 s of acquisition creep"
    assert sup.state == SafetyLevel.STOPPED and robot.x == 0.0
    active = next(e for e in sup.events if e.state == "active")
    assert stop.t_s - active.t_s == pytest.approx(3.0, abs=0.03)  # the 50 Hz check


def test_without_a_creep_standing_failures_stop_as_before(configs_dir):
    robot = Standing(rows_from_x=1e9)
    f, sup = _run(configs_dir, robot, 3.0, acquire_distance_m=0.0)
    assert _reasons(sup) == [("stopped", "/rows/gridmap: 10 consecutive failed perception "
                              "frames (limit 10)")]
    assert robot.x == 0.0 and f.counts["creep"] == 0


@pytest.mark.parametrize("speed, yaw, why", [
    (0.2, 0.0, "speed 0.20 m/s > acquisition creep 0.10 m/s"),
    (0.1, 0.05, "steering (the acquisition creep goes straight ahead)")])
def test_before_rows_are_acquired_only_a_slow_straight_roll_passes(configs_dir, speed, yaw, why):
    """Whatever sends it (a controller bug, teleop), before any valid row estimate the
    supervisor passes nothing but the creep."""
    v = load_vehicle(configs_dir / "strawberry_robot.yaml")
    rt = Runtime("lockstep", strict=True)
    sup = rt.add(SafetySupervisor(v))
    out: list[SteeringCommand] = []
    rt.bus.subscribe("/control/steering", out.append)

    def feed() -> None:
        now = rt.clock.now_ns()
        rt.bus.publish("/rows/gridmap", RowEstimate(now, "gridmap", (), False))
        rt.bus.publish("/control/request", SteeringCommand(now, "rows", speed, yaw))

    rt.scheduler.call_every(100_000_000, feed, owner="test")
    rt.run_for(0.3)
    rt.bus.publish("/safety/command", SafetyCommand(rt.clock.now_ns(), "arm", "test"))
    rt.run_for(1.0)
    assert sup.state == SafetyLevel.STOPPED
    assert sup.reason == f"request from rows before rows were acquired: {why}"
    assert all(c.speed_mps == 0.0 for c in out)


# --------------------------------------------------------------------------- closed loop


@pytest.mark.slow
def test_a_paddy_start_between_the_hills_acquires_and_follows(tmp_path):
    """Rice paddy seed 2 from the default start: the standing scan line crosses both rows
    between their hills, so no estimate is valid (before the creep: stopped at 1.7 s after 10
    failed frames, never active). Now it creeps a few centimetres, acquires, follows."""
    g = {"schedule": [{"from_s": 0.0, "quality": "rtk_fixed"}]}
    sc = scenario_file(tmp_path, "rice-paddy", seed=2, sensors={"gnss": g})
    f = closed_loop(tmp_path / "run", sc, paddy_weeder(), 8.0)
    assert event(f, "stopping") is None and event(f, "stopped") is None
    active = [e for e in f["safety_events"] if e["state"] == "active"]
    assert [e["reason"] for e in active] == [CREEP,
                                             "rows acquired on /rows/lidar; following rows"]
    assert active[0]["t_s"] < 2.5 and active[1]["t_s"] < 4.0
    assert f["distance_driven_m"] > 1.4
    assert f["lateral_offset_rms_m"] <= 0.02
    assert f["wheel_row_clearance_min_m"] >= 0.10  # as test_closed_loop_rows: never on a row
