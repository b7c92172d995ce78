"""Fusion's pose on the simulated rice paddy, through the emulators and drivers: no jumps,
no negative variance, the untrusted start flagged, the error against the truth reported."""

from __future__ import annotations

import numpy as np
import pytest

from agrihil.commands.sim_cmd import _vehicle_path
from agrihil.config import load_vehicle
from agrihil.fusion.components import fusion_components
from agrihil.sim.run import build_simulation
from agrihil.sim.scenario import load_scenario

pytestmark = pytest.mark.slow  # ~10 s of CPU: 8 s of field time through every driver


def paddy_poses(duration_s: float = 8.0, speed_mps: float = 1.0, predicted: list | None = None):
    """/fusion/pose of a lockstep run of rice-paddy (LiDAR, AHRS, dual-antenna GNSS) at
    ``speed_mps``, with the simulator's true base_link position at each pose's stamp;
    ``predicted`` collects (published at ns, /fusion/pose/predicted, true xy) as well."""
    sc = load_scenario("rice-paddy")
    sc = sc.model_copy(update={"path": sc.path.model_copy(update={"speed_mps": speed_mps})})
    cfg = load_vehicle(_vehicle_path(sc.vehicle))
    keep = {n: d for n, d in cfg.devices.items() if n in ("front_lidar", "ahrs", "gnss")}
    cfg = cfg.model_copy(update={"devices": keep, "drive": None})
    sim = build_simulation(sc, cfg, motion="script", truth=False)
    proj = cfg.projection.model_copy(update={"origin_lat_deg": sc.field.origin_lat_deg,
                                             "origin_lon_deg": sc.field.origin_lon_deg})
    for c in fusion_components(cfg.model_copy(update={"projection": proj})):
        sim.rt.add(c)
    poses: list = []
    sim.rt.bus.subscribe("/fusion/pose", poses.append)
    if predicted is not None:
        sim.rt.bus.subscribe("/fusion/pose/predicted", lambda p: predicted.append(
            (sim.rt.clock.now_ns(), p, sim.vehicle.pose(p.stamp_ns / 1e9).p[0, :2])))
    sim.rt.run_until(int(duration_s * 1e9))
    sim.rt.stop()
    truth = np.array([sim.vehicle.pose(p.stamp_ns / 1e9).p[0, :2] for p in poses])
    return poses, truth


@pytest.fixture(scope="module")
def paddy_run():
    predicted: list = []
    poses, truth = paddy_poses(predicted=predicted)
    return poses, truth, predicted


@pytest.fixture(scope="module")
def paddy(paddy_run):
    return paddy_run[:2]


def test_paddy_pose_has_no_jumps_and_no_negative_variance(paddy):
    poses, truth = paddy
    assert len(poses) > 200
    diag = np.array([[p.covariance[i * 7] for i in range(6)] for p in poses])
    assert diag.min() >= 0.0, f"negative variance {diag.min():.3g}"
    trusted = [i for i, p in enumerate(poses) if not p.degraded]
    assert len(trusted) > 0.5 * len(poses)
    xy = np.array([poses[i].position[:2] for i in trusted])
    steps = np.hypot(*np.diff(xy, axis=0).T)
    assert steps.max() < 0.5, f"trusted pose stepped {steps.max():.2f} m"
    err = np.hypot(*(xy - truth[trusted]).T)
    print(f"\nhorizontal error vs /truth/pose (trusted poses): median {np.median(err):.3f} m, "
          f"p95 {np.percentile(err, 95):.3f} m, max {err.max():.3f} m")
    assert err.max() < 0.5


def test_paddy_pose_before_a_good_fix_is_flagged_or_absent(paddy):
    """The schedule gives single fixes (metres off) for 2 s: no confident pose from them."""
    poses, truth = paddy
    early = [p for p in poses if p.stamp_ns < 2_000_000_000]
    assert all(p.degraded for p in early)
    err = np.hypot(*(np.array([p.position[:2] for p in poses]) - truth).T)
    confident_and_wrong = [p.stamp_ns / 1e9 for p, e in zip(poses, err) if e > 1.0 and not p.degraded]
    assert not confident_and_wrong


def test_the_predicted_pose_is_current_and_as_good_as_the_reordered_one(paddy_run):
    """/fusion/pose lags real time by the reorder queue (150 ms); /fusion/pose/predicted is
    the filter run ahead on the queued IMU and odometry: at most one AHRS period plus its
    publish period old when it is published, and about as close to the truth: it has the
    fixes of 150 ms ago and dead-reckons since (here 0.237 vs 0.215 m p95, while fixes still
    pull the filter in)."""
    poses, truth, predicted = paddy_run
    lag = np.array([(t - p.stamp_ns) / 1e6 for t, p, _ in predicted if not p.degraded])
    assert len(lag) > 200
    assert np.percentile(lag, 99) <= 30.0, f"predicted pose p99 {np.percentile(lag, 99):.0f} ms old"
    # both once converged: the fork is trusted a queue's length (150 ms) before the filter
    settled = 4_000_000_000
    err_pred = np.array([np.hypot(*(np.asarray(p.position[:2]) - xy))
                         for _, p, xy in predicted if p.stamp_ns >= settled])
    late = [i for i, p in enumerate(poses) if p.stamp_ns >= settled]
    err = np.hypot(*(np.array([poses[i].position[:2] for i in late]) - truth[late]).T)
    print(f"\npredicted pose: age p50 {np.median(lag):.1f} ms, p99 {np.percentile(lag, 99):.1f} ms; "
          f"error p95 {np.percentile(err_pred, 95):.3f} m (reordered {np.percentile(err, 95):.3f} m)")
    assert np.percentile(err_pred, 95) <= np.percentile(err, 95) + 0.03
    assert all(p.source.endswith("predicted") for _, p, _ in predicted)
