"""The simulated camera's optics and stereo edges: left/right occlusion at a box's edges,
motion blur at the camera's speed, Brown–Conrady lens distortion the stack undoes."""

from __future__ import annotations

import math

import cv2
import numpy as np
import pytest

from agrihil.fusion.depth_cloud import depth_to_base
from agrihil.messages import CameraIntrinsics
from agrihil.sim.optics import LensWarp, motion_blur
from agrihil.sim.raster import Light, Rasteriser
from agrihil.sim.sensors import ALBEDO_LINEAR, R_BODY_OPTICAL, CameraSource
from agrihil.sim.stereo import NormalPool, StereoModel, occluded
from agrihil.sim.world import Material

from hil_tests.test_sim import flat, robot, sim

OVERCAST = Light((0.0, 0.0, 1.0), (0.0, 0.0, 0.0), (0.5, 0.5, 0.5), (0.6, 0.6, 0.6),
                 (0.7, 0.7, 0.7), False, 0.0)


def _box(lo, hi) -> tuple[np.ndarray, np.ndarray]:
    x0, y0, z0 = lo
    x1, y1, z1 = hi
    v = np.array([[x, y, z] for x in (x0, x1) for y in (y0, y1) for z in (z0, z1)], float)
    quads = [(0, 1, 3, 2), (4, 6, 7, 5), (0, 4, 5, 1), (2, 3, 7, 6), (0, 2, 6, 4), (1, 5, 7, 3)]
    return v, np.array([t for a, b, c, d in quads for t in ((a, b, c), (a, c, d))])


def test_stereo_drops_the_strips_one_imager_cannot_see_beside_a_box_in_front_of_a_wall():
    """A box 1.5 m in front of the camera, a wall at 4 m, baseline 0.15 m: beside each
    vertical edge of the box a strip of the wall is seen by one imager only, Δd/2 wide
    (Δd = f·b·(1/1.5 − 1/4), the disparity jump; the colour camera sits between the
    imagers): no depth there, depth everywhere else on that image row."""
    W, H, b = 320, 200, 0.15
    f = (W / 2) / math.tan(math.radians(34.5))
    r = Rasteriser(W, H, f, f, (W - 1) / 2, (H - 1) / 2, ALBEDO_LINEAR, cull_m=None)
    wall_v = np.array([[4.0, -10, -5], [4.0, 10, -5], [4.0, 10, 5], [4.0, -10, 5]])
    box_v, box_t = _box((1.5, -0.3, 0.6), (1.9, 0.3, 1.4))
    for v, t in ((wall_v, np.array([[0, 1, 2], [0, 2, 3]])), (box_v, box_t)):
        r.add_mesh(v, t, np.full(len(t), Material.SOIL, np.uint8), np.full(len(t), -1))
    c = np.array([0.0, 0.0, 1.0])  # looking along +x from 1 m up
    buf = r.render(c, R_BODY_OPTICAL, [None, np.eye(4)], OVERCAST, (1.0, 1.0, 1.0), 0.0, 0.0,
                   (0, 0))
    r.release()
    z = np.where(buf.prim > 0, buf.z, np.inf).astype(np.float32)
    exact = StereoModel(f, b, 0.0, 0.0, 0.2, 20.0)
    depth, _ = exact.measure(z, ~occluded(z, f, b), np.ones_like(z),
                             NormalPool(np.random.default_rng(0)).normals((3, H, W)))
    row = H // 2
    assert z[row].min() == pytest.approx(1.5, abs=1e-3) and z[row].max() == pytest.approx(4.0, abs=1e-3)
    on_box = np.flatnonzero(z[row] < 2.0)
    left, right = on_box.min(), on_box.max()
    invalid = np.flatnonzero(np.isnan(depth[row]))
    half_jump = f * b * (1 / 1.5 - 1 / 4) / 2
    assert half_jump > 6  # a strip wide enough to measure
    strip_l = invalid[invalid < left]
    strip_r = invalid[invalid > right]
    assert len(strip_l) == pytest.approx(half_jump, abs=1.0)
    assert len(strip_r) == pytest.approx(half_jump, abs=1.0)
    # the strips touch the box (hidden by it), and nothing else on the row is dropped
    assert strip_l.max() == left - 1 and strip_r.min() == right + 1
    assert len(invalid) == len(strip_l) + len(strip_r)
    assert np.isfinite(depth[H // 8]).all()  # above the box: the wall alone, all seen


# --------------------------------------------------------------------------- motion blur


def _edge_width(profile: np.ndarray) -> float:
    """10–90 % rise width (px) of a dark-to-bright edge profile."""
    p = (profile - profile.min()) / (profile.max() - profile.min())
    x = np.arange(len(p))
    return float(np.interp(0.9, p, x) - np.interp(0.1, p, x))


def test_motion_blur_smears_an_edge_over_v_t_f_over_z():
    """A camera moving sideways at v past a vertical edge at depth z for t_exp: the edge is
    box-blurred over L = f·v·t_exp/z pixels, a 10–90 % rise of 0.8·L (within 0.6 px)."""
    W, H, fx = 200, 40, 300.0
    intr = CameraIntrinsics(W, H, fx, fx, (W - 1) / 2, (H - 1) / 2)
    rgb = np.zeros((H, W, 3), np.uint8)
    rgb[:, W // 2:] = 200
    R = np.eye(3)  # optical axes as the world's: x right
    for z, v, t in ((2.0, 1.5, 0.02), (4.0, 3.0, 0.01), (2.0, 0.5, 0.01)):
        depth = np.full((H, W), z, np.float32)
        half = np.array([v * t / 2, 0.0, 0.0])
        out = motion_blur(rgb, depth, intr, (np.zeros(3), R), (-half, R), (half, R))
        L = fx * v * t / z
        assert _edge_width(out[H // 2, :, 1].astype(float)) == pytest.approx(0.8 * L, abs=0.6)
    still = motion_blur(rgb, depth, intr, (np.zeros(3), R), (np.zeros(3), R), (np.zeros(3), R))
    assert still is rgb  # no motion: the picture as rendered


def test_exposure_blurs_the_simulated_camera_at_the_vehicles_speed():
    """The same frame of textured ground from a robot at 2 m/s, exposed for 0 and 20 ms:
    the long exposure loses fine texture (lower Laplacian energy), depth stays sharp."""
    got = {}
    for ms in (0.0, 20.0):
        _, _, src = sim(flat(path__speed_mps=2.0, sensors__camera={
            "render_scale": 0.5, "exposure_ms": ms, "disparity_sigma_px": 0.0,
            "disparity_step_px": 0.0, "hole_ratio": 0.0, "texture_noise": 0.0}))
        got[ms] = src["cam"].sample(1_000_000_000)
    lap = {ms: float(np.abs(cv2.Laplacian(f.rgb[f.rgb.shape[0] // 2:, :, 1], cv2.CV_32F)).mean())
           for ms, f in got.items()}
    assert lap[20.0] < 0.8 * lap[0.0]
    np.testing.assert_array_equal(got[0.0].depth, got[20.0].depth)


# --------------------------------------------------------------------------- distortion

K1 = (-0.12, 0.03, 0.001, -0.0015, -0.004)  # a wide-angle lens, barrel distortion


def test_undistort_points_recovers_the_ideal_pixel_of_a_known_point():
    """A small bright square around a known 3D point, rendered through the lens warp: its
    centroid in the distorted image, undistorted by ``cv2.undistortPoints`` with the
    published K and coefficients, lands within 0.5 px of the point's pinhole projection."""
    lens = CameraIntrinsics(640, 400, 466.0, 466.0, 319.5, 199.5, "plumb_bob", K1)
    warp = LensWarp(lens)
    cv = warp.canvas
    assert cv.width > lens.width and cv.fx == lens.fx  # barrel: the canvas holds more view
    for X in ((1.2, 0.7, 2.0), (-0.9, -0.5, 1.5), (0.0, 0.0, 3.0), (1.3, -0.75, 2.0)):
        x, y = X[0] / X[2], X[1] / X[2]
        ideal = np.array([lens.fx * x + lens.cx, lens.fy * y + lens.cy])
        canvas = np.zeros((cv.height, cv.width), np.uint8)
        cu, cvv = cv.fx * x + cv.cx, cv.fy * y + cv.cy
        cv2.circle(canvas, (round(cu * 16), round(cvv * 16)), 3 * 16, 255, -1, cv2.LINE_AA, 4)
        img = warp.colour(canvas).astype(float)
        assert img.sum() > 0
        vv, uu = np.mgrid[:lens.height, :lens.width]
        seen = np.array([(uu * img).sum(), (vv * img).sum()]) / img.sum()
        back = cv2.undistortPoints(seen.reshape(1, 1, 2), lens.matrix(), np.asarray(K1),
                                   P=lens.matrix()).reshape(2)
        assert np.hypot(*(back - ideal)) < 0.5
        if X[0] != 0.0:
            assert np.hypot(*(seen - ideal)) > 2  # the lens did move it


def test_a_distorted_simulated_frame_is_flat_ground_after_the_stacks_undistortion():
    """With the lens's coefficients in the scenario, the camera publishes them (plumb_bob);
    fusion's back-projection undoes them and flat ground comes out flat to a few mm, while
    ignoring them bends it. An OAK that undistorts on the device publishes none."""
    cam_opts = {"render_scale": 0.5, "disparity_sigma_px": 0.0, "disparity_step_px": 0.0,
                "hole_ratio": 0.0, "distortion": list(K1)}
    cfg = robot({"cam": {"driver": "depthai", "url": "depthai://",
                         "mount": {"z_m": 1.0, "pitch_deg": 30.0},
                         "options": {"rgb_resolution": [640, 400], "undistort_rgb": False}}})
    _, _, src = sim(flat(sensors__camera=cam_opts), cfg)
    f = src["cam"].sample(500_000_000)
    assert f.intrinsics.distortion_model == "plumb_bob" and f.intrinsics.distortion == K1
    pts, _ = depth_to_base(f.depth, f.intrinsics, f.mount)
    assert len(pts) > 0.5 * f.depth.size and np.abs(pts[:, 2]).max() < 5e-3
    pinhole = CameraIntrinsics(*(getattr(f.intrinsics, k) for k in ("width", "height", "fx", "fy", "cx", "cy")))
    bent, _ = depth_to_base(f.depth, pinhole, f.mount)
    assert np.abs(bent[:, 2]).max() > 0.05
    oak = robot({"cam": {"driver": "depthai", "url": "depthai://", "mount": {"z_m": 1.0, "pitch_deg": 30.0},
                         "options": {"rgb_resolution": [640, 400]}}})
    _, _, src = sim(flat(sensors__camera=cam_opts), oak)
    assert isinstance(src["cam"], CameraSource) and src["cam"].sample(0).intrinsics.distortion_model == "none"
