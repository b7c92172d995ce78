"""Closed loop, faults: the safety supervisor stops the vehicle (or keeps it guided) when a
device fails mid-row. Lockstep, scored against the simulator's truth."""

from __future__ import annotations

import math

import pytest
from closed_loop_fixtures import at, closed_loop, event, paddy, paddy_weeder, with_drive


class Track:
    """True speed and position of the vehicle (``/truth/pose``) and ``/fusion/pose`` flags."""

    def __init__(self) -> None:
        self.truth: list[tuple[float, float, float]] = []
        self.degraded: list[tuple[float, bool]] = []

    def __call__(self, sim) -> None:
        sim.rt.bus.subscribe("/truth/pose", lambda p: self.truth.append(
            (p.stamp_ns / 1e9, p.position[0], p.position[1])))
        sim.rt.bus.subscribe("/fusion/pose", lambda p: self.degraded.append(
            (p.stamp_ns / 1e9, p.degraded)))

    def distance(self, t0: float, t1: float = math.inf) -> float:
        pts = [(x, y) for t, x, y in self.truth if t0 <= t <= t1]
        return sum(math.hypot(b[0] - a[0], b[1] - a[1]) for a, b in zip(pts, pts[1:]))

    def speed(self, t: float) -> float:
        pts = [(s, x, y) for s, x, y in self.truth if t - 0.1 <= s <= t]
        (s0, x0, y0), (s1, x1, y1) = pts[0], pts[-1]
        return math.hypot(x1 - x0, y1 - y0) / max(s1 - s0, 1e-9)


def _fast_weeder():
    """1 m/s, a 2.5 m/s² supervised stop (drive and motors allow 3 m/s²), LiDAR scans required
    every 0.2 s (two periods of the URG-04LX's 10 Hz)."""
    v = paddy_weeder(speed_mps=1.0, stop_decel_mps2=2.5, input_max_age_s={"/front_lidar/scan": 0.2})
    return with_drive(v, max_speed_mps=1.0, max_accel_mps2=3.0)


UNPLUG_S = 6.0


@pytest.fixture(scope="module")
def unplugged(tmp_path_factory):
    runs = []
    for k in range(2):  # twice: lockstep runs repeat exactly
        track = Track()

        def setup(sim, track=track):
            track(sim)
            at(sim, UNPLUG_S, sim.emulators["front_lidar"].unplug)

        tmp = tmp_path_factory.mktemp(f"unplug{k}")
        f = closed_loop(tmp / "run", paddy(tmp), _fast_weeder(), 8.0, setup=setup)
        runs.append((f, track))
    return runs


@pytest.mark.slow
def test_lidar_unplugged_at_1mps_stops_within_half_a_metre(unplugged):
    f, track = unplugged[0]
    assert track.speed(UNPLUG_S) == pytest.approx(1.0, abs=0.05)  # at speed when it happened
    stopping, stopped = event(f, "stopping"), event(f, "stopped")
    assert stopping["reason"].startswith("/front_lidar/scan: no message for")
    assert stopped["reason"] == stopping["reason"] and f["safety_events"][-1] == stopped
    assert UNPLUG_S < stopping["t_s"] <= UNPLUG_S + 0.3
    assert track.distance(UNPLUG_S) <= 0.5  # controlled stop within 0.5 m of the unplug
    assert track.speed(8.0) < 0.01


@pytest.mark.slow
def test_two_lockstep_runs_give_identical_kpis(unplugged):
    (a, _), (b, _) = unplugged
    keys = ("lateral_offset_p95_m", "lateral_offset_max_m", "lateral_offset_rms_m",
            "distance_driven_m", "safety_events", "devices")
    assert {k: a[k] for k in keys} == {k: b[k] for k in keys}


@pytest.mark.slow
def test_drive_heartbeat_stops_within_two_periods(tmp_path):
    hb_s = 0.1  # the cia402 drives' heartbeat_ms default (100 ms)

    def setup(sim):
        at(sim, 5.0, lambda: sim.emulators["left_drive"].inject("silent"))

    f = closed_loop(tmp_path / "run", paddy(tmp_path), paddy_weeder(), 6.0, setup=setup)
    fault = event(f, "fault")
    assert event(f, "active")["t_s"] < 5.0
    assert fault is not None and "heartbeat lost" in fault["reason"]
    assert fault["reason"].startswith("drive left_drive")  # its state or its diagnostic
    assert 5.0 < fault["t_s"] <= 5.0 + 2 * hb_s


@pytest.mark.slow
def test_rtk_fix_lost_for_10_s_rows_keep_guiding(tmp_path):
    track = Track()
    sc = paddy(tmp_path, outages=[{"start_s": 4.0, "duration_s": 10.0}])
    f = closed_loop(tmp_path / "run", sc, paddy_weeder(), 14.0, setup=track)
    assert event(f, "stopping") is None and event(f, "fault") is None  # never stopped
    assert track.distance(4.0, 14.0) > 2.5  # 0.3 m/s for 10 s, guided by the rows
    assert f["lateral_offset_rms_m"] <= 0.02
    during = [d for t, d in track.degraded if 6.0 <= t <= 14.0]
    before = [d for t, d in track.degraded if 3.0 <= t <= 4.0]
    assert during and all(during)  # the pose says it is dead reckoning
    assert before and not any(before)
