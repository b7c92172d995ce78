"""Depth to cloud against analytic geometry: planes, mounts, distortion, voxel centroids."""

from __future__ import annotations

import math

import numpy as np
import pytest

from agrihil.drivers.camera.frames import (R_BODY_OPTICAL, base_to_optical, optical_frame_id,
                                           optical_to_base)
from agrihil.fusion.depth_cloud import (CloudSettings, Roi, backproject, depth_to_base,
                                        depth_to_base_xyz, pixel_rays, rgbd_to_cloud,
                                        voxel_downsample)
from agrihil.messages import CameraIntrinsics, Pose, RgbdFrame

OAK_640 = CameraIntrinsics(640, 400, 401.0, 401.5, 318.7, 201.3)


def _grid(intr):
    u, v = np.meshgrid(np.arange(intr.width, dtype=np.float64), np.arange(intr.height, dtype=np.float64))
    return u, v


def _plane_depth(intr, distance_m, tilt_rad):
    """Depth (z) of the plane n·p = d in the optical frame, n tilted about optical x."""
    n = np.array([0.0, math.sin(tilt_rad), math.cos(tilt_rad)])
    u, v = _grid(intr)
    xn, yn = (u - intr.cx) / intr.fx, (v - intr.cy) / intr.fy
    return distance_m / (n[0] * xn + n[1] * yn + n[2]), n


def test_optical_to_body_axes_are_rep103():
    # optical z (forward) is body x, optical x (right) is body -y, optical y (down) is body -z
    np.testing.assert_array_equal(R_BODY_OPTICAL @ [0, 0, 1], [1, 0, 0])
    np.testing.assert_array_equal(R_BODY_OPTICAL @ [1, 0, 0], [0, -1, 0])
    np.testing.assert_array_equal(R_BODY_OPTICAL @ [0, 1, 0], [0, 0, -1])
    assert np.isclose(np.linalg.det(R_BODY_OPTICAL), 1.0)
    m = Pose(0.3, -0.1, 0.9, 0.02, 0.5, -0.2)
    np.testing.assert_allclose(base_to_optical(m) @ optical_to_base(m), np.eye(4), atol=1e-12)
    assert optical_frame_id("camera") == "camera_optical_frame"


@pytest.mark.parametrize("tilt_deg", [0.0, 20.0, 40.0])
def test_tilted_plane_at_2m_comes_back_within_1mm_rms(tilt_deg):
    # OAK depth is integer millimetres: quantise like the device, then fit the plane back
    depth, n = _plane_depth(OAK_640, 2.0, math.radians(tilt_deg))
    depth_mm = np.round(depth * 1000.0).astype(np.uint16)
    pts, _ = backproject(depth_mm.astype(np.float32) / 1000.0, OAK_640)
    assert len(pts) == OAK_640.width * OAK_640.height
    residual = pts.astype(np.float64) @ n - 2.0  # signed distance to the true plane
    rms = float(np.sqrt(np.mean(residual ** 2)))
    assert rms < 1e-3
    # and a free least-squares fit finds the same plane (normal within 0.05°)
    c = pts.mean(axis=0)
    _, _, vt = np.linalg.svd(pts - c, full_matrices=False)
    fit_n = vt[2] * np.sign(vt[2] @ n)
    assert math.degrees(math.acos(min(1.0, fit_n @ n))) < 0.05
    assert abs(fit_n @ c - 2.0) < 1e-3


def test_ground_seen_through_a_pitched_mount_is_z0_in_base_link():
    # seed 003 rig: camera 0.95 m up, 30° down; the ground is z = 0 in base_link
    mount = Pose(0.1, 0.0, 0.95, 0.0, math.radians(30.0), 0.0)
    intr = CameraIntrinsics(640, 400, 400.0, 400.0, 320.0, 200.0)
    t = optical_to_base(mount)
    rx, ry = pixel_rays(intr)
    d_base = np.stack([rx, ry, np.ones_like(rx)], -1).astype(np.float64) @ t[:3, :3].T
    with np.errstate(divide="ignore"):
        depth = np.where(d_base[..., 2] < 0, -0.95 / d_base[..., 2], np.nan).astype(np.float32)
    pts, idx = depth_to_base(depth, intr, mount)
    assert np.sqrt(np.mean(pts[:, 2].astype(np.float64) ** 2)) < 1e-4
    # the optical axis (principal point) meets the ground h / tan(pitch) ahead of the camera
    centre = np.flatnonzero(idx == 200 * 640 + 320)[0]
    assert pts[centre, 0] == pytest.approx(0.1 + 0.95 / math.tan(math.radians(30)), abs=1e-5)
    assert abs(pts[centre, 1]) < 1e-6
    # the right half of the image is the vehicle's right: negative y
    right = (idx % 640) > 400
    assert np.all(pts[right, 1] < 0)


def test_invalid_depth_is_skipped_and_indices_pick_the_right_pixels():
    intr = CameraIntrinsics(4, 3, 2.0, 2.0, 1.5, 1.0)
    depth = np.full((3, 4), 1.0, np.float32)
    depth[0, 0] = np.nan
    depth[1, 2] = 0.0
    depth[2, 3] = 50.0
    pts, idx = backproject(depth, intr, max_depth_m=20.0)
    assert sorted(set(range(12)) - set(idx.tolist())) == [0, 6, 11]
    k = list(idx).index(1 * 4 + 3)
    np.testing.assert_allclose(pts[k], [(3 - 1.5) / 2.0, 0.0, 1.0])
    pts2, idx2 = backproject(depth, intr, stride=2, max_depth_m=20.0)
    assert set(idx2.tolist()) == {2, 8, 10}


@pytest.mark.parametrize("model,coeffs", [
    ("plumb_bob", (-0.28, 0.07, 0.0008, -0.0004, -0.008)),
    ("rational_polynomial", (2.1, 0.6, 0.0003, -0.0002, 0.01, 2.45, 1.2, 0.08)),
    ("equidistant", (-0.013, 0.02, -0.01, 0.002)),
])
def test_distortion_is_undone(model, coeffs):
    import cv2

    intr = CameraIntrinsics(640, 400, 380.0, 380.0, 322.0, 198.0, model, coeffs)
    depth = np.full((400, 640), 2.0, np.float32)  # fronto-parallel wall: z = 2 m everywhere
    pts, idx = backproject(depth, intr)
    # projecting the points back through the distorted model must land on the pixel centres
    k, d = intr.matrix(), np.array(coeffs)
    p = pts.astype(np.float64).reshape(-1, 1, 3)
    if model == "equidistant":
        uv = cv2.fisheye.projectPoints(p, np.zeros(3), np.zeros(3), k, d)[0].reshape(-1, 2)
    else:
        uv = cv2.projectPoints(p, np.zeros(3), np.zeros(3), k, d)[0].reshape(-1, 2)
    u, v = idx % 640, idx // 640
    err = np.hypot(uv[:, 0] - u, uv[:, 1] - v)
    assert np.percentile(err, 99) < 0.01
    # ignoring the distortion would be off by pixels at the corners: the test can tell
    plain = CameraIntrinsics(640, 400, 380.0, 380.0, 322.0, 198.0)
    p0, _ = backproject(depth, plain)
    assert np.max(np.linalg.norm(p0 - pts, axis=1)) > 0.01


def _brute_voxels(points, leaf):
    cells: dict[tuple[int, int, int], list[np.ndarray]] = {}
    for p in points:
        cells.setdefault(tuple(np.floor(p / leaf).astype(int)), []).append(p)
    keys = sorted(cells)
    return np.array([np.mean(cells[k], axis=0) for k in keys]), np.array([len(cells[k]) for k in keys])


def test_voxel_centroids_match_brute_force():
    rng = np.random.default_rng(3)
    pts = rng.uniform(-0.5, 0.5, size=(3000, 3)).astype(np.float32)
    cent, _, counts = voxel_downsample(pts, 0.1)
    ref_c, ref_n = _brute_voxels(pts.astype(np.float64), 0.1)
    assert len(cent) == len(ref_c) > 900
    np.testing.assert_array_equal(counts, ref_n)
    np.testing.assert_allclose(cent, ref_c, atol=1e-6)
    # the centroid, not the voxel centre: a voxel with two points sits between them
    two = np.array([[0.01, 0.01, 0.01], [0.03, 0.05, 0.01]], np.float32)
    c, col, n = voxel_downsample(two, 0.1, colors=np.array([[0, 0, 0], [255, 100, 9]], np.uint8))
    np.testing.assert_allclose(c, [[0.02, 0.03, 0.01]], atol=1e-7)
    np.testing.assert_array_equal(col, [[128, 50, 4]])
    assert n.tolist() == [2]


def test_sparse_clouds_take_the_sorting_path_with_the_same_result():
    rng = np.random.default_rng(11)
    # 2000 points over a 2 km cube at 1 cm leaves: a dense grid would have ~10^16 cells
    pts = rng.uniform(-1000, 1000, size=(2000, 3))
    pts = np.concatenate([pts, pts + 0.001]).astype(np.float64)  # pairs sharing a voxel, mostly
    cent, _, counts = voxel_downsample(pts, 0.01)
    ref_c, ref_n = _brute_voxels(pts, 0.01)
    np.testing.assert_array_equal(counts, ref_n)
    np.testing.assert_allclose(cent, ref_c, atol=1e-3)  # float32 centroids at 1 km
    # 1 µm leaves over 2 km: 8·10^27 cells, more than an int64 key can number
    c2, _, n2 = voxel_downsample(pts[:50], 1e-6)
    r2, rn2 = _brute_voxels(pts[:50], 1e-6)
    np.testing.assert_array_equal(n2, rn2)
    np.testing.assert_allclose(c2, r2, atol=1e-3)


def test_voxel_grid_agrees_with_open3d_when_anchored_alike():
    import open3d as o3d

    rng = np.random.default_rng(5)
    pts = rng.normal(size=(20000, 3)).astype(np.float32)
    leaf = 0.2
    pc = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(pts.astype(np.float64)))
    ref = np.asarray(pc.voxel_down_sample(leaf).points)
    ours, _, _ = voxel_downsample(pts, leaf, origin=pts.min(axis=0).astype(np.float64) - leaf / 2)
    assert len(ours) == len(ref)
    a = ours[np.lexsort(ours.T)]
    b = ref[np.lexsort(ref.T)]
    np.testing.assert_allclose(a, b, atol=1e-5)


def test_rgbd_to_cloud_applies_roi_and_voxels_in_base_link():
    mount = Pose(0.0, 0.0, 0.95, 0.0, math.radians(30.0), 0.0)
    intr = CameraIntrinsics(320, 200, 200.0, 200.0, 159.5, 99.5)
    t = optical_to_base(mount)
    rx, ry = pixel_rays(intr)
    dz = (np.stack([rx, ry, np.ones_like(rx)], -1).astype(np.float64) @ t[:3, :3].T)[..., 2]
    with np.errstate(divide="ignore"):
        depth = np.where(dz < 0, -0.95 / dz, np.nan).astype(np.float32)
    rgb = np.zeros((200, 320, 3), np.uint8)
    rgb[..., 1] = 200
    frame = RgbdFrame(5, 6, "camera_optical_frame", rgb, depth, intr, mount)
    roi = Roi(x_min=1.0, x_max=2.5, y_min=-0.5, y_max=0.5, z_min=-0.1, z_max=0.1)
    cloud = rgbd_to_cloud(frame, CloudSettings(roi=roi, leaf_m=0.1))
    assert cloud.frame_id == "base_link" and cloud.stamp_ns == 5
    p = cloud.points
    assert len(p) > 50
    assert p[:, 0].min() >= 1.0 and p[:, 0].max() <= 2.5
    assert np.abs(p[:, 1]).max() <= 0.5 and np.abs(p[:, 2]).max() < 1e-3
    assert np.all(cloud.colors[:, 1] == 200)
    # a 0.1 m grid over a 1.5 m x 1 m patch: at most 16 x 11 columns (the ground at z = 0 may
    # straddle two layers), and each voxel holds one centroid
    cols = {tuple(c) for c in np.floor(p[:, :2] / 0.1).astype(int)}
    assert len(cols) <= 16 * 11 and len(p) <= 2 * len(cols)


@pytest.mark.parametrize("roi,leaf_m,max_depth_m", [
    (Roi(), 0.05, 20.0),
    (Roi(0.1, 2.7, -1.3, 1.7, -0.05, 0.3), 0.02, math.inf),
    (Roi(0.1, 2.7, -1.3, 1.7, -math.inf, math.inf), None, 3.3),
])
def test_the_compiled_roi_and_voxel_passes_give_the_numpy_steps_points_bit_for_bit(roi, leaf_m, max_depth_m):
    # a noisy, holed ground seen through a pitched mount, with depths exactly on the bounds:
    # the one-pass kernel must keep the same pixels and round the same float32 coordinates
    rng = np.random.default_rng(7)
    mount = Pose(0.1, 0.02, 0.9, 0.01, math.radians(28.0), 0.03)
    depth = (_plane_depth(OAK_640, 2.0, 0.6)[0]
             + rng.normal(0, 0.3, (400, 640))).astype(np.float32)
    depth[rng.random(depth.shape) < 0.05] = np.nan
    depth[rng.random(depth.shape) < 0.01] = np.float32(0.2)
    depth[rng.random(depth.shape) < 0.01] = np.float32(max_depth_m if max_depth_m < 99 else 20)
    rgb = rng.integers(0, 256, (400, 640, 3), dtype=np.uint8)
    frame = RgbdFrame(1, 1, "camera_optical_frame", rgb, depth, OAK_640, mount)
    settings = CloudSettings(roi=roi, leaf_m=leaf_m, max_depth_m=max_depth_m)
    x, y, z, index = depth_to_base_xyz(depth, OAK_640, mount, min_depth_m=0.2,
                                       max_depth_m=max_depth_m)
    keep = roi.mask_xyz(x, y, z)
    want = np.stack([x[keep], y[keep], z[keep]], axis=1)
    want_rgb = rgb.reshape(-1, 3)[index[keep]]
    if leaf_m is not None:
        # float64 points take the numpy steps (float32 ones the compiled voxel index): the
        # same values, so the same floors and float64 sums
        want, want_rgb, _ = voxel_downsample(want.astype(np.float64), leaf_m, want_rgb)
        want = want.astype(np.float32)
    got = rgbd_to_cloud(frame, settings)
    assert len(want) > 1000
    assert got.points.dtype == want.dtype and np.array_equal(got.points, want)
    assert np.array_equal(got.colors, want_rgb)
