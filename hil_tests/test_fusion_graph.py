"""Fusion components on the lockstep bus: end-to-end cloud from synced sensors, deterministic.

A small sensor component plays the rice weeder's devices from the analytic truth: AHRS at
100 Hz (SampleTimeFine drifting 80 ppm), dual-antenna RTK at 10 Hz (GPS time, ~60 ms late),
wheel odometry at 50 Hz, and the URG-04LX at 10 Hz (24-bit ms counter) looking at a known
uneven surface. Drivers stamp on arrival; fusion must correct the stamps, estimate the pose
and build the cloud.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from fusion_truth import Truth
from test_fusion_lidar_cloud import FIRST, LAST, N_STEPS, STEP, _intersect, surface

from agrihil.config import Projection, load_vehicle
from agrihil.fusion.components import LIDAR_CLOUD_TOPIC, POSE_TOPIC, fusion_components
from agrihil.geodesy import LocalProjection
from agrihil.messages import (
    FixQuality,
    GnssFix,
    GnssHeading,
    ImuSample,
    LaserScan,
    Odometry,
    message_digest,
    quat_from_rpy,
    rpy_from_quat,
)
from agrihil.runtime import DIAGNOSTICS_TOPIC, Component, Runtime

ORIGIN = (23.16, 113.35)
SECONDS = 7.0
SCANS_FROM, SCANS_TO = 3.0, 6.0


class RiceWeederSensors(Component):
    def __init__(self, vehicle, truth: Truth) -> None:
        super().__init__("sensors")
        self.v = vehicle
        self.truth = truth
        self.proj = LocalProjection(vehicle.projection)

    def on_start(self) -> None:
        self.rng = self.runtime.rng(self.name)
        sch = self.runtime.scheduler
        for k in range(int(SECONDS * 100)):
            t = k * 0.01
            sch.call_at(self._late(t, 0.004), self.imu, t, owner=self.name)
        for k in range(int(SECONDS * 50)):
            t = k * 0.02 + 0.001
            sch.call_at(self._late(t, 0.002), self.odom, t, owner=self.name)
        for k in range(int(SECONDS * 10)):
            t = k * 0.1
            sch.call_at(self._late(t, 0.06), self.gnss, t, owner=self.name)
        for k in range(int((SCANS_TO - SCANS_FROM) * 10)):
            t = SCANS_FROM + 0.1 * k
            # a SCIP scanner sends the scan when its whole turn is swept (100 ms after step 0,
            # 95.7 ms after the first reported step 44), and it takes ~10 ms on the wire
            sch.call_at(self._late(t, 0.1 - FIRST * 0.1 / 1024 + 0.010), self.scan, t,
                        owner=self.name)

    def _late(self, t: float, base: float) -> int:
        return int(round((t + base + self.rng.exponential(0.002)) * 1e9))

    def imu(self, t: float) -> None:
        tr = self.truth
        w = tr.body_rates(t) + self.rng.normal(0, math.radians(0.05), 3)
        w[2] += math.radians(0.2)
        q = quat_from_rpy(float(tr.roll(t)), float(tr.pitch(t)), 0.5)
        dev = int(t * (1 + 80e-6) * 1e4) + 123_456
        now = self.now_ns()
        self.publish("/ahrs/imu", ImuSample(now, now, "ahrs", orientation=q,
                                            angular_velocity=tuple(w), device_time=dev))

    def odom(self, t: float) -> None:
        now = self.now_ns()
        self.publish("/odom", Odometry(now, 0, 0, 0, self.truth.v * 1.02 + self.rng.normal(0, 0.01),
                                       float(self.truth.yaw_rate(t))))

    def gnss(self, t: float) -> None:
        p = self.truth.pose(t)
        lever = np.array([0.0, 0.0, 1.5])
        ant = np.array([p.x, p.y, p.z]) + p.rotation() @ lever
        ant += self.rng.normal(0, [0.008, 0.008, 0.012])
        lat, lon, h = self.proj.to_geodetic(*ant)
        now = self.now_ns()
        gps_ns = int(round(t * 1e9)) + 1_400_000_000 * 10**9
        self.publish("/gnss/fix", GnssFix(now, now, "gnss", lat, lon, h, FixQuality.RTK_FIXED, 18,
                                          device_time=gps_ns))
        # receivers report the true (not grid) yaw of the main → secondary antenna baseline,
        # which on the rice weeder points to the right: base_link yaw − 90°
        baseline_yaw = p.yaw + self.proj.convergence_rad(lat, lon) + math.atan2(-0.8, 0.0)
        self.publish("/gnss/heading", GnssHeading(now, now, "gnss", baseline_yaw + self.rng.normal(
            0, math.radians(0.1)), device_time=gps_ns))

    def scan(self, t: float) -> None:
        m = self.v.devices["front_lidar"].mount.pose()
        rm, tm = m.rotation(), np.array([m.x, m.y, m.z])
        theta = (np.arange(FIRST, LAST + 1) - 384) * STEP
        beam = np.column_stack([np.cos(theta), np.sin(theta), np.zeros(N_STEPS)])
        o, d = np.empty((N_STEPS, 3)), np.empty((N_STEPS, 3))
        for i in range(N_STEPS):
            p = self.truth.pose(t + i * 0.1 / 1024)
            r = p.rotation()
            o[i] = r @ tm + (p.x, p.y, p.z)
            d[i] = r @ rm @ beam[i]
        s = _intersect(o, d)
        rho = s + self.rng.normal(0, 0.01, N_STEPS)
        rho[(rho > 4.0) | ~np.isfinite(rho)] = np.nan
        now = self.now_ns()
        # SCIP stamps the start of the sweep (step 0); the first reported step is 44 later
        t_step0 = t - FIRST * 0.1 / 1024
        dev = (int(t_step0 * (1 - 50e-6) * 1000) + (1 << 24) - 4500) % (1 << 24)  # wraps at 4.5 s
        self.publish("/front_lidar/scan", LaserScan(now, now, "front_lidar", theta[0], STEP,
                                                    0.1 / 1024, 0.1, 0.02, 4.0,
                                                    rho.astype(np.float32), device_time=dev))


def _vehicle(configs_dir):
    v = load_vehicle(configs_dir / "rice_weeder.yaml")
    proj = Projection(kind="gauss_kruger", central_meridian_deg=117.0,
                      origin_lat_deg=ORIGIN[0], origin_lon_deg=ORIGIN[1])
    # the camera has its own test; this graph is the LiDAR/AHRS/GNSS path
    devices = {k: d for k, d in v.devices.items() if k != "camera"}
    return v.model_copy(update={"projection": proj, "devices": devices})


def run_graph(configs_dir, seed: int = 3):
    vehicle = _vehicle(configs_dir)
    rt = Runtime("lockstep", seed=seed, strict=True)
    out: list[tuple[int, str, str]] = []
    last: dict[str, object] = {}
    diags: dict[str, object] = {}
    scan_err: list[float] = []

    def watch(topic, m):
        if topic.startswith("/fusion/sync"):
            if topic.endswith("/scan"):  # true first-step times are SCANS_FROM + 0.1·k
                k = round((m.stamp_ns / 1e9 - SCANS_FROM) / 0.1)
                scan_err.append(abs(m.stamp_ns - (SCANS_FROM + 0.1 * k) * 1e9) / 1e6)
            return
        out.append((rt.clock.now_ns(), topic, message_digest(m)))
        last[topic] = m
        if topic == DIAGNOSTICS_TOPIC:
            diags[m.name] = m

    rt.bus.subscribe_pattern("*", watch)
    rt.add(RiceWeederSensors(vehicle, Truth(speed=1.0)))
    comps = fusion_components(vehicle, min_latency_ms={"front_lidar": 10.0, "gnss": 60.0,
                                                       "ahrs": 4.0})
    for c in comps:
        rt.add(c)
    rt.run_for(SECONDS + 0.5)
    rt.stop()
    last["scan_stamp_error_ms"] = scan_err
    return out, last, diags, comps


@pytest.fixture(scope="module")
def graph(configs_dir):
    return run_graph(configs_dir)


def test_graph_builds_cloud_from_synced_sensors(graph):
    out, last, diags, comps = graph
    cloud = last[LIDAR_CLOUD_TOPIC]
    p = cloud.points.astype(np.float64)
    rms = float(np.sqrt(np.mean((p[:, 2] - surface(p[:, 0], p[:, 1])) ** 2)))
    print(f"\nend-to-end (clock sync → EKF pose → deskewed cloud): {len(p)} points, "
          f"surface RMS {rms * 1000:.1f} mm")
    assert len(p) > 25 * 300  # 3 s rolling window of scans
    assert rms < 0.010  # range noise 10 mm × sin(54.5°) ≈ 8 mm vertical, + EKF error
    pose = last[POSE_TOPIC]
    assert not pose.degraded
    err = last["scan_stamp_error_ms"]
    print(f"scan stamp error after clock sync: max {max(err[10:]):.2f} ms (driver-style arrival "
          "stamp would be 76 ms late)")
    assert max(err[10:]) < 2.0
    lc = next(c for c in comps if c.name == "lidar_cloud")
    assert lc.dropped_no_pose == 0 and lc.builder.stats.no_pose == 0
    ahrs_clock = diags["ahrs/imu clock"]
    assert float(ahrs_clock.value("drift_ppm")) == pytest.approx(80, abs=40)  # 80 ppm fast
    lidar_clock = diags["front_lidar/scan clock"]
    assert int(lidar_clock.value("wraps")) == 1
    assert diags["pose"].level == 0
    _, _, yaw = rpy_from_quat(pose.orientation)
    true_yaw = float(Truth(speed=1.0).yaw(pose.stamp_ns / 1e9))
    assert abs(math.degrees(yaw - true_yaw)) < 0.3  # baseline offset and convergence undone


def test_lockstep_fusion_is_deterministic(graph, configs_dir):
    first = graph[0]
    second = run_graph(configs_dir)[0]
    assert len(first) > 500
    assert first == second


@pytest.mark.parametrize("name", ["rice_weeder.yaml", "strawberry_robot.yaml", "follower_tractor.yaml"])
def test_factory_builds_for_every_example_vehicle(configs_dir, name):
    vehicle = load_vehicle(configs_dir / name)
    comps = fusion_components(vehicle)
    assert comps[0].name == "clock_sync"
    rt = Runtime("lockstep", strict=True)
    for c in comps:
        rt.add(c)
    rt.run_for(2.0)  # no sensors: nothing to do, nothing breaks
    rt.stop()
    assert rt.scheduler.error_count == 0
