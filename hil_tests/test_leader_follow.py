"""Leader following's geometry, gap law and component, without the simulator."""

from __future__ import annotations

import math

import numpy as np
import pytest
from pydantic import ValidationError

from agrihil.config import ControlConfig, load_vehicle
from agrihil.control.leader_follow import (
    STANDSTILL_MPS,
    FollowParams,
    LeaderFollowComponent,
    gap_speed,
    goal_point,
    leader_kpis,
    leader_kpis_from_truth,
    project,
    pursuit_curvature,
    smooth_path,
    steer_for,
    to_base,
)
from agrihil.control.drive import rate_limit
from agrihil.messages import LeaderEstimate, PointCloud, PoseEstimate, SteeringCommand, quat_from_rpy
from agrihil.runtime import Runtime
from agrihil.stack import CONTROLLERS

P = FollowParams(max_speed_mps=2.5, brake_mps2=0.3, wheelbase_m=1.95)


def arc(radius: float, length: float, step: float = 0.25) -> np.ndarray:
    """A left-turning arc starting at the origin heading +x."""
    a = np.arange(0.0, length, step) / radius
    return np.stack([radius * np.sin(a), radius * (1 - np.cos(a))], 1)


def test_project_gives_signed_lateral_and_arc_length() -> None:
    path = np.array([[0.0, 0.0], [10.0, 0.0], [10.0, 10.0]])
    pr = project(path, (4.0, 0.5))
    assert (pr.segment, pr.s_m, pr.lateral_m, pr.interior) == (0, pytest.approx(4.0), pytest.approx(0.5), True)
    assert project(path, (9.0, 3.0)).lateral_m == pytest.approx(1.0)  # left of the second leg
    assert project(path, (4.0, -0.5)).lateral_m == pytest.approx(-0.5)
    assert not project(path, (-2.0, 0.0)).interior


def test_pure_pursuit_on_an_arc_is_the_arc_curvature() -> None:
    """On the path, pure pursuit's arc through the goal is the path's own circle (no offset)."""
    R = 12.0
    goal = goal_point(arc(R, 20.0, 0.05), 2.0)
    assert goal is not None
    assert pursuit_curvature(goal) == pytest.approx(1.0 / R, rel=2e-3)


def test_aiming_at_the_leader_would_cut_the_corner() -> None:
    """6 m of straight, then a 12 m arc the leader has already entered: the path says go
    straight, the leader's bearing says turn now."""
    straight = np.stack([np.arange(0.0, 6.0, 0.05), np.zeros(120)], 1)
    path = np.concatenate([straight, arc(12.0, 4.0, 0.05) + (6.0, 0.0)])
    assert pursuit_curvature(goal_point(path, 2.0)) == pytest.approx(0.0, abs=1e-9)
    assert pursuit_curvature(path[-1]) > 0.005


def follow_arc(radius: float, offset_m: float, v: float = 0.88, seconds: float = 30.0,
               steer_rate_deg_s: float = 20.0) -> np.ndarray:
    """Bicycle model under the controller's pursuit, steering rate-limited as the Drive does;
    returns the lateral error to the arc at each 50 ms step."""
    path = arc(radius, 60.0)
    x, y, yaw, delta = 0.0, offset_m, 0.0, 0.0
    dt = 0.05
    errors = []
    for _ in range(int(seconds / dt)):
        goal = goal_point(to_base(path, x, y, yaw), P.lookahead_m)
        target = steer_for(pursuit_curvature(goal), P)[0] if goal is not None else delta
        delta = rate_limit(delta, target, math.radians(steer_rate_deg_s), dt)
        w = v * math.tan(delta) / P.wheelbase_m
        x += v * dt * math.cos(yaw + w * dt / 2)
        y += v * dt * math.sin(yaw + w * dt / 2)
        yaw += w * dt
        errors.append(project(path, (x, y)).lateral_m)
    return np.array(errors)


def test_path_following_error_on_a_known_arc() -> None:
    """12 m radius (seed 004's S-curve at its tightest is 11.4 m), starting 0.3 m off."""
    e = follow_arc(12.0, 0.3)
    settled = np.abs(e[200:])  # after 10 s, 8.8 m
    print(f"\narc R 12 m from 0.3 m off: |error| after 10 s max {settled.max() * 100:.2f} cm, "
          f"first 10 s max {np.abs(e[:200]).max():.3f} m")
    assert settled.max() < 0.01
    assert np.abs(e).max() <= 0.31  # no overshoot past the start offset


def test_smoothing_keeps_an_arc_and_removes_noise() -> None:
    R = 12.0
    clean = arc(R, 20.0, 0.26)
    noisy = clean + np.random.default_rng(1).normal(0.0, 0.05, clean.shape)
    sm = smooth_path(noisy)
    err_clean = np.abs([project(clean, tuple(q)).lateral_m for q in smooth_path(clean)[4:-4]])
    err_noisy = np.abs([project(clean, tuple(q)).lateral_m for q in sm[8:-8]])
    raw = np.abs([project(clean, tuple(q)).lateral_m for q in noisy[8:-8]])
    assert err_clean.max() < 0.003
    assert np.sqrt(np.mean(err_noisy**2)) < 0.5 * np.sqrt(np.mean(raw**2))
    assert len(smooth_path(clean[:1])) == 1


def simulate_gap(gap: float, v_f: float, leader_v, seconds: float = 30.0,
                 delay_s: float = 0.0) -> np.ndarray:
    """Gap over time, the follower acceleration-limited as the Drive (0.5 m/s²), the
    leader's speed seen ``delay_s`` late (a track's lag)."""
    dt = 0.05
    out = []
    for k in range(int(seconds / dt)):
        t = k * dt
        v_f = rate_limit(v_f, gap_speed(gap, leader_v(t - delay_s), P), 0.5, dt)
        gap += (leader_v(t) - v_f) * dt
        out.append(gap)
    return np.array(out) - P.gap_m


def test_gap_response_to_a_step() -> None:
    """A 2 m gap step (seed 004's 10 m start, 8 m kept) with the leader cruising; then the
    leader pulling away from standstill (0.3 m/s², as simulated) seen 0.3 s late."""
    g = simulate_gap(10.0, 0.88, lambda t: 0.88)
    settle = float(np.argmax(np.abs(g) < 0.05)) * 0.05
    print(f"\ngap step 2 m: within 5 cm after {settle:.1f} s, undershoot {max(0.0, -g.min()) * 100:.1f} cm")
    assert settle < 10.0
    assert g.min() > -0.05
    assert np.all(np.diff(g) <= 1e-9)  # closes monotonically
    h = simulate_gap(8.0, 0.0, lambda t: min(0.88, max(0.0, 0.3 * (t - 1.0))), delay_s=0.3)
    print(f"leader pulls away, speed seen 0.3 s late: gap error max {np.abs(h).max():.3f} m, "
          f"after 15 s {np.abs(h[300:]).max() * 100:.2f} cm")
    assert 0.01 < np.abs(h).max() < 0.3
    assert np.abs(h[300:]).max() < 0.02


def test_gap_law_stops_before_the_minimum_gap() -> None:
    """A standing leader 14 m ahead: the follower approaches and stops, never inside the
    minimum gap, at no more than the braking deceleration."""
    dt, gap, v_f = 0.05, 14.0, 0.0
    for _ in range(int(20 / dt)):
        v_new = rate_limit(v_f, gap_speed(gap, 0.0, P), 0.5, dt)
        gap -= v_new * dt
        v_f = v_new
        assert gap >= P.min_gap_m
    assert v_f == 0.0  # standing within 20 s, not creeping
    assert P.min_gap_m <= gap <= P.gap_m + STANDSTILL_MPS / P.gap_gain_per_s + 0.01
    assert gap_speed(P.min_gap_m - 0.1, 2.0, P) == 0.0


def test_kpis_from_known_offsets() -> None:
    track = np.stack([np.linspace(0, 50, 201), np.zeros(201)], 1)
    xy = np.stack([np.linspace(-5, 45, 11), np.r_[[9.0], np.full(10, 0.1)]], 1)  # first: before the track
    gaps = np.full(11, 8.2)
    k = leader_kpis(xy, gaps, track, 8.0)
    assert k["lateral_error_rms_m"] == pytest.approx(0.1)
    assert k["gap_error_rms_m"] == pytest.approx(0.2)
    assert k["samples_count"] == 11


def test_kpis_from_truth_messages_skip_a_standing_leaders_repeats() -> None:
    """The leader stands at x = 10 for a while (repeated poses), then drives along +x; the
    follower, 0.05 m left of that line, is scored only once it is on the driven track."""
    q = quat_from_rpy(0, 0, 0)
    lead = [PoseEstimate(i * 100_000_000, "world", "leader/base_link",
                         (10.0 + max(0, i - 20) * 0.1, 0.0, 0.0), q) for i in range(200)]
    fol = [PoseEstimate(i * 20_000_000, "world", "base_link", (i * 0.02, 0.05, 0.0), q)
           for i in range(1000)]
    rel = [LeaderEstimate(i * 100_000_000, True, (8.1, 0.0, 1.9)) for i in range(200)]
    k = leader_kpis_from_truth(fol, rel, lead, 8.0, from_ns=1_000_000_000)
    assert k["gap_error_rms_m"] == pytest.approx(0.1)
    assert k["lateral_error_rms_m"] == pytest.approx(0.05)
    assert k["samples_count"] == 190
    standing = leader_kpis_from_truth(fol, rel, lead[:10], 8.0)
    assert math.isnan(standing["lateral_error_rms_m"])  # no driven path to score against
    assert standing["gap_error_rms_m"] == pytest.approx(0.1)


def test_config_wants_the_gaps_in_order() -> None:
    assert ControlConfig().follow_gap_m == 8.0
    with pytest.raises(ValidationError, match="stop_gap_m < follow_gap_m < max_gap_m"):
        ControlConfig(follow_gap_m=3.0)


# --------------------------------------------------------------------------- component


class Bench:
    """The component alone on a lockstep bus, fed a pose, a straight path and the leader."""

    def __init__(self, configs_dir) -> None:
        self.vehicle = load_vehicle(configs_dir / "follower_tractor.yaml")
        self.rt = Runtime("lockstep", strict=True)
        self.ctl = self.rt.add(CONTROLLERS["leader_following"](self.vehicle)[0])
        self.cmds: list[SteeringCommand] = []
        self.rt.bus.subscribe("/control/request", self.cmds.append)
        self.x = 0.0
        self.seen = 0

    def step(self, seconds: float, v: float, leader: bool, gap: float = 8.0,
             degraded: bool = False) -> None:
        for _ in range(round(seconds / 0.1)):
            now = self.rt.clock.now_ns()
            self.x += v * 0.1
            self.rt.bus.publish("/fusion/pose", PoseEstimate(
                now, "world", "base_link", (self.x, 0.5, 0.0), quat_from_rpy(0, 0, 0),
                linear_velocity=(v, 0.0, 0.0), angular_velocity=(0.0, 0.0, 0.0),
                degraded=degraded))
            pts = np.zeros((100, 3), np.float32)
            pts[:, 0] = np.linspace(self.x - 20, self.x + gap, 100)
            self.rt.bus.publish("/leader/path", PointCloud(now, "world", pts))
            if leader:
                self.seen = now
                self.rt.bus.publish("/leader", LeaderEstimate(now, True, (gap, 0.0, 1.9), 0.0, v, 0.0))
            else:
                self.rt.bus.publish("/leader", LeaderEstimate(
                    now, False, seconds_since_seen=(now - self.seen) / 1e9))
            self.rt.run_for(0.1)


def test_component_steers_back_to_the_path_and_keeps_speed(configs_dir) -> None:
    b = Bench(configs_dir)
    b.step(2.0, 0.88, True)
    last = b.cmds[-1]
    assert last.source == "leader"
    assert last.speed_mps == pytest.approx(0.88, abs=0.01)
    assert last.steering_angle_rad < -0.05  # 0.5 m left of the path: steer right
    assert b.ctl.state == "following"


def test_component_waits_for_a_trusted_pose_then_keeps_it_through_an_outage(configs_dir) -> None:
    b = Bench(configs_dir)
    b.step(1.0, 0.0, True, degraded=True)
    assert b.ctl.state == "waiting" and all(c.speed_mps == 0.0 for c in b.cmds)
    b.step(1.0, 0.88, True)
    b.step(1.0, 0.88, True, degraded=True)  # an outage after the start: keeps following
    assert b.ctl.state == "following" and b.cmds[-1].speed_mps > 0.8


def test_component_stops_smoothly_when_the_leader_is_lost(configs_dir) -> None:
    b = Bench(configs_dir)
    b.step(2.0, 0.88, True)
    n = len(b.cmds)
    b.step(6.0, 0.88, False)
    speeds = np.array([c.speed_mps for c in b.cmds[n:]])
    t = np.arange(len(speeds)) / b.ctl.rate_hz
    timeout = b.ctl.p.lost_timeout_s
    assert np.all(speeds[t < timeout - 0.1] == pytest.approx(0.88, abs=0.01))  # a dropout: held
    assert speeds[-1] == 0.0
    steps = np.diff(speeds) * b.ctl.rate_hz
    assert steps.min() >= -b.ctl.p.brake_mps2 - 1e-9  # a ramp, not a jump
    assert b.ctl.state == "lost"


def test_component_ignores_a_path_in_another_frame(configs_dir) -> None:
    b = Bench(configs_dir)
    b.rt.bus.publish("/leader/path", PointCloud(0, "base_link", np.ones((3, 3), np.float32)))
    b.rt.run_for(0.1)
    assert len(b.ctl.path) == 0


def test_truth_adapter_publishes_the_contracts_path() -> None:
    """hil_tests/leader_truth.py (the stand-in for issue 17): world frame, oldest first,
    points ≥ 0.2 m apart, at most 60 m, a time per point, placed with fusion's pose."""
    from hil_tests.leader_truth import LeaderTruthAdapter

    rt = Runtime("lockstep", strict=True)
    rt.add(LeaderTruthAdapter())
    paths: list[PointCloud] = []
    leaders: list[LeaderEstimate] = []
    rt.bus.subscribe("/leader/path", paths.append)
    rt.bus.subscribe("/leader", leaders.append)
    q = quat_from_rpy(0, 0, math.pi / 2)  # follower heading +y (north)
    for i in range(800):  # 80 s at 10 Hz, the follower at 1 m/s, the leader 8 m ahead
        t = i * 100_000_000
        rt.bus.publish("/fusion/pose", PoseEstimate(t, "world", "base_link", (0.0, i * 0.1, 0.0), q))
        rt.bus.publish("/truth/leader", LeaderEstimate(t, True, (8.0, 0.0, 1.9), 0.0, 1.0, 0.0))
        rt.run_for(0.1)
    path = paths[-1]
    assert path.frame_id == "world" and path.points.dtype == np.float32
    steps = np.hypot(*np.diff(path.points[:, :2], axis=0).T)
    assert steps.min() >= 0.2 - 1e-4  # float32 at 80 m
    assert 59.0 < steps.sum() <= 60.0
    assert np.all(np.diff(path.times_ns) > 0) and len(path.times_ns) == len(path.points)
    assert path.points[-1, 0] == pytest.approx(0.0, abs=1e-4)  # turned by the pose's yaw
    assert 79.9 + 8.0 - path.points[-1, 1] < 0.2 + 1e-4  # the newest sample, or one 0.2 m short
    assert np.all(path.points[:, 2] == 0.0)
    assert leaders[-1].detected and leaders[-1].position[0] == 8.0


def test_component_steers_on_a_frame_at_once_not_at_its_next_tick(configs_dir) -> None:
    b = Bench(configs_dir)
    b.step(1.0, 0.88, True)
    b.rt.run_for(0.013)  # between two 20 Hz ticks
    now = b.rt.clock.now_ns()
    n = len(b.cmds)
    pts = np.zeros((100, 3), np.float32)
    pts[:, 0] = np.linspace(b.x - 20, b.x + 8.0, 100)
    # the leader pipeline's order: a frame's /leader, then its path
    b.rt.bus.publish("/leader", LeaderEstimate(now, True, (8.0, 0.0, 1.9), 0.0, 0.88, 0.0))
    b.rt.bus.publish("/leader/path", PointCloud(now, "world", pts))
    b.rt.run_for(0.001)
    assert [c.stamp_ns for c in b.cmds[n:]] == [now]
    assert b.cmds[-1].speed_mps == pytest.approx(0.88, abs=0.01)
