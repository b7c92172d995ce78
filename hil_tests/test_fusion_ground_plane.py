"""Ground plane under a stereo cloud: mount pitch/height errors found through vegetation and bumps."""

from __future__ import annotations

import math

import numpy as np
import pytest

from agrihil.fusion.ground_plane import (
    GroundPlaneEstimator,
    gravity_plane,
    plane_to_transform,
    pose_compose,
)
from agrihil.messages import PointCloud, Pose

CFG_MOUNT = Pose(0.6, 0.0, 1.30, 0.0, math.radians(40.0), 0.0)  # rice_weeder.yaml camera
TRUE_MOUNT = Pose(0.6, 0.0, 1.25, math.radians(-1.0), math.radians(43.0), 0.0)  # as installed


def frame(rng, roll: float, pitch: float, n: int = 6000, veg: float = 0.35,
          mound_top: bool = False) -> np.ndarray:
    """Points seen by the true camera on level ground (+ strawberry-like mounds), expressed
    in base_link through the *configured* mount, as the stack would compute them."""
    xy = np.column_stack([rng.uniform(0.8, 3.0, n), rng.uniform(-1.0, 1.0, n)])
    z = np.zeros(n)
    plants = rng.random(n) < veg  # plants/mounds standing 8–35 cm above the ground
    z[plants] = rng.uniform(0.08, 0.35, plants.sum())
    if mound_top:  # flat-topped strawberry mounds 20 cm high: a second, bigger "plane"
        z[plants] = 0.20 + rng.normal(0, 0.008, plants.sum())
    world = np.column_stack([xy, z])
    rv = Pose(0, 0, 0, roll, pitch, 0).rotation()  # vehicle tilted on a bump, origin on ground
    base_true = world @ rv  # R_v^T · p
    mt = TRUE_MOUNT.matrix()
    cam = (base_true - mt[:3, 3]) @ mt[:3, :3]  # into the camera body frame
    r = np.linalg.norm(cam, axis=1, keepdims=True)
    cam = cam * (1 + rng.normal(0, 0.004, (n, 1)) * r / r)  # stereo noise grows with range
    mc = CFG_MOUNT.matrix()
    return cam @ mc[:3, :3].T + mc[:3, 3]


def expected_correction():
    # the mount that maps camera points correctly is TRUE_MOUNT; corrected = T_corr ∘ CFG
    return (TRUE_MOUNT.pitch - CFG_MOUNT.pitch, TRUE_MOUNT.roll - CFG_MOUNT.roll,
            TRUE_MOUNT.z - CFG_MOUNT.z)


@pytest.mark.parametrize("use_gravity", [False, True])
def test_mount_pitch_and_height_error_found(use_gravity):
    rng = np.random.default_rng(11)
    est = GroundPlaneEstimator()
    errs = []
    for k in range(60):  # 4 s at 15 fps, vehicle rocking ±2° over bumps
        t = k / 15
        roll, pitch = math.radians(2) * math.sin(2 * t), math.radians(1.5) * math.sin(3.1 * t)
        if use_gravity:
            est.set_attitude(roll, pitch)
        assert est.update(frame(rng, roll, pitch), int(t * 1e9))
        corr = est.mount_correction(CFG_MOUNT)
        errs.append((corr["pitch_rad"], corr["roll_rad"], corr["height_m"]))
    dp, dr, dz = expected_correction()
    late = np.array(errs[30:])
    err_p = np.degrees(np.abs(late[:, 0] - dp)).max()
    err_r = np.degrees(np.abs(late[:, 1] - dr)).max()
    err_z = np.abs(late[:, 2] - dz).max()
    print(f"\ngravity={use_gravity}: mount pitch error left {err_p:.2f}°, roll {err_r:.2f}°, "
          f"height {err_z * 100:.1f} cm (true correction {math.degrees(dp):.1f}°, "
          f"{math.degrees(dr):.1f}°, {dz * 100:.0f} cm)")
    if use_gravity:  # bumps come from the AHRS: the mount error settles tightly
        assert err_p < 0.3 and err_r < 0.3 and err_z < 0.01
    else:  # bumps and mount error mixed: the plane tracks both, mount estimate wobbles
        assert err_p < 3.0 and err_z < 0.05
    assert est.stats.rejected == {}


def test_ground_cloud_puts_ground_at_zero_despite_vegetation():
    rng = np.random.default_rng(3)
    est = GroundPlaneEstimator()
    for k in range(20):
        pts = frame(rng, 0.0, 0.0)
        est.update(pts, int(k * 1e8))
    pts = frame(rng, 0.0, 0.0, veg=0.0)
    naive = np.sqrt(np.mean(pts[:, 2] ** 2))
    g = est.ground_cloud(PointCloud(0, "base_link", pts.astype(np.float32)))
    rms = float(np.sqrt(np.mean(g.points[:, 2].astype(float) ** 2)))
    print(f"\nground z RMS: configured mount {naive * 100:.1f} cm, corrected {rms * 100:.2f} cm")
    assert rms < 0.012 and naive > 0.05
    assert g.labels.mean() > 0.9


def test_bare_ransac_is_fooled_by_mound_tops_the_prior_gate_is_not():
    """Seed 003's outlook: a plain plane fit failed on vegetation. Flat mound tops covering
    65 % of the view are a bigger plane than the furrow floor; the prior gate keeps them out."""
    import open3d as o3d

    rng = np.random.default_rng(5)
    est = GroundPlaneEstimator()
    for k in range(10):  # settle on ordinary frames first
        est.update(frame(rng, 0.0, 0.0), k * 10**8)
    before = est.plane().copy()
    mounds = frame(rng, 0.0, 0.0, veg=0.65, mound_top=True)
    o3d.utility.random.seed(0)
    pc = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(mounds))
    model, _ = pc.segment_plane(0.02, 3, 100)
    bare_c = -model[3] / model[2]  # height of the bare RANSAC plane at base_link's origin
    assert est.update(mounds, 2 * 10**9)
    after = est.plane()
    corrected = mounds @ plane_to_transform(*before).rotation().T
    mound_height = float(np.median(corrected[:, 2]))
    print(f"\nbare RANSAC plane height {bare_c:.3f} m vs tracked ground {after[2]:.3f} m "
          f"(mound tops {mound_height + plane_to_transform(*before).z:.2f} m)")
    assert abs(bare_c - before[2]) > 0.15  # bare fit took the mound tops
    assert abs(after[2] - before[2]) < 0.01  # the gated, filtered fit did not


def test_plane_transform_and_gravity_helpers():
    t = plane_to_transform(0.1, -0.05, 0.2)
    p = np.array([[1.0, 2.0, 0.1 * 1.0 - 0.05 * 2.0 + 0.2], [-3, 1, -0.3 - 0.05 + 0.2]])
    q = p @ t.rotation().T + (t.x, t.y, t.z)
    assert np.allclose(q[:, 2], 0.0, atol=1e-12)
    g = gravity_plane(math.radians(3), 0.0)
    # rolled left side up: the level ground falls away to the left, seen from base_link
    assert g[1] == pytest.approx(-math.tan(math.radians(3)), rel=1e-6)
    assert np.allclose(pose_compose(Pose(), CFG_MOUNT).matrix(), CFG_MOUNT.matrix())
