"""Closed loop, lockstep: the follower tractor steered by leader following through CANopen.

Two kinds of run, both scored against the simulator's truth (the gap to the leader's cab rear
window, ``/truth/leader``; the follower's true base_link against the leader's true path):

- the whole stack (``test_the_whole_stack_follows_the_leader_...``): simulated camera at
  5 fps, fusion, the ``leader`` pipeline (the depth detector of issue 17), the leader
  follower, the safety supervisor (armed at start) and ``Drive`` through both CiA 402 drives
  on the lockstep CAN bus, built by ``agrihil demo``'s own ``run_recorded``;
- the controller's own runs (the rest): the leader's detections come from
  ``leader_truth.leader_perception`` (truth plus seeded noise, in the contract's shape), the
  follower publishes straight to ``/control/steering``, and the camera is left out. The
  camera and detector cost about 1.5 s of CPU per field second, so only one run pays for it;
  these runs pin the controller's behaviour (standing leader, lost leader, determinism)
  cheaply and without the detector's own errors.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import pytest

from agrihil.commands.sim_cmd import _vehicle_path
from agrihil.config import load_vehicle
from agrihil.control.leader_follow import LeaderFollowComponent, leader_kpis_from_truth
from agrihil.fusion.components import fusion_components
from agrihil.messages import LeaderEstimate, PoseEstimate
from agrihil.sim.run import build_simulation
from agrihil.sim.scenario import Scenario, load_scenario
from hil_tests.closed_loop_fixtures import ROOT, closed_loop
from hil_tests.leader_truth import leader_perception

pytestmark = pytest.mark.slow

SETTLE_S = 4.0  # scored from here: the follower first closes from the 10 m start gap to 8 m


@dataclass
class Run:
    truth_pose: list[PoseEstimate]  # /truth/pose: the follower's true base_link, 50 Hz
    truth_leader: list[LeaderEstimate]  # /truth/leader: the true cab window in base_link, 10 Hz
    leader_pose: list[PoseEstimate]  # /truth/leader_pose: the leader's true base_link
    states: list[tuple[float, str]]  # controller state changes
    gap_set_m: float

    @property
    def t_s(self) -> np.ndarray:
        return np.array([m.stamp_ns / 1e9 for m in self.truth_leader])

    @property
    def gap_m(self) -> np.ndarray:
        return np.array([math.hypot(*m.position[:2]) for m in self.truth_leader])

    @property
    def follower_xy(self) -> np.ndarray:
        """At the truth_leader stamps (both on 10 Hz multiples)."""
        by_t = {p.stamp_ns: p.position[:2] for p in self.truth_pose}
        return np.array([by_t[m.stamp_ns] for m in self.truth_leader])

    def kpis(self, from_s: float = SETTLE_S) -> dict[str, float]:
        return leader_kpis_from_truth(self.truth_pose, self.truth_leader, self.leader_pose,
                                      self.gap_set_m, from_ns=int(from_s * 1e9))


def scenario(name: str, **leader: float) -> Scenario:
    sc = load_scenario(name)
    if leader:
        sc = sc.model_copy(update={"leader": sc.leader.model_copy(update=leader)})
    return sc


def run_follow(sc: Scenario, duration_s: float, **perception: float) -> Run:
    cfg = load_vehicle(_vehicle_path(sc.vehicle))
    cfg = cfg.model_copy(update={"devices": {n: d for n, d in cfg.devices.items() if n != "camera"}})
    proj = cfg.projection.model_copy(update={"origin_lat_deg": sc.field.origin_lat_deg,
                                             "origin_lon_deg": sc.field.origin_lon_deg})
    cfg = cfg.model_copy(update={"projection": proj})
    sim = build_simulation(sc, cfg, motion="motors", pilot=False)
    rt = sim.rt
    for c in fusion_components(cfg) + leader_perception(**perception):
        rt.add(c)
    ctl = rt.add(LeaderFollowComponent(cfg, output_topic="/control/steering"))
    run = Run([], [], [], [], cfg.control.follow_gap_m)
    rt.bus.subscribe("/truth/pose", run.truth_pose.append)
    rt.bus.subscribe("/truth/leader", run.truth_leader.append)
    rt.bus.subscribe("/truth/leader_pose", run.leader_pose.append)
    last = [ctl.state]

    def watch(_msg: object) -> None:
        if ctl.state != last[0]:
            last[0] = ctl.state
            run.states.append((rt.clock.now_ns() / 1e9, ctl.state))

    rt.bus.subscribe("/control/steering", watch)
    rt.run_until(int(duration_s * 1e9))
    rt.stop()
    return run


@pytest.fixture(scope="module")
def straight() -> Run:
    return run_follow(scenario("leader-straight"), 30.0)


@pytest.fixture(scope="module")
def s_curve() -> Run:
    """With noisy detections: σ 5 cm on x and y, 5 cm/s on speed (issue 17's goals on the
    S-curve are 8 cm / 4 cm RMS within 10 m)."""
    return run_follow(scenario("leader-s-curve"), 30.0, sigma_m=0.05, speed_sigma_mps=0.05)


def _print(name: str, k: dict[str, float]) -> None:
    print(f"\n{name}: " + ", ".join(f"{n} {v:.3f}" for n, v in k.items()
                                     if isinstance(v, float)))


def test_follows_straight_leader_at_the_gap(straight: Run) -> None:
    k = straight.kpis()
    _print("leader-straight", k)
    assert k["gap_error_rms_m"] <= 0.3
    assert k["lateral_error_rms_m"] <= 0.1
    assert straight.follower_xy[-1][0] - straight.follower_xy[0][0] > 15.0  # it did drive


def test_follows_s_curve_on_the_leaders_path(s_curve: Run) -> None:
    k = s_curve.kpis()
    _print("leader-s-curve, noisy detections", k)
    assert k["gap_error_rms_m"] <= 0.3
    assert k["lateral_error_rms_m"] <= 0.1


STOP_S = 12.0  # leader-standing run
LOST_AT_S = 10.0  # the leader vanishes (no detections) from here in the lost run


@pytest.fixture(scope="module")
def standing() -> Run:
    """The leader never moves; the follower starts 12 m behind it."""
    return run_follow(scenario("leader-straight", wait_s=600.0, start_gap_m=12.0), STOP_S)


@pytest.fixture(scope="module")
def lost() -> Run:
    return run_follow(scenario("leader-straight"), LOST_AT_S + 5.0, lost_from_s=LOST_AT_S)


def true_speed(r: Run) -> np.ndarray:
    return np.r_[0.0, np.hypot(*np.diff(r.follower_xy, axis=0).T) / np.diff(r.t_s)]


def test_follower_stops_behind_a_standing_leader_at_no_less_than_the_min_gap(standing: Run) -> None:
    v = true_speed(standing)
    gap_min = standing.gap_m.min()
    print(f"\nstanding leader: gap {standing.gap_m[0]:.2f} m -> {standing.gap_m[-1]:.2f} m "
          f"(min {gap_min:.2f} m), top speed {v.max():.2f} m/s, final {v[-5:].max():.3f} m/s")
    assert standing.gap_m[0] - standing.gap_m[-1] > 3.0  # it approached
    assert gap_min >= 4.0  # the configured minimum gap (stop_gap_m)
    assert v[-5:].max() < 0.02  # standing at the end
    assert abs(standing.gap_m[-1] - standing.gap_set_m) < 0.3


def test_follower_stops_smoothly_when_the_leader_is_lost(lost: Run) -> None:
    """Within the timeout the last speed is held, then a ramp at the braking deceleration:
    the stop takes v·leader_lost_s + v²/(2·a_brake) ≈ 0.88 + 1.29 m, stated as ≤ 2.5 m."""
    v = true_speed(lost)
    k0 = int(np.searchsorted(lost.t_s, LOST_AT_S))
    moved = float(np.hypot(*(lost.follower_xy[-1] - lost.follower_xy[k0])))
    decel = -np.diff(v[k0:]) / np.diff(lost.t_s[k0:])
    print(f"\nleader lost at {v[k0]:.2f} m/s: stopped after {moved:.2f} m, "
          f"peak deceleration {decel.max():.2f} m/s², states {lost.states}")
    assert v[k0] > 0.8
    assert v[-5:].max() < 0.02
    assert moved <= 2.5
    assert decel.max() < 0.6  # the drive's limit is 0.5 m/s², the ramp 0.3: no jolt
    assert [s for _, s in lost.states][-1] == "lost"


def test_closed_loop_is_deterministic(lost: Run) -> None:
    """The lost run again (following, dropout, lost, stop): the same figures, sample for sample."""
    again = run_follow(scenario("leader-straight"), LOST_AT_S + 5.0, lost_from_s=LOST_AT_S)
    assert np.array_equal(again.gap_m, lost.gap_m)
    assert np.array_equal(again.follower_xy, lost.follower_xy)
    np.testing.assert_equal(again.kpis(), lost.kpis())
    assert again.states == lost.states


def _whole_stack(tmp_path, name: str, duration_s: float) -> dict:
    figs = closed_loop(tmp_path, name, load_vehicle(ROOT / "configs" / "follower_tractor.yaml"),
                       duration_s)
    _print(f"whole stack, {name}", figs)
    states = [e["state"] for e in figs["safety_events"]]
    assert "active" in states and "stopping" not in states, figs["safety_events"]
    return figs


def test_the_whole_stack_follows_the_leader(tmp_path) -> None:
    """Straight: 20 s measured gap RMS 0.261 m, lateral RMS 0.042 m, 13.3 m driven; the
    leader's start at 5 s weighs most in this short run (the camera costs ~1.5 s of CPU per
    field second). It read 0.215 m while fusion's float heading was over-confident: the
    standing leader then seemed to move up to 0.6 m/s, which closed the start gap early."""
    figs = _whole_stack(tmp_path, "leader-straight", 20.0)
    assert figs["distance_driven_m"] > 12.0
    assert figs["gap_error_rms_m"] <= 0.3  # issue 19
    assert figs["lateral_error_rms_m"] <= 0.1


def test_the_whole_stack_follows_the_leader_on_the_s_curve(tmp_path) -> None:
    """S-curve (2 m sideways, 30 m wavelength): the follower reaches the leader's start point
    at ~16 s, so 30 s is the shortest run that scores the turn from the crest through the
    inflection, where the two tractors are 30–35° apart. Measured gap RMS 0.166 m, lateral
    RMS 0.053 m, max 0.173 m (the follower joining the leader's path at its start point),
    21.9 m driven. Before the depth detector cut a turned cab's side face off, the window
    came out 0.11 m sideways there and the run gave lateral RMS 0.096 m (max 0.29 m), inside
    the goal by too little to pin."""
    figs = _whole_stack(tmp_path, "leader-s-curve", 30.0)
    assert figs["distance_driven_m"] > 20.0
    assert figs["gap_error_rms_m"] <= 0.3  # issue 19
    assert figs["lateral_error_rms_m"] <= 0.1
    assert figs["lateral_error_max_m"] <= 0.25  # the old detector: 0.29 m


# ---------------------------------------------------------------- leader hidden by an obstacle

# the occluder stands on the leader's path in [12, 16) s, 13 m along it from the follower's
# start: between the two when it appears (the leader's rear 1 m past it)
HIDE_S, SHOW_S, RESUME_S, END_S = 12.0, 16.0, 17.5, 29.0
OCCLUDER_AT_M = 13.0


@pytest.fixture(scope="module")
def hidden(tmp_path_factory):
    """The whole closed loop (fusion, the leader follower, the safety supervisor armed at
    start, ``Drive`` through CANopen) with the leader's detections from the truth, whose
    visibility the scene's occluder decides; the operator sends ``resume`` at RESUME_S."""
    from agrihil.control.safety import COMMAND_TOPIC
    from agrihil.messages import SafetyCommand
    from hil_tests.closed_loop_fixtures import at, scenario_file
    from hil_tests.leader_truth import LeaderTruthAdapter

    tmp = tmp_path_factory.mktemp("hidden")
    sc = scenario_file(tmp, "leader-straight", leader={"occluder": {
        "at_m": OCCLUDER_AT_M, "from_s": HIDE_S, "until_s": SHOW_S}})
    v = load_vehicle(ROOT / "configs" / "follower_tractor.yaml")
    v = v.model_copy(update={"devices": {n: d for n, d in v.devices.items() if n != "camera"},
                             "pipelines": []})
    run = Run([], [], [], [], v.control.follow_gap_m)

    def setup(sim):
        sim.rt.add(LeaderTruthAdapter())
        sim.rt.bus.subscribe("/truth/pose", run.truth_pose.append)
        sim.rt.bus.subscribe("/truth/leader", run.truth_leader.append)
        sim.rt.bus.subscribe("/truth/leader_pose", run.leader_pose.append)
        at(sim, RESUME_S, lambda: sim.rt.bus.publish(
            COMMAND_TOPIC, SafetyCommand(int(RESUME_S * 1e9), "resume", "operator")))

    figs = closed_loop(tmp / "run", sc, v, END_S, setup=setup)
    return figs, run


def _at(run: Run, t_s: float) -> int:
    return int(np.searchsorted(run.t_s, t_s))


def test_leader_behind_an_obstacle_stops_and_resumes_only_on_operator_action(hidden) -> None:
    figs, run = hidden
    ev = figs["safety_events"]
    v, t = true_speed(run), run.t_s
    seen = np.array([m.detected for m in run.truth_leader])
    # the scene hides the leader exactly while the occluder stands
    assert seen[_at(run, HIDE_S - 2):_at(run, HIDE_S)].all()
    assert not seen[_at(run, HIDE_S) + 1:_at(run, SHOW_S)].any()
    assert seen[_at(run, SHOW_S) + 1:].all()
    stopping = next(e for e in ev if e["state"] == "stopping")
    stopped = next(e for e in ev if e["state"] == "stopped")
    print(f"\nleader hidden at {v[_at(run, HIDE_S)]:.2f} m/s: {stopping}, {stopped}")
    assert stopping["reason"].startswith("/leader: 10 consecutive failed perception frames")
    assert stopped["reason"] == stopping["reason"]
    assert HIDE_S < stopping["t_s"] <= HIDE_S + 1.3 and stopped["t_s"] < SHOW_S
    # within a bounded distance: 10 failed frames at 10 Hz (and 0.2 s of slack) at the speed
    # it had, then v²/2a at the supervisor's 0.5 m/s² (it was still closing the start gap)
    k0, k1 = _at(run, HIDE_S), _at(run, stopped["t_s"])
    moved = float(np.hypot(*(run.follower_xy[k1] - run.follower_xy[k0])))
    assert v[k0] > 0.8 and moved <= v[k0] * 1.2 + v[k0] ** 2 / (2 * 0.5)
    # the follower's nose (3.2 m ahead of its rear axle) stayed clear of the box
    assert run.follower_xy[k1][0] - run.follower_xy[0][0] + 3.2 < OCCLUDER_AT_M - 0.5 - 0.5
    # the leader is back at SHOW_S, yet the follower stands until the operator resumes
    after = [e for e in ev if e["t_s"] > stopped["t_s"]]
    assert after[0]["state"] == "armed" and after[0]["t_s"] == pytest.approx(RESUME_S)
    assert "resumed (operator)" in after[0]["reason"]
    assert v[_at(run, stopped["t_s"]) + 1:_at(run, RESUME_S)].max() < 0.02
    assert after[1]["state"] == "active" and after[1]["t_s"] < RESUME_S + 0.5
    assert [e["state"] for e in after[2:]] == []  # and follows to the end
    # it follows again: closes the 3 m the leader gained (the gap law's 2 s time constant,
    # under the drive's acceleration limit), then holds the gap
    k = run.kpis(from_s=RESUME_S + 8.5)
    print(f"after resume: gap {run.gap_m[_at(run, RESUME_S)]:.2f} m -> {run.gap_m[-1]:.2f} m, {k}")
    assert run.gap_m[_at(run, RESUME_S)] > run.gap_set_m + 2.0  # the leader drove on
    assert k["gap_error_rms_m"] <= 0.3 and k["lateral_error_rms_m"] <= 0.1
