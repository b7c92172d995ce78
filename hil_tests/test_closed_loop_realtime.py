"""Closed loop on the wall clock: the lockstep paddy run's live twin. The simulator feeds the
emulators in real time, the serial devices talk to their unmodified drivers over real
pseudo-terminals, the two drives over python-can's virtual bus (canopen's own threads), and the
whole stack (fusion, LiDAR rows, the row follower, the supervisor armed at start) steers.

Scored like the lockstep run against the simulator's truth, with looser bounds: on the wall
clock scans and commands come late by whatever the machine's scheduling adds, and the run is
not repeatable. The simulator shares the stack's one event loop, so the process needs about
half a core or more (the lockstep twin at the config's rates: 9.5 CPU s per 10 s of field
time here, plus the pty and CAN threads; this run's 20 Hz motor cycle and 10 Hz truth poses
cost less). A process given less falls behind the wall clock, and then everything is late:
the emulated devices (a drive whose heartbeat the starved loop sends late is rightly declared
lost: the emulated producer shares the loop), and the stack's inputs. That says nothing about
the transports, so the run is skipped with its figures when more than ``LOOP_LATE_MAX`` of the
event loop's events (simulator, drivers and stack) ran over 100 ms late
(``LiveScheduler.behind``). On a shared machine with ``sched_autogroup`` on, ``nice`` ranks a
process only within its own session: another session's load takes its share whatever the
niceness (here, at load ~10 from other sessions: at ``nice -n -10`` alone a run had CPU
share 0.46 and 22 % of its events over 100 ms late; with its session's autogroup at nice −10
too, 0.8 and 0.4–2.7 %).

Unstarved, the loop is still busy in spells (the drives' SDO boot, a LiDAR sweep: 50–150 ms
handlers), so inputs reach fusion up to ~300 ms after their stamps; fusion refilters those
(``PoseComponent.refiltered``) instead of dropping them past its 0.15 s reorder window.
With the LiDAR row detector's start-up lock (a standing vehicle's weed is no row), 10 of 10
unstarved runs passed here at load ~1: RMS 0.86–1.25 cm, max 1.20–1.67 cm, 0–177 inputs
refiltered, none dropped."""

from __future__ import annotations

import time

import pytest
from closed_loop_fixtures import paddy, paddy_weeder

from agrihil.fusion.components import fusion_components
from agrihil.runtime import Runtime
from agrihil.sim.closed_loop import AutoArm, RowKpis
from agrihil.sim.run import MOTOR_DRIVERS, build_simulation
from agrihil.sim.scenario import load_scenario
from agrihil.sim.sensors import UNIX_AT_START_NS
from agrihil.sim.truth import TruthPublisher
from agrihil.stack import build_pipelines, control_components

DURATION_S = 10.0  # wall seconds of closed loop after the graph has started
CONTROL_RATE_HZ = 20  # the motor drivers' cycle (the config's 100 Hz is for the vehicle's CPU)
LOOP_LATE_MAX = 0.05  # share of the loop's events over 100 ms late that voids the run


def _live_paddy(tmp_path):
    sc = load_scenario(paddy(tmp_path))
    v = paddy_weeder()
    channel = f"rt_{tmp_path.name[-10:]}"  # a virtual bus of this test's own
    # a slower heartbeat and cycle than the config's 100 ms / 100 Hz, as test_run_cmd's rig:
    # canopen's threads on a shared machine are late by a few hundred ms
    slow = {"heartbeat_ms": 500, "control_rate_hz": CONTROL_RATE_HZ}
    devices = {n: d.model_copy(update={"url": f"can://virtual/{channel}",
                                       "options": {**d.options, **slow}})
               if d.driver in MOTOR_DRIVERS else d for n, d in v.devices.items()}
    proj = v.projection.model_copy(update={"origin_lat_deg": sc.field.origin_lat_deg,
                                           "origin_lon_deg": sc.field.origin_lon_deg})
    return sc, v.model_copy(update={"devices": devices, "projection": proj})


@pytest.mark.slow
def test_paddy_rows_in_real_time_over_ptys_and_a_virtual_can_bus(tmp_path):
    t_build = time.monotonic()
    sc, v = _live_paddy(tmp_path)
    rt = Runtime("live", seed=sc.seed, live_start_ns=0)
    # truth poses at 10 Hz, not 50: the KPIs sample the rows at 10 Hz, and the CPU goes to
    # the loop under test
    sim = build_simulation(sc, v, rt=rt, wire="pty", motion="motors", pilot=False, truth=False)
    sim.truth = rt.add(TruthPublisher(sim.world, sim.vehicle, pose_hz=10.0))
    sim_owners = {c.name for c in rt.components} - {"drive"} - set(sim.drivers)
    for c in build_pipelines(["fusion", "rows_lidar"], v, fusion=lambda x: fusion_components(
            x, stack_unix_ns=UNIX_AT_START_NS)):
        rt.add(c)
    comps = control_components(v, drive=False)  # the simulation has its Drive
    for c in comps:
        rt.add(c)
    sup = comps[-1]
    rt.add(AutoArm())
    kpi = rt.add(RowKpis(v))
    t_start = time.monotonic()
    rt.start()
    print(f"\nbuilt in {t_start - t_build:.1f} s, started in {time.monotonic() - t_start:.1f} s")
    cpu0, wall0, start_s = time.process_time(), time.monotonic(), rt.clock.now_s()
    try:
        rt.run_for(DURATION_S)
    finally:
        end_s = rt.clock.now_s()
        cpu_share = (time.process_time() - cpu0) / (time.monotonic() - wall0)
        rt.stop()
    sched = rt.scheduler
    late_share = sum(sched.behind.values()) / max(1, sum(sched.dispatched.values()))
    sim_late = (sum(n for o, n in sched.behind.items() if o in sim_owners)
                / max(1, sum(n for o, n in sched.dispatched.items() if o in sim_owners)))
    f = kpi.figures()
    events = sup.figures()
    lidar = sim.drivers["front_lidar"]
    rpdo = {n: sim.emulators[n].rpdo_received for n in ("left_drive", "right_drive")}
    pose = next(c for c in rt.components if c.name == "pose")
    print(f"\nreal time, {DURATION_S:g} s: " + ", ".join(f"{k} {val:.4f}" for k, val in f.items())
          + f"; cpu share {cpu_share:.2f}; events over 100 ms late {late_share:.1%} (simulator "
          f"{sim_late:.1%}), worst {sched.behind_max_ns / 1e6:.0f} ms; inputs fusion refiltered "
          f"{pose.refiltered}, dropped late {pose.late}; scans {lidar.scans}; rpdo {rpdo}; "
          f"safety {events}")
    if late_share > LOOP_LATE_MAX:
        pytest.skip(f"the machine starved the run (CPU share {cpu_share:.2f} of a core, "
                    f"{late_share:.0%} of the loop's events over 100 ms late; fusion dropped "
                    f"{pose.late} late inputs): every device and the stack were late")
    assert {sim.drivers[n].link.url.scheme for n in ("front_lidar", "ahrs", "gnss")} == {"pty"}
    states = [e["state"] for e in events]
    assert "active" in states and "stopping" not in states and "fault" not in states, events
    active_s = end_s - next(e["t_s"] for e in events if e["state"] == "active")
    # the bytes and frames really flowed, half of what the rates give at least: 10 Hz scans
    # over the ptys, the motor driver's RPDO every control cycle over the CAN bus
    assert lidar.scans >= 0.5 * 10 * (end_s - start_s)
    assert min(rpdo.values()) >= 0.5 * CONTROL_RATE_HZ * active_s
    assert f["distance_driven_m"] >= 0.6 * v.control.speed_mps * active_s
    # lockstep (test_closed_loop_rows): RMS ≤ 2 cm, p95 ≤ 3, max ≤ 6
    assert f["lateral_offset_rms_m"] <= 0.04
    assert f["lateral_offset_max_m"] <= 0.08
