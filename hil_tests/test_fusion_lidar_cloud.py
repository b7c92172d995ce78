"""LiDAR + AHRS + GNSS cloud (seed 001 eqs. 1–4): deskewed cloud vs a known uneven surface.

The data come from a small analytic generator: a known ground z = f(x, y); for every step of
every URG-04LX scan the true vehicle pose *at that step's time* (fusion_truth.Truth, rolling
±5°), the ray through the rice_weeder.yaml LiDAR mount, and its intersection with f.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from fusion_truth import Truth

from agrihil.config import load_vehicle
from agrihil.fusion.buffers import PoseBuffer
from agrihil.fusion.lidar_cloud import (
    LidarCloudBuilder,
    RollingCloud,
    origin_from_antenna,
    pauta_mask,
    seed001_mount_pose,
)
from agrihil.messages import LaserScan, Pose

# URG-04LX, SCIP steps 44..725 of 1024 per turn, 100 ms per turn
STEP = 2 * math.pi / 1024
FIRST, LAST = 44, 725
N_STEPS = LAST - FIRST + 1  # 682


def surface(x, y):
    """Uneven ground: ±4 cm swell plus ±1.5 cm ripple."""
    return 0.04 * np.sin(0.9 * x) * np.cos(0.7 * y) + 0.015 * np.sin(3.1 * x + 2.3 * y)


def _intersect(o: np.ndarray, d: np.ndarray) -> np.ndarray:
    """Ray lengths to z = surface(x, y) by Newton from the flat-ground guess; NaN if none."""
    down = d[:, 2] < -0.05
    s = np.where(down, -o[:, 2] / np.where(down, d[:, 2], -1.0), np.nan)
    for _ in range(8):
        p = o + s[:, None] * d
        g = p[:, 2] - surface(p[:, 0], p[:, 1])
        h = 1e-4
        p2 = o + (s + h)[:, None] * d
        g2 = p2[:, 2] - surface(p2[:, 0], p2[:, 1])
        s = s - g / ((g2 - g) / h)
    return s


def make_scans(truth: Truth, mount: Pose, t0: float, n_scans: int, seed: int = 4,
               ghost_fraction: float = 0.0, noisy: bool = True):
    """LaserScans plus the range noise actually added and each ray's vertical direction."""
    rng = np.random.default_rng(seed)
    rm, tm = mount.rotation(), np.array([mount.x, mount.y, mount.z])
    theta = (np.arange(FIRST, LAST + 1) - 384) * STEP
    beam_l = np.column_stack([np.cos(theta), np.sin(theta), np.zeros(N_STEPS)])
    scans, noises, dzs = [], [], []
    for k in range(n_scans):
        t_scan = t0 + 0.1 * k
        t_steps = t_scan + np.arange(N_STEPS) * (0.1 / 1024)
        o = np.empty((N_STEPS, 3))
        d = np.empty((N_STEPS, 3))
        for i, t in enumerate(t_steps):  # the true pose at each step's own time
            p = truth.pose(float(t))
            r = p.rotation()
            o[i] = r @ tm + (p.x, p.y, p.z)
            d[i] = r @ rm @ beam_l[i]
        s = _intersect(o, d)
        noise = rng.normal(0, 1, N_STEPS) * np.maximum(0.01, 0.01 * np.nan_to_num(s, nan=1.0))
        noise *= noisy  # URG-04LX: ±10 mm to 1 m, 1 % of range beyond
        rho = s + noise
        if ghost_fraction:
            ghosts = rng.random(N_STEPS) < ghost_fraction
            rho = np.where(ghosts, rho + rng.uniform(0.3, 1.0, N_STEPS), rho)
        rho[(rho > 4.0) | ~np.isfinite(rho)] = np.nan
        stamp = int(round(t_scan * 1e9))
        scans.append(LaserScan(stamp, stamp + 100_000_000, "front_lidar", theta[0], STEP,
                               0.1 / 1024, 0.1, 0.02, 4.0, rho.astype(np.float32)))
        noises.append(noise)
        dzs.append(d[:, 2])
    return scans, np.concatenate(noises), np.concatenate(dzs)


def truth_pose_buffer(truth: Truth, t0: float, t1: float, rate_hz: float = 100.0) -> PoseBuffer:
    pb = PoseBuffer(max_age_s=60.0)
    for t in np.arange(t0, t1, 1 / rate_hz):
        pb.add_pose(int(round(t * 1e9)), truth.pose(float(t)))
    return pb


def surface_rms(cloud) -> float:
    p = cloud.points.astype(np.float64)
    return float(np.sqrt(np.mean((p[:, 2] - surface(p[:, 0], p[:, 1])) ** 2)))


@pytest.fixture(scope="module", params=["rice_weeder.yaml", "seed001_alpha"])
def rig(request, configs_dir):
    if request.param == "seed001_alpha":  # the seed's own geometry: beam 54.5° below horizontal
        mount = seed001_mount_pose(54.5, 1.744, 0.45, 0.0, 1.22)
    else:
        vehicle = load_vehicle(configs_dir / request.param)
        mount = vehicle.devices["front_lidar"].mount.pose()
    truth = Truth(speed=1.0, roll_amp_deg=5.0, roll_period_s=1.6)
    t0, n = 2.0, 30  # 3 s of scans through a full roll cycle and a half
    scans, noise, dz = make_scans(truth, mount, t0, n)
    poses = truth_pose_buffer(truth, t0 - 0.5, t0 + 0.1 * n + 0.5)
    return mount, truth, scans, noise, dz, poses


def test_deskewed_cloud_matches_surface_within_sensor_noise(rig):
    mount, truth, scans, noise, dz, poses = rig
    ok = np.isfinite(dz) & (dz < -0.05)
    expected = float(np.sqrt(np.mean((noise[ok] * dz[ok]) ** 2)))  # range noise, vertical part
    b = LidarCloudBuilder(mount, pauta=False)
    roll = RollingCloud(window_s=10.0)
    for s in scans:
        roll.add(b.to_world(s, poses))
    cloud = roll.cloud()
    rms = surface_rms(cloud)
    naive = LidarCloudBuilder(mount, pauta=False, deskew=False)
    rms_naive = surface_rms(_concat([naive.to_world(s, poses) for s in scans]))
    mid = LidarCloudBuilder(mount, pauta=False, deskew=False, scan_instant="mid")
    rms_mid = surface_rms(_concat([mid.to_world(s, poses) for s in scans]))
    print(f"\nsurface RMS: deskewed {rms * 1000:.1f} mm (sensor noise, vertical: "
          f"{expected * 1000:.1f} mm); whole scan at its stamp {rms_naive * 1000:.1f} mm; "
          f"at mid-scan {rms_mid * 1000:.1f} mm; {len(cloud.points)} points")
    assert len(cloud.points) > 0.8 * 30 * 250
    assert b.stats.no_pose == 0
    assert rms < 1.1 * expected + 0.001  # within the sensor's noise
    assert rms_naive > 1.4 * rms  # without per-step timing: visibly worse
    assert rms_mid > 1.05 * rms  # even the best single instant is worse


def test_deskew_error_without_sensor_noise(rig):
    """The same scans with perfect ranges isolate what per-step timing buys."""
    mount, truth, _, _, _, poses = rig
    scans, _, _ = make_scans(truth, mount, 2.0, 30, noisy=False)
    res = {}
    for name, b in (("deskew", LidarCloudBuilder(mount, pauta=False)),
                    ("stamp", LidarCloudBuilder(mount, pauta=False, deskew=False)),
                    ("mid", LidarCloudBuilder(mount, pauta=False, deskew=False,
                                              scan_instant="mid"))):
        res[name] = surface_rms(_concat([b.to_world(s, poses) for s in scans]))
    print(f"\nnoise-free surface RMS: deskewed {res['deskew'] * 1000:.2f} mm, whole scan at "
          f"stamp {res['stamp'] * 1000:.1f} mm, at mid-scan {res['mid'] * 1000:.1f} mm")
    assert res["deskew"] < 0.001  # only the 100 Hz pose interpolation error is left
    assert res["stamp"] > 10 * res["deskew"] and res["stamp"] > 0.01
    assert res["mid"] > 3 * res["deskew"]


def _concat(clouds):
    r = RollingCloud(window_s=1e6)
    for c in clouds:
        r.add(c)
    return r.cloud()


def test_pauta_removes_ghost_points(rig, configs_dir):
    mount, truth, _, _, _, poses = rig
    scans, noise, dz = make_scans(truth, mount, 2.0, 10, seed=9, ghost_fraction=0.03)
    with_p = LidarCloudBuilder(mount, pauta=True)
    without = LidarCloudBuilder(mount, pauta=False)
    rms_p = surface_rms(_concat([with_p.to_world(s, poses) for s in scans]))
    rms_n = surface_rms(_concat([without.to_world(s, poses) for s in scans]))
    print(f"\nghosts 3 %: RMS with Pauta {rms_p * 1000:.1f} mm, without {rms_n * 1000:.1f} mm, "
          f"rejected {with_p.stats.pauta_rejected} of {with_p.stats.points_in}")
    assert rms_n > 3 * rms_p
    assert rms_p < 0.02
    assert with_p.stats.pauta_rejected < 0.08 * with_p.stats.points_in  # not eating the ground


def test_pauta_mask_on_a_clean_line_keeps_almost_all():
    r = np.linspace(1.5, 2.0, 600) + np.random.default_rng(0).normal(0, 0.01, 600)
    assert np.mean(pauta_mask(r)) > 0.98


def test_seed001_geometry_reproduces_its_threshold():
    # seed 001 §3: H_l = 1220 mm, α = 54.5°, θ ∈ [−10°, 12°], row spacing 300 mm, w_l = 0.75,
    # 0.36° per step → T_lidar ∈ [23.54, 23.65] (eq. 9). Measure the step spacing on flat
    # ground through our eq. 1 and check we get the seed's numbers: this pins down that α
    # puts the beam 54.5° below the horizontal.
    mount = seed001_mount_pose(54.5, 0.0, 0.0, 0.0, 1.22)
    assert math.degrees(mount.pitch) == pytest.approx(54.5)
    b = LidarCloudBuilder(mount, pauta=False)
    for theta_deg, expected in ((12.0, 23.54), (-10.0, 23.65)):
        th = math.radians(theta_deg)
        # lateral reach of a ray at θ on flat ground, and steps of 0.36° to get there
        d = mount.rotation() @ np.array([math.cos(th), math.sin(th), 0.0])
        s = -mount.z / d[2]
        lateral = abs(s * d[1])
        spacing = lateral / (abs(theta_deg) / 0.36)
        t_lidar = 300 * 0.75 / (spacing * 1000)
        assert t_lidar == pytest.approx(expected, abs=0.01)
    assert b.stats.scans == 0
    # φ is applied after α, about the vehicle's X_V (seed's Rx(φ)·Ry(α) order)
    m2 = seed001_mount_pose(54.5, 1.744, 0.45, 0.0, 1.22)
    rx = Pose(0, 0, 0, math.radians(1.744), 0, 0).rotation()
    ry = Pose(0, 0, 0, 0, math.radians(54.5), 0).rotation()
    assert np.allclose(m2.rotation(), rx @ ry)


def test_eq3_lever_arm_round_trip():
    p = Pose(3.0, 4.0, 0.1, math.radians(5), math.radians(-2), 1.0)
    lever = np.array([0.0, 0.0, 1.5])
    antenna = p.rotation() @ lever + (p.x, p.y, p.z)
    assert np.allclose(origin_from_antenna(antenna, p.rotation(), lever), (p.x, p.y, p.z))


def test_real_urg04lx_scan_through_eq1_and_pauta(realdata):
    """A real URG-04LX-UG01 GD reply (682 steps, indoor): error codes are no points, Pauta
    takes out only range outliers (here a 15 cm one-step spike and two jump-edge steps), and
    eq. 1 puts the rest where the mount says."""
    import json

    d = json.loads((realdata / "hokuyo_scip2" / "urg04lx_ug01_GD0044072501.decoded.json").read_text())
    s = d["sensor"]
    r = np.asarray(d["ranges_mm"], float) / 1000.0
    r[r < s["DMIN"] / 1000.0] = np.nan  # values < 20 are URG-04LX error codes
    step = 2 * math.pi / s["ARES"]
    scan = LaserScan(0, 0, "front_lidar", (d["first_step"] - s["AFRT"]) * step, step,
                     60.0 / s["SCAN"] / s["ARES"], 60.0 / s["SCAN"], s["DMIN"] / 1000.0,
                     s["DMAX"] / 1000.0, r.astype(np.float32))
    assert len(scan.ranges) == 682
    b = LidarCloudBuilder(Pose(0.45, 0.0, 1.22), pauta=True)  # level mount: scan plane at 1.22 m
    pts, idx = b.to_base(scan)
    valid = np.isfinite(r)
    assert b.stats.points_in == int(valid.sum()) == 597
    rejected = sorted(set(np.nonzero(valid)[0]) - set(idx.tolist()))
    print(f"\nreal scan: {valid.sum()} valid steps, Pauta rejected {len(rejected)}: "
          f"{[round(float(r[i]), 3) for i in rejected]} m")
    assert 0 < len(rejected) <= 0.01 * valid.sum()
    vr = r[valid]
    pos = {int(i): k for k, i in enumerate(np.nonzero(valid)[0])}
    for i in rejected:  # a one-step spike or the first step after a jump edge (mixed pixel):
        k = pos[i]  # each sits > 2 cm off the median of its five neighbours
        assert abs(vr[k] - np.median(vr[max(0, k - 2):k + 3])) > 0.02
    assert np.allclose(pts[:, 2], 1.22)
    assert np.allclose(np.hypot(pts[:, 0] - 0.45, pts[:, 1]), r[idx], atol=1e-6)
