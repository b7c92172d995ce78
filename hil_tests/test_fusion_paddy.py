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


def paddy_poses(duration_s: float = 8.0, speed_mps: float = 1.0):
    """/fusion/pose of a lockstep run of rice-paddy (LiDAR, AHRS, dual-antenna GNSS) at
    ``speed_mps``, with the simulator's true base_link position at each pose's stamp."""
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
    sim.rt.run_until(int(duration_s * 1e9))
    sim.rt.stop()
    truth = np.array([sim.vehicle.pose(p.stamp_ns / 1e9).p[0, :2] for p in poses])
    return poses, truth


@pytest.fixture(scope="module")
def paddy():
    return paddy_poses()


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
