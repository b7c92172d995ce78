"""Simulated camera: the simulator's hook and every camera's emulator (lockstep)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from agrihil.clock import NS_PER_MS, NS_PER_S
from agrihil.config import ConfigError, Device
from agrihil.drivers.camera.sim_camera import GroundPlaneSource, SimulatedCamera
from agrihil.drivers.registry import build_emulator
from agrihil.drivers.sources import SequenceSource
from agrihil.fusion.depth_cloud import depth_to_base
from agrihil.messages import CameraIntrinsics, RgbdFrame, message_digest
from agrihil.runtime import Runtime

INTR = CameraIntrinsics(64, 40, 40.0, 40.0, 31.5, 19.5)


class Recorder:
    def __init__(self):
        self.asked, self.given = [], 0

    def sample(self, t_ns):
        self.asked.append(t_ns)
        self.given += 1
        d = np.full((40, 64), 1.5, np.float32)
        d[0, :4] = 30.0
        return RgbdFrame(0, 0, "", np.zeros((40, 64, 3), np.uint8), d, INTR)


def _run(device, source, seconds=1.0, seed=0):
    got = []
    with Runtime("lockstep", seed=seed, strict=True) as rt:
        cam = SimulatedCamera("camera", device, source)
        rt.add(cam)
        rt.bus.subscribe("/camera/rgbd", lambda f: got.append((rt.clock.now_ns(), f)))
        rt.run_for(seconds)
    return cam, got


def test_asks_the_source_at_the_frame_rate_and_stamps_like_a_driver():
    dev = Device(driver="sim_camera", url="sim://", mount={"z_m": 0.95, "pitch_deg": 30},
                 options={"fps": 20, "latency_ms": 35, "device_clock_offset_s": 100.0,
                          "device_clock_drift_ppm": 50, "max_depth_m": 20})
    src = Recorder()
    cam, got = _run(dev, src, 1.0)
    period = NS_PER_S // 20
    assert src.asked == [k * period for k in range(1, 21)]
    assert len(got) == 19  # the 20th frame (t = 1.0 s) arrives 35 ms after the run ends
    for k, (pub_ns, f) in enumerate(got, start=1):
        assert f.stamp_ns == k * period
        assert f.recv_ns == f.stamp_ns + 35 * NS_PER_MS == pub_ns  # published when it arrives
        assert f.device_time == round(100 * NS_PER_S + f.stamp_ns * (1 + 50e-6))
        assert f.frame_id == "camera_optical_frame" and f.sequence == k - 1
        assert f.mount.z == 0.95 and f.mount.pitch == pytest.approx(math.radians(30))
    assert np.isnan(got[0][1].depth[0, 0]) and got[0][1].depth[5, 5] == 1.5  # 30 m > max range
    assert cam.counts["frames"] == 19


def test_missing_and_bad_samples_are_counted_not_fatal():
    good = RgbdFrame(0, 0, "", np.zeros((40, 64, 3), np.uint8), np.ones((40, 64), np.float32), INTR)
    wrong = RgbdFrame(0, 0, "", np.zeros((10, 10, 3), np.uint8), np.ones((40, 64), np.float32), INTR)
    frames = iter([good, None, wrong, "nonsense", good])

    class Src:
        def sample(self, t):
            return next(frames, None)

    dev = Device(driver="sim_camera", url="sim://", options={"fps": 10})
    got = []
    with Runtime("lockstep") as rt:
        cam = SimulatedCamera("camera", dev, Src())
        rt.add(cam)
        rt.bus.subscribe("/camera/rgbd", got.append)
        diags = []
        rt.bus.subscribe("/diagnostics", diags.append)
        rt.run_for(0.75)
    assert len(got) == 2
    assert cam.counts["bad_frames"] == 2 and cam.counts["no_sample"] >= 1
    text = " | ".join(d.message for d in diags)
    assert "rgb: 10x10 is not aligned with depth 64x40" in text and "expected RgbdFrame" in text


def test_lockstep_runs_repeat_exactly_with_jitter_and_drops():
    dev = Device(driver="sim_camera", url="sim://",
                 options={"fps": 30, "latency_ms": 30, "jitter_ms": 4, "drop_pct": 10})
    a = _run(dev, Recorder(), 2.0, seed=7)[1]
    b = _run(dev, Recorder(), 2.0, seed=7)[1]
    c = _run(dev, Recorder(), 2.0, seed=8)[1]
    assert [message_digest(f) for _, f in a] == [message_digest(f) for _, f in b]
    assert [f.recv_ns for _, f in a] != [f.recv_ns for _, f in c]
    lat = np.array([f.recv_ns - f.stamp_ns for _, f in a]) / NS_PER_MS
    assert 25 < lat.mean() < 35 and lat.std() > 1
    assert 40 < len(a) < 60  # ~10 % of 60 frames dropped


def test_is_the_emulator_of_a_depthai_device_and_ignores_device_only_options():
    dev = Device(driver="depthai", url="depthai://", emulate=True,
                 options={"rgb_resolution": [1280, 720], "fps": 15, "depth_preset": "DEFAULT",
                          "subpixel": True, "max_depth_m": 20.0})
    cam = build_emulator("camera", dev, SequenceSource([]))
    assert isinstance(cam, SimulatedCamera) and cam.opts.fps == 15
    with pytest.raises(ConfigError):  # a sim_camera device itself is strict
        SimulatedCamera("camera", Device(driver="sim_camera", url="sim://",
                                         options={"fsp": 15}), SequenceSource([]))


def test_ground_plane_source_is_flat_ground_in_base_link():
    dev = Device(driver="sim_camera", url="sim://", mount={"z_m": 0.95, "pitch_deg": 30},
                 options={"fps": 10})
    src = GroundPlaneSource(CameraIntrinsics(320, 200, 200, 200, 159.5, 99.5), dev.mount.pose())
    _, got = _run(dev, src, 0.2)
    f = got[0][1]
    pts, _ = depth_to_base(f.depth, f.intrinsics, f.mount)
    assert len(pts) == 320 * 200  # 30° down with a 53° vertical view: no sky
    assert np.abs(pts[:, 2]).max() < 1e-4


def test_every_camera_driver_type_resolves_and_a_lone_sim_camera_sees_ground():
    from agrihil.drivers.registry import build_driver
    from agrihil.drivers.camera.depthai_camera import DepthaiCamera
    from agrihil.drivers.camera.realsense_camera import RealsenseCamera
    from agrihil.drivers.camera.recorded_camera import RecordedCamera

    kinds = {"depthai": ("depthai://", DepthaiCamera), "realsense": ("realsense://", RealsenseCamera),
             "recorded_camera": ("file:///data/run.mcap", RecordedCamera),
             "sim_camera": ("sim://", SimulatedCamera)}
    for kind, (url, cls) in kinds.items():
        assert type(build_driver("camera", Device(driver=kind, url=url))) is cls
    dev = Device(driver="sim_camera", url="sim://", mount={"z_m": 1.2, "pitch_deg": 40},
                 options={"fps": 10, "resolution": [160, 100], "hfov_deg": 70})
    got = []
    with Runtime("lockstep") as rt:
        rt.add(build_driver("camera", dev))
        rt.bus.subscribe("/camera/rgbd", got.append)
        rt.run_for(0.5)
    assert len(got) == 5 and got[0].rgb.shape == (100, 160, 3)
    assert got[0].intrinsics.fx == pytest.approx(80 / math.tan(math.radians(35)))
    pts, _ = depth_to_base(got[0].depth, got[0].intrinsics, got[0].mount)
    assert np.abs(pts[:, 2]).max() < 1e-4


def test_a_leader_scenarios_occluder_hides_the_leader_from_the_simulated_camera(tmp_path):
    """``leader.occluder``: a box on the leader's path, drawn only in its time window."""
    from closed_loop_fixtures import ROOT, scenario_file

    from agrihil.config import load_vehicle
    from agrihil.sim.run import build_simulation
    from agrihil.sim.scenario import load_scenario

    sc = load_scenario(scenario_file(tmp_path, "leader-straight", leader={
        "wait_s": 600.0, "occluder": {"at_m": 6.0, "from_s": 1.0, "until_s": 2.0}}))
    sim = build_simulation(sc, load_vehicle(ROOT / "configs" / "follower_tractor.yaml"),
                           render_scale=0.1, truth=False)
    cam = sim.sources["camera"]
    seen: list[int] = []
    cam.truth = lambda topic, m: seen.append(int(m.intensities.max()) if
                                             topic.endswith("/leader") and len(m.intensities)
                                             else 0) if topic.endswith("/leader") else None
    depth = []
    for t in (0.5, 1.5, 2.5):
        f = cam.sample(int(t * 1e9))
        h, w = f.depth.shape
        depth.append(float(np.nanmedian(f.depth[h // 3:h // 2, w // 3:2 * w // 3])))
    assert seen[0] > 0 and seen[2] == seen[0]  # the leader in view before and after
    assert seen[1] == 0  # hidden while the box stands between
    # the camera (2.9 m ahead of the rear axle) sees the box's face 2.6 m away, not the leader
    assert depth[1] < 3.5 < 6.0 < depth[0]
