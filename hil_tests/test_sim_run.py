"""Simulated runs through the real wire: every sensor's emulator and driver, the CAN motor
controllers, the recorder; determinism of the whole graph; the CLI."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest

from agrihil.config import load_vehicle
from agrihil.messages import GnssFix, LaserScan
from agrihil.sim.run import build_simulation, device_figures
from agrihil.sim.scenario import FixPhase, load_scenario

ROOT = Path(__file__).resolve().parents[1]


def _run(scenario: str, config: str, seconds: float, motion: str = "script", gnss=None,
         camera_fps: float | None = None, **kw):
    sc = load_scenario(scenario)
    if gnss is not None:  # GnssModel fields to override (outages, schedule)
        model = sc.sensors.gnss.model_validate({**sc.sensors.gnss.model_dump(), **gnss})
        sc = sc.model_copy(update={"sensors": sc.sensors.model_copy(update={"gnss": model})})
    cfg = load_vehicle(ROOT / "configs" / config)
    if camera_fps is not None:  # fewer frames where a test looks only at the last ones
        cam = cfg.devices["camera"]
        devs = {**cfg.devices, "camera": cam.model_copy(update={"options": {**cam.options,
                                                                          "fps": camera_fps}})}
        cfg = cfg.model_copy(update={"devices": devs})
    sim = build_simulation(sc, cfg, motion=motion, render_scale=0.05, **kw)
    sim.rendered = {}  # every sample a source handed to its emulator, by device
    for name, src in sim.sources.items():
        def wrap(t, f=src.sample, n=name):
            out = f(t)
            sim.rendered.setdefault(n, []).append(out)
            return out
        src.sample = wrap
    got: dict[str, list] = {}
    sim.rt.bus.subscribe_pattern("*", lambda t, m: got.setdefault(t, []).append(m))
    sim.rt.run_for(seconds)
    sim.rt.stop()
    return sim, got


def test_rice_weeder_decodes_cleanly_through_every_driver():
    sim, got = _run("rice-paddy", "rice_weeder.yaml", 2.0)
    assert sim.rt.scheduler.error_count == 0
    figs = device_figures(sim, 2.0)
    for name in ("front_lidar", "ahrs", "camera", "left_drive", "right_drive"):
        assert figs[name]["decode_errors_count"] == 0, name
    # rates as configured: URG-04LX 10 Hz, MTi 100 Hz, camera 15 fps (first scan after 1 sweep)
    assert len(got["/front_lidar/scan"]) >= 18
    assert len(got["/ahrs/imu"]) == pytest.approx(200, abs=3)
    assert len(got["/camera/rgbd"]) == pytest.approx(30, abs=1)
    assert len(got["/gnss/fix"]) == pytest.approx(20, abs=2)
    # what the driver decoded from the SCIP bytes is what the simulator rendered, to the mm
    rendered = {r.stamp_ns: r for r in sim.rendered["front_lidar"]}
    matched = 0
    for s in got["/front_lidar/scan"]:
        truth = min(rendered.values(), key=lambda r: abs(r.stamp_ns - s.stamp_ns))
        assert abs(truth.stamp_ns - s.stamp_ns) < 5e6  # same sweep (a few ms of wire)
        n = min(len(s.ranges), len(truth.ranges))
        a, b = s.ranges[:n], truth.ranges[:n]
        both = np.isfinite(a) & np.isfinite(b)
        assert np.array_equal(np.isfinite(a), np.isfinite(b))  # same dropouts, none invented
        assert np.abs(a[both] - b[both]).max() <= 0.0005 + 1e-6  # SCIP carries whole mm
        matched += both.sum()
    assert matched > 1000
    # ground truth travels with the data
    for topic in ("/truth/pose", "/truth/rows", "/truth/plants", "/truth/row_lines",
                  "/truth/camera/plants", "/truth/camera/rows"):
        assert got.get(topic), topic
    assert len(got["/truth/pose"]) == pytest.approx(100, abs=2)


def test_gnss_heading_lever_arm_and_outage_reach_the_bus():
    # RTK fixed from the start (the default schedule reaches it after 5 s of simulated time
    # this test does not need): the outage and the fixes after it come 4 s sooner
    sim, got = _run("rice-paddy", "rice_weeder.yaml", 2.5,
                    gnss={"outages": [{"start_s": 1.5, "duration_s": 0.5}],
                          "schedule": [{"from_s": 0.0, "quality": "rtk_fixed"}]})
    assert sim.rt.scheduler.error_count == 0
    lost = [f for f in got["/gnss/fix"] if 1.6e9 <= f.stamp_ns <= 1.9e9]
    assert lost and all(f.quality == 0 and math.isnan(f.lat_deg) for f in lost)  # empty fields
    fixes = [f for f in got["/gnss/fix"] if isinstance(f, GnssFix) and f.quality == 4]
    assert fixes and fixes[-1].stamp_ns > 2.0e9, "RTK fixed again after the outage"
    g = sim.sources["gnss"]
    pose = sim.vehicle.pose(fixes[-1].stamp_ns / 1e9)
    x, y, z = g.proj.to_world(fixes[-1].lat_deg, fixes[-1].lon_deg, fixes[-1].alt_m)
    ant = pose.p[0] + pose.R[0] @ g.lever
    assert math.hypot(x - ant[0], y - ant[1]) < 0.05  # 1 cm RTK noise, 1.5 m mast on a rolling hull
    assert got.get("/gnss/heading")


def test_motor_driven_strawberry_robot_moves_through_the_can_path():
    sim, got = _run("strawberry", "strawberry_robot.yaml", 6.0, motion="motors")
    assert sim.rt.scheduler.error_count == 0
    P = sim.vehicle.pose(6.0)
    start = 1.0
    # the pilot asked for 0.4 m/s along the middle mound; the Roboteq emulator moved the wheels
    assert P.p[0, 0] - start > 1.0
    assert abs(P.p[0, 1]) < 0.05
    assert got["/drive_controller/state"] and got["/odom"]
    odo = got["/odom"][-1]
    assert odo.x == pytest.approx(P.p[0, 0] - start, rel=0.06)  # slip: ground < wheel travel


def _recording(tmp: Path, name: str, seed: int | None = None) -> bytes:
    from agrihil.commands.sim_cmd import run_recorded

    run_recorded("strawberry", None, 1.2, tmp / name, motion="motors", seed=seed,
                 render_scale=0.04, command="sim", rrd=False, view=False, progress=False)
    return (tmp / name / "run.mcap").read_bytes()


def test_same_scenario_and_seed_same_recording_byte_for_byte(tmp_path):
    """The whole graph — simulator, emulators, wire, drivers, CAN, recorder — repeats exactly."""
    a = _recording(tmp_path, "a")
    assert a == _recording(tmp_path, "b")
    assert a != _recording(tmp_path, "c", seed=99)


def test_sim_cli_records_and_summarises(tmp_path):
    from agrihil.commands.sim_cmd import run_recorded

    out = tmp_path / "run"
    figs = run_recorded("leader-straight", None, 2.0, out, motion="script", seed=None,
                        render_scale=0.03, command="sim", rrd=True, view=False, progress=False)
    s = json.loads((out / "summary.json").read_text())
    assert s["command"] == "sim" and s["figures"]["field_time_s"] == 2.0
    assert s["by_method"]["camera"]["frames_count"] == 60
    assert s["by_method"]["camera"]["decode_errors_count"] == 0
    assert (out / "run.mcap").stat().st_size > 0 and (out / "run.rrd").exists()
    from agrihil.logging import bagio

    topics = {m.topic for m in bagio.iter_messages(out, None)}
    assert {"/truth/leader", "/truth/leader_pose", "/truth/pose", "/gnss/fix"} <= topics
    assert any(t.startswith("/camera/rgbd") for t in topics)
    assert figs.figures["handler_errors_count"] == 0


def test_scripted_run_turns_the_wheels_it_drives_on():
    """Script mode: the CAN drives turn as the scripted wheels would (slip included), so wheel
    odometry over-reads the true distance by about the configured mean slip (2 %)."""
    sim, got = _run("rice-paddy", "rice_weeder.yaml", 8.0)
    P0, P1 = sim.vehicle.pose(3.0), sim.vehicle.pose(8.0)
    true = float(np.hypot(*(P1.p[0, :2] - P0.p[0, :2])))
    odo = [o for o in got["/odom"] if 3.0e9 <= o.stamp_ns <= 8.0e9]
    dist = odo[-1].x - odo[0].x
    assert dist / true == pytest.approx(1 / (1 - 0.02), abs=0.01)


def test_follower_tractor_follows_the_leader_through_its_ackermann_drives():
    """Leader S-curve, motor-driven: traction and steering CiA 402 drives move the tractor;
    the truth keeps the leader ahead, at about the scripted gap."""
    sim, got = _run("leader-s-curve", "follower_tractor.yaml", 14.0, motion="motors",
                    camera_fps=5.0)
    assert sim.rt.scheduler.error_count == 0
    le = got["/truth/leader"][-1]
    # on the curve the window is off to the side, but about the gap away (10 m minus 0.56 m
    # from the leader's rear axle to its cab's rear window)
    assert le.detected and math.hypot(le.position[0], le.position[1]) == pytest.approx(9.44, abs=0.8)
    from agrihil.sim.vehicle import ScriptedVehicle

    script = ScriptedVehicle(sim.world, sim.vehicle_cfg, sim.scenario)
    for t in (6.0, 10.0, 14.0):  # the drives kept the tractor on the leader's path
        assert np.hypot(*(sim.vehicle.pose(t).p[0, :2] - script.pose(t).p[0, :2])) < 0.5
    assert got["/traction/state"] and got["/steering/state"]
    frames = got["/camera/rgbd"]
    d = frames[-1].depth
    assert np.isfinite(d).mean() > 0.3
    # the cab's rear window is in the picture, where the truth's 3D window centre projects
    boxes = got["/truth/camera/leader"][-1]
    win = boxes.points[boxes.labels == 8]
    assert len(win) == 2 and boxes.intensities[0] > 5
    cam = sim.sources["camera"]
    c, R = cam.camera_pose(boxes.stamp_ns / 1e9)
    q = (sim.world.leader_window(boxes.stamp_ns / 1e9)[0] - c) @ R
    u = cam.intr.fx * q[0] / q[2] + cam.intr.cx
    v = cam.intr.fy * q[1] / q[2] + cam.intr.cy
    assert win[0, 0] <= u <= win[1, 0] and win[0, 1] <= v <= win[1, 1]
    assert win[0, 2] <= q[2] + 0.05 and q[2] - 0.05 <= win[1, 2]


@pytest.fixture(scope="module")
def fused_rice_paddy():
    """6 s of rice-paddy with fusion on: emulators → mem:// at the URLs' wire rates → drivers
    → fusion, with the simulator's truth checker. RTK fixed from the start: the default
    schedule's 5 s of single fixes before it only delayed the pose check."""
    from agrihil.fusion.components import fusion_components
    from agrihil.sim.stamps import StampCheck

    sc = load_scenario("rice-paddy")
    gnss = sc.sensors.gnss.model_copy(update={"schedule": [FixPhase(from_s=0.0, quality="rtk_fixed")]})
    sc = sc.model_copy(update={"sensors": sc.sensors.model_copy(update={"gnss": gnss})})
    cfg = load_vehicle(ROOT / "configs" / "rice_weeder.yaml")
    sim = build_simulation(sc, cfg, render_scale=0.03)
    proj = cfg.projection.model_copy(update={"origin_lat_deg": sc.field.origin_lat_deg,
                                             "origin_lon_deg": sc.field.origin_lon_deg})
    for c in fusion_components(cfg.model_copy(update={"projection": proj})):
        sim.rt.add(c)
    check = sim.rt.add(StampCheck(sim))
    sim.rt.run_for(6.0)
    sim.rt.stop()
    return check


def test_fusion_scan_stamps_on_simulated_data_match_the_truth(fused_rice_paddy):
    """Fusion's clock-synced scan stamps land on the true first-step times. The URG sends a
    scan when its 100 ms turn ends, not at the last reported step (725 of 1024): modelling
    the latter put 29 ms of the turn into every stamp (+31.5 ms with the 1.8 ms of USB wire
    time in the read's arrival)."""
    f = fused_rice_paddy.figures("front_lidar")
    print(f"\nfront_lidar: driver {f['stamp_error_mean_ms']:+.2f} ms, "
          f"fusion {f['synced_stamp_error_mean_ms']:+.2f} ms (p95 {f['synced_stamp_error_p95_ms']:.2f})")
    assert abs(f["stamp_error_mean_ms"]) < 2.0
    assert abs(f["synced_stamp_error_mean_ms"]) < 2.0
    assert f["synced_stamp_error_p95_ms"] < 2.0


def test_gnss_stamps_on_simulated_data_match_the_truth(fused_rice_paddy):
    """The receiver's epochs take ~21 ms on the 115 200 Bd wire; the driver stamps each at its
    first byte and fusion's UTC clock sync keeps that (no half tick: a time of fix is exact)."""
    f = fused_rice_paddy.figures("gnss")
    print(f"\ngnss: driver {f['stamp_error_mean_ms']:+.2f} ms, "
          f"fusion {f['synced_stamp_error_mean_ms']:+.2f} ms")
    assert abs(f["stamp_error_mean_ms"]) < 1.0 and f["stamp_error_p95_ms"] < 1.0
    assert abs(f["synced_stamp_error_mean_ms"]) < 1.0 and f["synced_stamp_error_p95_ms"] < 1.0


def test_fusion_pose_on_simulated_data_matches_the_truth(fused_rice_paddy):
    """The simulator's conventions (world plane = fusion's plane, true headings of the antenna
    baseline, lever arm, AHRS frame) agree with fusion's: its pose lands on the truth."""
    f = fused_rice_paddy.pose_figures(skip_s=2.0)  # RTK fixed from 0 s (the fixture)
    assert f["fusion_pose_count"] > 50
    assert f["fusion_pose_error_p95_m"] < 0.05  # RTK fixed: 1 cm noise
    assert f["fusion_yaw_error_p95_deg"] < 1.5


ROUGH_GROUND = """\
name: rough-ground
extends: rice-paddy
field:
  rows: null
  length_m: 40
  weeds: {density_per_m2: 0}
  terrain: {roughness_m: 0.04, roughness_wavelength_m: 1.6, water_depth_m: null, resolution_m: 0.05}
path: {speed_mps: 0.8, start_x_m: 2.0}
sensors: {gnss: {schedule: [{from_s: 0.0, quality: rtk_fixed}]}}
"""


def test_fused_lidar_cloud_lies_on_the_simulated_ground_while_rolling(tmp_path):
    """Issue 8 against the simulator: the rice weeder rolls over rough bare ground; the LiDAR
    cloud fusion builds (seed 001 eqs. 1–4, each step at its own pose) from the drivers'
    decoded scans, AHRS and GNSS lies on the world's ground truth within the sensor's noise."""
    from agrihil.fusion.components import fusion_components
    from agrihil.messages import rpy_from_quat

    (tmp_path / "rough.yaml").write_text(ROUGH_GROUND)
    sc = load_scenario(tmp_path / "rough.yaml")
    cfg = load_vehicle(ROOT / "configs" / "rice_weeder.yaml")
    cfg = cfg.model_copy(update={"devices": {k: v for k, v in cfg.devices.items() if k != "camera"}})
    sim = build_simulation(sc, cfg, render_scale=0.03)
    proj = cfg.projection.model_copy(update={"origin_lat_deg": sc.field.origin_lat_deg,
                                             "origin_lon_deg": sc.field.origin_lon_deg,
                                             "origin_alt_m": sc.field.origin_alt_m})
    for c in fusion_components(cfg.model_copy(update={"projection": proj})):
        sim.rt.add(c)
    clouds, rolls, poses, truth = [], [], [], {}
    sim.rt.bus.subscribe("/fusion/lidar_cloud", clouds.append)
    sim.rt.bus.subscribe("/fusion/pose", poses.append)
    sim.rt.bus.subscribe("/truth/pose", lambda p: (rolls.append(rpy_from_quat(p.orientation)[0]),
                                                   truth.__setitem__(p.stamp_ns, p.position[2])))
    sim.rt.run_for(9.0)
    sim.rt.stop()
    assert sim.rt.scheduler.error_count == 0
    roll_deg = np.degrees(np.ptp(rolls[100:]))
    cloud = clouds[-1]  # the last 3 s of scans, in the world plane
    p = cloud.points.astype(np.float64)
    dz = p[:, 2] - sim.world.ground_height(p[:, 0], p[:, 1])
    # the pose's own height error over the same window: RTK's vertical error is correlated
    # (Gauss–Markov, 2 s), so over 3 s it is a bias that every point of the cloud shares
    z_err = [q.position[2] - truth[q.stamp_ns] for q in poses
             if q.stamp_ns in truth and q.stamp_ns >= cloud.stamp_ns - 3_000_000_000]
    bias, pose_bias = float(dz.mean()), float(np.mean(z_err))
    spread_mm = 1000 * float(np.std(dz))
    rms_mm = 1000 * float(np.sqrt(np.mean(dz ** 2)))
    print(f"\nrough ground: roll range {roll_deg:.1f}°, {len(p)} points, cloud vs ground-truth "
          f"surface RMS {rms_mm:.1f} mm (bias {1000 * bias:+.1f} mm, of which the pose's height "
          f"error {1000 * pose_bias:+.1f} mm; spread {spread_mm:.1f} mm)")
    assert roll_deg > 4.0  # the vehicle really rolls (±2–5°) under the scans
    assert len(p) > 20 * 300
    assert abs(bias - pose_bias) < 0.010  # the cloud's offset is the GNSS height error, no more
    # URG-04LX noise 10 mm at ~1.5 m slant range seen 54.5° down (~8 mm vertical), AHRS roll
    # noise across a ±1 m swath, the ground mesh's interpolation
    assert spread_mm < 25.0
    assert rms_mm < 40.0
