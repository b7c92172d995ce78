"""The safety supervisor's state machine: every transition, its reason, and the stop figures."""

from __future__ import annotations

import math

import pytest

from agrihil.config import load_vehicle
from agrihil.control.safety import SafetySupervisor, required_inputs, stop_distance_m
from agrihil.messages import (
    Diagnostic,
    DiagnosticLevel,
    DriveState,
    MotorState,
    RowEstimate,
    SafetyCommand,
    SafetyLevel,
    SafetyState,
    SteeringCommand,
)
from agrihil.runtime import Component, Runtime


class Feed(Component):
    """Rows, requests and drive states at their rates, each switchable from the test."""

    def __init__(self, vehicle) -> None:
        super().__init__("feed")
        self.rows = True
        self.valid = True
        self.request = SteeringCommand(0, "rows", 0.4, 0.04)
        self.motor = DriveState.ENABLED
        self.faults: tuple[str, ...] = ()

    def on_start(self) -> None:
        self.every(0.1, self.tick_rows)
        self.every(0.05, self.tick_request)
        self.every(0.02, self.tick_motor)

    def tick_rows(self) -> None:
        if self.rows:
            self.publish("/rows/gridmap", RowEstimate(self.now_ns(), "gridmap", (), self.valid,
                                                      0.01, 0.0))

    def tick_request(self) -> None:
        if self.request is not None:
            r = self.request
            self.publish("/control/request", SteeringCommand(self.now_ns(), r.source, r.speed_mps,
                                                             r.yaw_rate_rad_s))

    def tick_motor(self) -> None:
        for ch in (1, 2):
            self.publish("/drive_controller/state", MotorState(
                self.now_ns(), self.now_ns(), "drive_controller", ch, self.motor, faults=self.faults))


class Rig:
    def __init__(self, configs_dir, **control) -> None:
        v = load_vehicle(configs_dir / "strawberry_robot.yaml")
        if control:
            v = v.model_copy(update={"control": v.control.model_copy(update=control)})
        self.vehicle = v
        self.rt = Runtime("lockstep", strict=True)
        self.feed = self.rt.add(Feed(v))
        self.sup = self.rt.add(SafetySupervisor(v))
        self.states: list[SafetyState] = []
        self.out: list[SteeringCommand] = []
        self.rt.bus.subscribe("/safety/state", self.states.append)
        self.rt.bus.subscribe("/control/steering", self.out.append)

    def command(self, action: str) -> None:
        self.rt.bus.publish("/safety/command", SafetyCommand(self.rt.clock.now_ns(), action, "test"))

    def run(self, s: float) -> None:
        self.rt.run_for(s)

    def active(self) -> None:
        self.run(0.5)
        self.command("arm")
        self.run(0.5)
        assert self.sup.state == SafetyLevel.ACTIVE

    def last_speed(self) -> float:
        return self.out[-1].speed_mps


@pytest.fixture
def rig(configs_dir):
    return Rig(configs_dir)


def test_stop_distance_figures():
    # v²/(2a): 0.4 m/s at 0.5 m/s² → 0.16 m; 1 m/s at 2 m/s² after 0.2 s → 0.2 + 0.25 m
    assert stop_distance_m(0.4, 0.5) == pytest.approx(0.16)
    assert stop_distance_m(1.0, 2.0, 0.2) == pytest.approx(0.45)


def test_idle_passes_nothing_and_arm_goes_active(rig):
    rig.run(1.0)
    assert rig.sup.state == SafetyLevel.IDLE
    assert rig.out and all(c.speed_mps == 0.0 for c in rig.out)  # zero, never a request
    rig.command("arm")
    rig.run(0.3)
    assert [s.state for s in rig.states] == [SafetyLevel.IDLE, SafetyLevel.ARMED, SafetyLevel.ACTIVE]
    assert rig.states[1].reason == "armed (test)"
    assert rig.last_speed() == pytest.approx(0.4) and rig.out[-1].source == "rows"


def test_armed_waits_for_fresh_inputs(configs_dir):
    r = Rig(configs_dir)
    r.feed.rows = False
    r.run(0.1)
    r.command("arm")
    r.run(1.0)
    assert r.sup.state == SafetyLevel.ARMED and r.last_speed() == 0.0
    r.feed.rows = True
    r.run(0.3)
    assert r.sup.state == SafetyLevel.ACTIVE


def test_stale_input_stops_with_bounded_deceleration(rig):
    rig.active()
    rig.feed.rows = False
    t_off = rig.rt.clock.now_ns()
    rig.run(3.0)
    stop = next(s for s in rig.states if s.state == SafetyLevel.STOPPING)
    assert stop.reason.startswith("/rows/gridmap: no message for")
    # age limit 3 × watchdog (1.5 s) after the last estimate (≤ 0.1 s before the cut)
    assert 1.4e9 <= stop.stamp_ns - t_off <= 1.61e9
    assert rig.states[-1].state == SafetyLevel.STOPPED
    # the ramp: speed falls by ≤ decel/rate per tick, curvature (0.1 1/m) kept
    ramp = [c for c in rig.out if c.source == "safety" and c.stamp_ns >= stop.stamp_ns]
    speeds = [c.speed_mps for c in ramp]
    steps = [a - b for a, b in zip(speeds, speeds[1:])]
    assert max(steps) <= 0.5 / 50 + 1e-9
    assert all(c.yaw_rate_rad_s == pytest.approx(0.1 * c.speed_mps) for c in ramp)
    stopped = next(s for s in rig.states if s.state == SafetyLevel.STOPPED)
    assert (stopped.stamp_ns - stop.stamp_ns) / 1e9 == pytest.approx(0.4 / 0.5, abs=0.03)
    # the requests keep coming: nothing passes until an operator resumes
    assert rig.last_speed() == 0.0
    rig.feed.rows = True
    rig.run(0.5)
    assert rig.sup.state == SafetyLevel.STOPPED and rig.last_speed() == 0.0
    rig.feed.rows = False
    rig.run(2.0)
    rig.command("resume")
    rig.run(0.3)
    assert rig.sup.state == SafetyLevel.ARMED and rig.last_speed() == 0.0  # rows still missing
    rig.feed.rows = True
    rig.run(0.3)
    assert [s.state for s in rig.states[-2:]] == [SafetyLevel.ARMED, SafetyLevel.ACTIVE]
    assert rig.states[-2].reason == "resumed (test)"


def test_failed_perception_frames_stop(rig):
    rig.active()
    rig.feed.valid = False
    rig.run(0.95)
    assert rig.sup.state == SafetyLevel.ACTIVE  # 9 failures: not yet
    rig.run(0.1)
    assert rig.sup.state == SafetyLevel.STOPPING
    assert rig.sup.reason == ("/rows/gridmap: 10 consecutive failed perception frames (limit 10)")


def test_one_valid_frame_resets_the_count(configs_dir):
    r = Rig(configs_dir, max_invalid_frames=3)
    r.active()
    for _ in range(4):
        r.feed.valid = False
        r.run(0.2)
        r.feed.valid = True
        r.run(0.1)
    assert r.sup.state == SafetyLevel.ACTIVE


def test_stop_request_of_a_detector(rig):
    rig.active()
    rig.rt.bus.publish("/rows/gridmap/stop", SafetyState(0, SafetyLevel.STOPPING, "10 frames failed"))
    rig.run(0.1)
    assert rig.sup.state == SafetyLevel.STOPPING
    assert rig.sup.reason == "stop requested: 10 frames failed"


def test_drive_fault_and_resume_only_after_it_clears(rig):
    rig.active()
    rig.feed.motor, rig.feed.faults = DriveState.FAULT, ("node 1 heartbeat lost (150 ms silent)",)
    rig.run(0.05)
    assert rig.sup.state == SafetyLevel.FAULT
    assert rig.sup.reason == "drive drive_controller:1 fault: node 1 heartbeat lost (150 ms silent)"
    rig.run(1.0)
    assert rig.last_speed() == 0.0 and rig.sup.state == SafetyLevel.FAULT
    rig.command("resume")
    rig.run(0.1)
    assert rig.sup.state == SafetyLevel.FAULT and rig.sup.reason.startswith("resume refused: drive")
    rig.feed.motor, rig.feed.faults = DriveState.ENABLED, ()
    rig.run(0.1)
    rig.command("resume")
    rig.run(0.3)
    assert rig.sup.state == SafetyLevel.ACTIVE


def test_emcy_diagnostic_is_a_fault(rig):
    rig.active()
    rig.rt.bus.publish("/diagnostics", Diagnostic(0, "drive_controller", DiagnosticLevel.ERROR,
                                                  "node 1: EMCY 0x2310 overcurrent"))
    rig.run(0.05)
    assert rig.sup.state == SafetyLevel.FAULT and "EMCY" in rig.sup.reason


def test_an_error_of_another_device_is_no_drive_fault(rig):
    rig.active()
    rig.rt.bus.publish("/diagnostics", Diagnostic(0, "camera", DiagnosticLevel.ERROR, "EMCY"))
    rig.run(0.05)
    assert rig.sup.state == SafetyLevel.ACTIVE


def test_operator_stop_and_estop_decelerate_differently(configs_dir):
    times = {}
    for action in ("stop", "estop"):
        r = Rig(configs_dir)
        r.active()
        r.command(action)
        r.run(2.0)
        stopping = next(s for s in r.states if s.state == SafetyLevel.STOPPING)
        stopped = next(s for s in r.states if s.state == SafetyLevel.STOPPED)
        assert stopping.reason == ("operator stop (test)" if action == "stop" else "e-stop (test)")
        times[action] = (stopped.stamp_ns - stopping.stamp_ns) / 1e9
    assert times["stop"] == pytest.approx(0.4 / 0.5, abs=0.03)   # 0.5 m/s²
    assert times["estop"] == pytest.approx(0.4 / 1.5, abs=0.03)  # 1.5 m/s²


@pytest.mark.parametrize("speed,yaw,why", [(0.9, 0.0, "speed 0.90 m/s > 0.80 m/s"),
                                           (0.4, 0.7, "yaw rate 0.70 rad/s > 0.60 rad/s"),
                                           (-0.1, 0.0, "reverse speed -0.10 m/s"),
                                           (math.nan, 0.0, "non-finite speed or yaw rate")])
def test_request_beyond_a_limit_stops(rig, speed, yaw, why):
    rig.active()
    rig.feed.request = SteeringCommand(0, "teleop", speed, yaw)
    rig.run(0.1)
    assert rig.sup.state == SafetyLevel.STOPPING
    assert rig.sup.reason == f"request from teleop beyond a limit: {why}"
    assert all(c.speed_mps <= 0.4 + 1e-9 for c in rig.out)  # never passed on


def test_arm_refused_with_a_drive_missing(rig):
    rig.feed.motor, rig.feed.faults = DriveState.OFFLINE, ("no CAN bus can0",)
    rig.run(0.2)
    rig.command("arm")
    rig.run(0.5)
    assert rig.sup.state == SafetyLevel.IDLE
    assert rig.sup.reason == "arm refused: drive drive_controller:1: no CAN bus can0"
    assert all(c.speed_mps == 0.0 for c in rig.out)


def test_required_inputs_from_config(configs_dir):
    v = load_vehicle(configs_dir / "strawberry_robot.yaml")
    assert required_inputs(v) == {"/control/request": 0.5, "/rows/gridmap": 1.5}
    v = v.model_copy(update={"control": v.control.model_copy(
        update={"input_max_age_s": {"/camera/rgbd": 0.3}})})
    assert required_inputs(v)["/camera/rgbd"] == 0.3
