"""Simulator: scenario files, world geometry, vehicle poses, sensor models against analytic
geometry and their configured noise, determinism, ground truth."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from agrihil.config import ConfigError, Vehicle
from agrihil.messages import FixQuality, message_digest, rpy_from_quat
from agrihil.sim.scenario import Scenario, builtin_names, load_scenario, reference_markdown
from agrihil.sim.sensors import (
    AhrsSource, CameraSource, GnssSource, LidarSource, R_BODY_OPTICAL, build_sources,
)
from agrihil.sim.truth import TruthPublisher
from agrihil.sim.vehicle import DrivenVehicle, ScriptedVehicle
from agrihil.sim import crops
from agrihil.sim.world import Material, World, _Scene

ROOT = Path(__file__).resolve().parents[1]


def flat(**over) -> Scenario:
    """Open flat ground, nothing on it, no noise unless asked."""
    data = {
        "name": "flat", "seed": 7,
        "field": {"rows": None, "length_m": 30, "width_m": 20, "headland_m": 5,
                  "terrain": {"roughness_m": 0.0, "resolution_m": 0.5}},
        "path": {"speed_mps": 0.0, "start_x_m": 0.0},
        "sensors": {
            "lidar": {"range_sigma_m": 0.0, "range_sigma_ratio": 0.0, "dropout_ratio": 0.0},
            "camera": {"disparity_sigma_px": 0.0, "disparity_step_px": 0.0, "hole_ratio": 0.0,
                       "render_scale": 0.1},
            "ahrs": {"gyro_noise_rad_s": 0.0, "gyro_bias_rad_s": 0.0, "accel_noise_mps2": 0.0,
                     "accel_bias_mps2": 0.0, "roll_pitch_sigma_deg": 0.0, "yaw_sigma_deg": 0.0},
            "gnss": {"schedule": [{"from_s": 0, "quality": "rtk_fixed"}], "correlation_s": 0.0},
            "wheels": {"slip_mean_ratio": 0.0, "slip_sigma_ratio": 0.0},
        },
    }
    for path, value in over.items():
        node = data
        keys = path.split("__")
        for k in keys[:-1]:
            node = node.setdefault(k, {})
        node[keys[-1]] = value
    return Scenario.model_validate(data)


def robot(devices: dict | None = None, kind: str = "differential") -> Vehicle:
    devs = devices or {
        "lidar": {"driver": "hokuyo", "url": "mem://lidar",
                  "mount": {"x_m": 0.45, "z_m": 1.22, "pitch_deg": 35.5},
                  "options": {"model": "URG-04LX"}},
        "cam": {"driver": "depthai", "url": "depthai://",
                "mount": {"x_m": 0.2, "z_m": 1.0, "pitch_deg": 30.0},
                "options": {"rgb_resolution": [640, 400], "fps": 10}},
        "imu": {"driver": "xsens", "url": "mem://imu", "mount": {"x_m": 0.5, "z_m": 0.6}},
        "gnss": {"driver": "gnss", "url": "mem://gnss", "mount": {"x_m": 0.0, "y_m": 0.3, "z_m": 1.5},
                 "options": {"heading": "dual_antenna", "secondary_antenna": [0.0, -0.5, 1.5]}},
    }
    return Vehicle.model_validate({
        "name": "test", "kind": kind, "devices": devs,
        "dimensions": {"length_m": 1.4, "width_m": 1.1, "track_m": 0.9, "wheel_radius_m": 0.3,
                       "wheelbase_m": 1.0},
    })


def sim(sc: Scenario, cfg: Vehicle | None = None):
    cfg = cfg or robot()
    w = World(sc)
    v = ScriptedVehicle(w, cfg, sc)
    return w, v, build_sources(cfg, w, v, sc)


# --------------------------------------------------------------------------- scenarios


def test_every_builtin_loads_and_has_a_hard_variant():
    names = builtin_names()
    for base in ("rice-paddy", "strawberry", "maize", "leader-straight", "leader-s-curve"):
        assert base in names and f"{base}-hard" in names
    for n in names:
        sc = load_scenario(n)
        assert sc.name == n and sc.description
        assert (ROOT / "configs" / f"{sc.vehicle}.yaml").exists()
    hard = load_scenario("rice-paddy-hard")
    base = load_scenario("rice-paddy")
    assert hard.field.rows.spacing_m == 0.25 and base.field.rows.spacing_m == 0.30
    assert hard.field.rows.crop == "rice"  # inherited through extends
    assert hard.field.weeds.density_per_m2 > base.field.weeds.density_per_m2
    assert hard.field.rows.gaps.long_gaps_per_10m > base.field.rows.gaps.long_gaps_per_10m


def test_bad_scenario_names_field_path_and_line(tmp_path):
    p = tmp_path / "bad.yaml"
    p.write_text("name: bad\nextends: strawberry\nfield:\n  rows:\n    spacing_m: -1\n"
                 "    colour: red\n")
    with pytest.raises(ConfigError) as e:
        load_scenario(p)
    text = str(e.value)
    assert "field.rows.spacing_m (line 5)" in text
    assert "field.rows.colour (line 6): got 'red'; unknown field" in text


def test_unknown_builtin_is_one_clear_problem():
    with pytest.raises(ConfigError, match="built-in scenario"):
        load_scenario("potato-field")


def test_docs_reference_is_current():
    assert (ROOT / "docs" / "scenarios.md").read_text() == reference_markdown()


# --------------------------------------------------------------------------- world


def test_world_is_a_function_of_the_seed():
    sc = load_scenario("strawberry")
    a, b = World(sc), World(sc)
    c = World(sc.model_copy(update={"seed": sc.seed + 1}))
    assert np.array_equal(a.mesh.vertices, b.mesh.vertices)
    assert np.array_equal(a.mesh.material, b.mesh.material)
    assert not np.array_equal(a.plants.position, c.plants.position)


def test_rice_plants_sit_on_their_rows_with_the_configured_jitter():
    sc = load_scenario("rice-paddy")
    w = World(sc)
    rows = sc.field.rows
    crop = w.plants.cls == 1
    y = w.plants_field.position[crop, 1]
    row = w.plants.row[crop]
    dev = y - w.rows.offsets[row]
    assert abs(dev.std() - rows.planting_jitter_m) < 0.15 * rows.planting_jitter_m
    assert np.all(np.abs(dev) < 6 * rows.planting_jitter_m)
    spots = rows.count * len(np.arange(rows.plant_spacing_m / 2, rows.length_m, rows.plant_spacing_m))
    missing = 1 - crop.sum() / spots
    assert rows.gaps.missing_ratio <= missing < rows.gaps.missing_ratio + 0.03
    # weeds lower than seedlings (seed 001)
    assert w.plants.height[~crop].max() <= sc.field.weeds.height_m[1] < rows.plant_height_m[0]


def test_strawberry_mounds_have_their_height_and_pitch():
    sc = load_scenario("strawberry")
    w = World(sc)
    # the mounds alone (plants hide their tops), cast straight down across them at x = 10 m:
    # flat tops 20 cm above the ground, 1 m apart, no wider than top_width_m
    mounds = _Scene(crops.mound_mesh(sc.field.rows, w.rows, w.terrain, Material.MULCH_FOIL))
    y = np.arange(-3, 3, 0.005)
    o = np.stack([np.full_like(y, 10.0), y, np.full_like(y, 3.0)], 1)
    d = np.tile([0.0, 0.0, -1.0], (len(y), 1))
    h = mounds.cast(o, d)
    above = 3.0 - h.t - w.ground_height(np.full_like(y, 10.0), y)
    top = (h.material == Material.MULCH_FOIL) & (np.abs(above - 0.2) < 0.01)
    centres = []
    for k in np.flatnonzero(top):
        if not centres or y[k] - centres[-1][-1] > 0.05:
            centres.append([y[k]])
        else:
            centres[-1].append(y[k])
    mids = np.array([np.mean(c) for c in centres if len(c) > 3])
    assert len(mids) == 5
    assert np.allclose(np.diff(mids), 1.0, atol=0.02)
    widths = np.array([len(c) * 0.005 for c in centres if len(c) > 3])
    assert np.all(widths <= 0.26 + 0.02)


def test_terrain_height_is_where_the_rays_hit():
    sc = flat(field__terrain={"roughness_m": 0.05, "roughness_wavelength_m": 1.0,
                              "resolution_m": 0.1, "cross_slope_deg": 3})
    w = World(sc)
    rng = np.random.default_rng(0)
    x = rng.uniform(0, 25, 500)
    y = rng.uniform(-8, 8, 500)
    h = w.cast(np.stack([x, y, np.full(500, 5.0)], 1), np.tile([0, 0, -1.0], (500, 1)))
    assert np.allclose(5.0 - h.t, w.ground_height(x, y), atol=1e-4)
    X, Y = np.meshgrid(w.terrain.xs, w.terrain.ys, indexing="ij")
    rough = w.terrain.z - math.tan(math.radians(3)) * Y
    assert rough.std() == pytest.approx(0.05, rel=0.35)  # 12 random waves: loosely the σ asked


def test_the_cameras_coarse_ground_stays_within_its_tolerance_and_has_no_holes():
    """The rasterising camera draws the ground on fewer triangles: a planar field collapses
    to two per block, rough ground keeps what it needs to stay within the tolerance."""
    rng = np.random.default_rng(1)
    for terrain, tol, most in (({"along_slope_deg": 2.0, "cross_slope_deg": 1.0}, 1e-5, 0.02),
                               ({"roughness_m": 0.03, "roughness_wavelength_m": 6.0}, 2e-3, 0.6)):
        w = World(flat(field__length_m=12, field__width_m=8, field__headland_m=1,
                       field__terrain={"resolution_m": 0.1, **terrain}))
        v, fine = w.terrain.mesh()
        v2, coarse = w.terrain.mesh_coarse(tol)
        assert len(coarse) < most * len(fine)
        sc = _Scene(crops.Mesh(v2, coarse, np.zeros(len(coarse), np.uint8),
                               np.full(len(coarse), -1, np.int32)))
        x = rng.uniform(w.terrain.xs[0], w.terrain.xs[-1], 4000)
        y = rng.uniform(w.terrain.ys[0], w.terrain.ys[-1], 4000)
        h = sc.cast(np.stack([x, y, np.full(4000, 5.0)], 1), np.tile([0, 0, -1.0], (4000, 1)))
        assert np.isfinite(h.t).all()  # the blocks cover the field: every vertical ray lands
        # blocks within tol of the fine grid, plus the stitching's move of at most tol
        assert np.abs(5.0 - h.t - w.terrain.height(x, y)).max() <= 2 * tol + 1e-4


def _t_junction_gap(verts: np.ndarray, tris: np.ndarray, ny: int) -> float:
    """Largest height gap where an edge only one triangle has (a block's side facing a
    block of another stride) passes over grid vertices the other side's triangles use."""
    e = np.sort(np.concatenate([tris[:, [0, 1]], tris[:, [1, 2]], tris[:, [2, 0]]]), 1)
    u, c = np.unique(e, axis=0, return_counts=True)
    used = np.zeros(len(verts), bool)
    used[tris.ravel()] = True
    worst = 0.0
    for a, b in u[c == 1]:
        (i0, j0), (i1, j1) = divmod(int(a), ny), divmod(int(b), ny)
        n = max(abs(i1 - i0), abs(j1 - j0))
        t = np.arange(1, n) / max(n, 1)
        v = np.rint(i0 + t * (i1 - i0)).astype(int) * ny + np.rint(j0 + t * (j1 - j0)).astype(int)
        line = (1 - t) * verts[a, 2] + t * verts[b, 2]
        if used[v].any():
            worst = max(worst, float(np.abs(verts[v, 2] - line)[used[v]].max()))
    return worst


def test_the_cameras_coarse_ground_has_no_cracks_between_blocks_of_different_strides():
    """Where a coarse block meets a finer one, the finer block's extra vertices on the
    shared edge lie on the coarse edge: no slit of sky between them (before the stitching
    they sat up to the tolerance off it)."""
    w = World(flat(field__length_m=12, field__width_m=8, field__headland_m=1,
                   field__terrain={"resolution_m": 0.1, "roughness_m": 0.03,
                                   "roughness_wavelength_m": 6.0}))
    v, coarse = w.terrain.mesh_coarse(2e-3)
    assert len(coarse) < 0.6 * len(w.terrain.mesh()[1])  # strides do differ across the field
    assert _t_junction_gap(v, coarse, w.terrain.ny) < 1e-6


# --------------------------------------------------------------------------- vehicle


def test_pose_on_slopes_follows_rep103():
    w = World(flat(field__terrain={"along_slope_deg": 5.0, "cross_slope_deg": 3.0}))
    cfg = robot()
    v = ScriptedVehicle(w, cfg, w.scenario)
    P = v.pose(0.0)
    roll, pitch, _ = P.rpy[0]
    assert math.degrees(pitch) == pytest.approx(-5.0, abs=0.01)  # uphill ahead: nose up
    assert math.degrees(roll) == pytest.approx(3.0, abs=0.01)  # left side higher


def test_driven_vehicle_integrates_wheel_speeds():
    sc = flat()
    w = World(sc)
    cfg = robot()
    joints = {"left": 2.0, "right": 2.0}
    v = DrivenVehicle(w, cfg, sc, lambda: joints, start=(0.0, 0.0, 0.0))
    v.advance_to(5.0)
    P = v.pose(5.0)
    assert P.p[0, 0] == pytest.approx(2.0 * 0.3 * 5.0, rel=1e-6)
    joints.update(left=-1.0, right=1.0)  # spin on the spot: ω = (vr - vl) / track
    v.advance_to(6.0)
    assert v.pose(6.0).rpy[0, 2] == pytest.approx(2 * 0.3 / 0.9, rel=1e-3)


def test_truth_speed_of_a_driven_vehicle_sampled_ahead_of_its_stepper():
    """The truth may run at an instant before the stepper has integrated up to it (same
    stamp, other timer first): its velocity must still be the wheels' speed, not half."""
    sc = flat()
    w = World(sc)
    v = DrivenVehicle(w, robot(), sc, lambda: {"left": 2.0, "right": 2.0}, start=(0.0, 0.0, 0.0))
    v.advance_to(4.995)  # the history ends one 5 ms step short of the truth's stamp
    est = TruthPublisher(w, v).pose_estimate(5_000_000_000, 5.0)
    assert est.linear_velocity[0] == pytest.approx(2.0 * 0.3, rel=1e-3)
    assert v.planar_rates(5.0)[0] == pytest.approx(2.0 * 0.3, rel=1e-3)


def test_scripted_slip_shows_in_wheel_speeds():
    sc = flat(path={"speed_mps": 1.0, "accel_mps2": 5.0}, sensors__wheels={
        "slip_mean_ratio": 0.1, "slip_sigma_ratio": 0.0})
    w = World(sc)
    v = ScriptedVehicle(w, robot(), sc)
    j = v.joint_velocities(5.0)
    assert j["left"] == pytest.approx(1.0 / (0.3 * 0.9), rel=1e-3)


# --------------------------------------------------------------------------- LiDAR


def test_lidar_over_flat_ground_hits_where_trigonometry_says():
    w, v, src = sim(flat())
    lidar: LidarSource = src["lidar"]
    scan = lidar.sample(1_000_000_000)
    h, p = 1.22, math.radians(35.5)
    th = scan.angles
    cos = np.cos(th)
    expected = np.where(cos > 0.01, h / (np.maximum(cos, 0.01) * math.sin(p)), np.inf)  # ray (cosθ, sinθ, 0) pitched down by p
    ok = np.isfinite(scan.ranges)
    assert ok.sum() > 0.9 * np.sum(expected < 5.6)
    assert np.allclose(scan.ranges[ok], expected[ok], atol=1e-4)
    assert np.all(np.isnan(scan.ranges[expected > 5.6]))  # beyond max range: no return
    assert len(scan.ranges) == 725 - 44 + 1
    assert scan.time_increment_s == pytest.approx(0.1 / 1024)


def test_lidar_steps_are_cast_from_the_pose_at_their_own_time():
    sc = flat(path={"speed_mps": 2.0, "accel_mps2": 5.0, "start_x_m": 0.0})
    w, v, src = sim(sc)
    lidar: LidarSource = src["lidar"]
    scan = lidar.sample(3_000_000_000)
    t = scan.step_times_ns() / 1e9
    P = v.poses(t)
    th = scan.angles
    pts_b = np.stack([scan.ranges * np.cos(th), scan.ranges * np.sin(th), 0 * th], 1)
    base = lidar.mount_p + pts_b @ lidar.mount_R.T  # sensor -> base_link
    pts = np.einsum("nij,nj->ni", P.R, base) + P.p  # base_link at each step's time -> world
    ok = np.isfinite(scan.ranges)
    ahead = pts[ok, 0] - P.p[ok, 0]
    assert np.allclose(ahead, 0.45 + 1.22 / math.tan(math.radians(35.5)), atol=1e-3)
    assert np.allclose(pts[ok, 2], 0.0, atol=1e-3)
    # while the vehicle moved 2 m/s × 66 ms, the hit line moved with it
    assert pts[ok, 0].max() - pts[ok, 0].min() == pytest.approx(2.0 * (t[ok].max() - t[ok].min()), rel=1e-3)


def test_lidar_noise_and_water_dropouts_match_their_parameters():
    sc = flat(sensors__lidar={"range_sigma_m": 0.02, "range_sigma_ratio": 0.0,
                              "dropout_ratio": 0.0, "water_dropout_ratio": 0.0})
    devs = {"lidar": {"driver": "hokuyo", "url": "mem://l", "mount": {"z_m": 0.5, "pitch_deg": 60}}}
    w, v, src = sim(sc, robot(devs))
    lidar = src["lidar"]
    cos = np.cos(lidar.sample(0).angles)
    clean = np.where(cos > 0.01, 0.5 / (np.maximum(cos, 0.01) * math.sin(math.radians(60))), np.inf)
    errs = []
    for k in range(1, 30):
        s = lidar.sample(k * 100_000_000)
        near = clean < 1.0
        errs.append((s.ranges - clean)[near])
    errs = np.concatenate(errs)
    assert errs.std() == pytest.approx(0.02, rel=0.05)
    assert abs(errs.mean()) < 0.002
    # water: a flooded field loses the configured fraction of its returns
    wet = flat(field__terrain={"water_depth_m": 0.05, "resolution_m": 0.5},
               sensors__lidar={"water_dropout_ratio": 0.6, "dropout_ratio": 0.0, "range_sigma_m": 0.0})
    _, _, src = sim(wet, robot(devs))
    lost = np.mean([np.isnan(src["lidar"].sample(k * 100_000_000).ranges[300:380]).mean() for k in range(20)])
    assert lost == pytest.approx(0.6, abs=0.03)


# --------------------------------------------------------------------------- camera


def _backproject(frame, cam: CameraSource, t_s: float) -> np.ndarray:
    K = frame.intrinsics
    H, W = frame.depth.shape
    u, v = np.meshgrid(np.arange(W), np.arange(H))
    z = frame.depth
    ok = np.isfinite(z)
    q = np.stack([(u[ok] - K.cx) / K.fx * z[ok], (v[ok] - K.cy) / K.fy * z[ok], z[ok]], 1)
    c, R = cam.camera_pose(t_s)
    return q @ R.T + c


def test_depth_camera_sees_a_plane_as_a_plane():
    w, v, src = sim(flat(sensors__camera={"render_scale": 0.2, "disparity_sigma_px": 0.0,
                                          "disparity_step_px": 0.0, "hole_ratio": 0.0}))
    cam: CameraSource = src["cam"]
    f = cam.sample(500_000_000)
    pts = _backproject(f, cam, 0.5)
    assert len(pts) > 0.5 * f.depth.size
    # fit z = a x + b y + c: the ground plane z = 0
    A = np.column_stack([pts[:, 0], pts[:, 1], np.ones(len(pts))])
    coef, *_ = np.linalg.lstsq(A, pts[:, 2], rcond=None)
    assert np.allclose(coef, 0.0, atol=1e-4)
    assert np.abs(pts[:, 2]).max() < 1e-3
    # the image centre looks down the mount pitch: depth of centre pixel = h / sin(pitch)
    h = 1.0
    K = f.intrinsics
    r, c = int(K.cy), int(K.cx)  # the four pixels around the principal point (even sizes)
    zc = f.depth[r:r + 2, c:c + 2].mean()
    assert zc == pytest.approx(h / math.sin(math.radians(30)), rel=1e-3)
    assert f.intrinsics.width == 128 and f.intrinsics.fx == pytest.approx(64 / math.tan(math.radians(34.5)))


def _plane_frames(n: int, **camera) -> tuple[list, np.ndarray, CameraSource]:
    """``n`` frames of the flat ground with the given camera model, and the exact depth."""
    exact = {"render_scale": 0.5, "disparity_sigma_px": 0.0, "disparity_step_px": 0.0,
             "hole_ratio": 0.0}
    _, _, src = sim(flat(sensors__camera={**exact, **camera}))
    _, _, src0 = sim(flat(sensors__camera=exact))
    z0 = src0["cam"].sample(0).depth
    cam: CameraSource = src["cam"]
    return [cam.sample(k * 100_000_000) for k in range(n)], z0, cam


def test_depth_error_grows_with_z_squared_as_the_disparity_model_says():
    """On a plane seen from 1 m up, pitched 30°: the depth error's spread follows
    σz = z²·σd·(1 + 2·cost/255)/(f·b) (f of the 640-px stereo imagers, cost = the frame's
    confidence map), and its growth with distance has exponent 2."""
    frames, z0, cam = _plane_frames(8, disparity_sigma_px=0.3)
    errs = np.stack([f.depth - z0 for f in frames])
    conf = np.stack([f.confidence for f in frames]).astype(float)
    ok = np.isfinite(errs) & np.isfinite(z0)
    z = np.broadcast_to(z0, errs.shape)[ok]
    f_stereo = 320 / math.tan(math.radians(34.5))
    assert cam.stereo.focal_px == pytest.approx(f_stereo)
    predicted = z**2 * 0.3 * (1 + 2 * conf[ok] / 255) / (f_stereo * 0.075)
    r = errs[ok] / predicted
    assert np.std(r) == pytest.approx(1.0, abs=0.1)
    # e = z²·k·N: log|e| = 2·log z + const on average, whatever the distribution of N
    e = np.abs(errs[ok] / (1 + 2 * conf[ok] / 255))
    slope = np.polyfit(np.log(z[e > 0]), np.log(e[e > 0]), 1)[0]
    assert slope == pytest.approx(2.0, abs=0.15)
    assert z.max() > 3 * z.min()  # a range of distances was seen


def test_depth_comes_in_disparity_steps_and_ends_at_the_matchers_range():
    """Subpixel matching at 1/8 px: every depth is f·b/(k/8); beyond max_depth_m (and
    above the horizon) there is no depth."""
    frames, z0, cam = _plane_frames(1, disparity_step_px=0.125, max_depth_m=4.0)
    d = frames[0].depth
    k = cam.stereo.fb / d[np.isfinite(d)] * 8
    assert np.abs(k - np.round(k)).max() < 1e-2
    assert np.nanmax(d) <= 4.0 and np.isfinite(z0[z0 > 4.5]).all() and np.isnan(d[z0 > 4.5]).all()


def test_confidence_threshold_drops_textureless_pixels():
    """A lower confidence threshold drops more pixels; the sky and the far, smooth ground
    cost most."""
    sc = load_scenario("strawberry")
    counts = {}
    for thr in (255, 120):
        cfg = robot({"cam": {"driver": "depthai", "url": "depthai://",
                             "mount": {"z_m": 0.95, "pitch_deg": 30},
                             "options": {"rgb_resolution": [640, 400], "confidence_threshold": thr}}})
        _, _, src = sim(sc.model_copy(update={"sensors": sc.sensors.model_copy(update={
            "camera": sc.sensors.camera.model_copy(update={"render_scale": 0.5})})}), cfg)
        f = src["cam"].sample(int(3e9))
        counts[thr] = int(np.isfinite(f.depth).sum())
        assert f.confidence.dtype == np.uint8 and f.confidence.shape == f.depth.shape
    assert counts[120] < counts[255]


def test_illumination_changes_the_picture_and_sun_casts_shadows():
    means = {}
    for light in ("sunny", "cloudy", "overcast"):
        sc = load_scenario("strawberry").model_copy(update={"illumination": light})
        cfg = robot({"cam": {"driver": "depthai", "url": "depthai://", "mount": {"z_m": 0.95, "pitch_deg": 30},
                             "options": {"rgb_resolution": [640, 400]}}})
        _, _, src = sim(sc, cfg)
        means[light] = src["cam"].sample(2_000_000_000).rgb.astype(float).mean()
    assert means["overcast"] < means["cloudy"]
    assert means["sunny"] != means["cloudy"]


# --------------------------------------------------------------------------- AHRS and GNSS


def test_ahrs_at_rest_reports_gravity_and_its_noise():
    sc = flat(sensors__ahrs={"gyro_noise_rad_s": 0.01, "gyro_bias_rad_s": 0.0,
                             "accel_noise_mps2": 0.05, "accel_bias_mps2": 0.0,
                             "roll_pitch_sigma_deg": 0.0, "yaw_sigma_deg": 0.0},
              field__terrain={"cross_slope_deg": 4.0, "resolution_m": 0.5})
    w, v, src = sim(sc)
    imu: AhrsSource = src["imu"]
    s = [imu.sample(int(k * 1e7)) for k in range(1, 2001)]
    g = np.array([x.angular_velocity for x in s])
    a = np.array([x.linear_acceleration for x in s])
    assert g.std(0) == pytest.approx([0.01] * 3, rel=0.06)
    assert np.abs(g.mean(0)).max() < 0.001
    assert np.linalg.norm(a.mean(0)) == pytest.approx(9.80665, abs=0.005)
    roll = rpy_from_quat(s[0].orientation)[0]
    assert math.degrees(roll) == pytest.approx(4.0, abs=0.01)
    # tilted 4° about x: gravity shows on the sensor's y axis (a_y = +g·sin(roll))
    assert a.mean(0)[1] == pytest.approx(9.80665 * math.sin(math.radians(4)), abs=0.005)


def test_ahrs_sees_the_turn_rate_of_an_s_curve():
    sc = load_scenario("leader-s-curve")
    cfg = robot()
    w = World(sc)
    v = ScriptedVehicle(w, cfg, sc)
    imu = AhrsSource("imu", cfg.devices["imu"], w, v, flat())  # noise-free model
    t = 20.0
    _, yaw_rate = v.planar_rates(t)
    assert imu.sample(int(t * 1e9)).angular_velocity[2] == pytest.approx(yaw_rate, abs=2e-3)


def test_device_seed_holds_the_ahrs_bias_while_the_noise_changes():
    """The same device run again (calibration repeatability): its power-on biases follow
    device_seed, its noise the run's seed."""
    cfg = robot()

    def ahrs(**over) -> AhrsSource:
        sc = flat(sensors__ahrs={"accel_bias_mps2": 0.01, "gyro_bias_rad_s": 0.0005}, **over)
        w = World(sc)
        return AhrsSource("imu", cfg.devices["imu"], w, ScriptedVehicle(w, cfg, sc), sc)

    a, b, c = ahrs(seed=1, device_seed=5), ahrs(seed=2, device_seed=5), ahrs(seed=2)
    assert np.array_equal(a.accel_bias, b.accel_bias)
    assert np.array_equal(a.gyro_bias, b.gyro_bias)
    assert a.rng.normal() != b.rng.normal()
    assert not np.array_equal(b.accel_bias, c.accel_bias)  # unset: the run's seed


def test_gnss_lever_arm_fix_noise_and_heading():
    sc = flat(path={"speed_mps": 0.0, "start_x_m": 0.0}, sensors__gnss={
        "schedule": [{"from_s": 0, "quality": "single"}, {"from_s": 10, "quality": "rtk_fixed"}],
        "outages": [{"start_s": 50, "duration_s": 5}], "correlation_s": 0.0,
        "sigma_fixed_m": 0.02, "sigma_single_m": 1.5})
    sc = sc.model_copy(update={"field": sc.field.model_copy(update={
        "rows": None})})
    w, v, src = sim(sc)
    g: GnssSource = src["gnss"]
    fixes = [g.fix(int(t * 1e9)) for t in np.arange(10.0, 50.0, 0.1)]
    assert {f.quality for f in fixes} == {FixQuality.RTK_FIXED}
    xy = np.array([g.proj.to_world(f.lat_deg, f.lon_deg, f.alt_m) for f in fixes])
    # base_link at the origin facing +x: antenna at its lever arm (0, 0.3, 1.5)
    assert xy.mean(0) == pytest.approx([0.0, 0.3, 1.5], abs=0.01)
    assert xy[:, :2].std(0) == pytest.approx([0.02, 0.02], rel=0.1)
    assert xy[:, 2].std() == pytest.approx(0.04, rel=0.1)
    assert g.fix(int(5e9)).quality == FixQuality.SINGLE
    out = g.sample(int(52e9))  # no fix, no heading: a bare GnssFix
    assert out.quality == FixQuality.NONE and out.num_sats == 0
    h = g.heading_source.sample(int(20e9))
    # the vehicle faces grid east, the baseline (main → secondary antenna) points right: the
    # receiver reports the baseline's true yaw, −90° minus the meridian convergence
    assert h.yaw_rad == pytest.approx(-math.pi / 2 - g.proj.convergence, abs=4 * h.yaw_sigma_rad)
    assert h.baseline_m == pytest.approx(0.8)
    assert g.heading_source.sample(int(52e9)) is None


# --------------------------------------------------------------------------- determinism, truth


def _digest_run(sc: Scenario, seconds: float = 1.0) -> str:
    cfg = robot()
    w, v, src = sim(sc, cfg)
    truth = []
    src["cam"].truth = lambda topic, m: truth.append(message_digest(m))
    out = []
    for name, s in sorted(src.items()):
        for k in range(1, int(seconds * 10) + 1):
            out.append(message_digest(s.sample(k * 100_000_000)))
    return message_digest(tuple(out + truth))


def test_same_seed_same_samples_other_seed_other_samples():
    sc = load_scenario("rice-paddy")
    # a 64×40 render: a seed that does not reach the camera, its noise or its truth changes
    # the digest at any resolution, and the full 640×400 stereo render cost most of the time
    cam = sc.sensors.camera.model_copy(update={"render_scale": 0.1})
    sc = sc.model_copy(update={"sensors": sc.sensors.model_copy(update={"camera": cam})})
    a = _digest_run(sc)
    assert a == _digest_run(sc)
    assert a != _digest_run(sc.model_copy(update={"seed": sc.seed + 1}))


def test_truth_rows_and_leader():
    sc = load_scenario("strawberry")
    sc = sc.model_copy(update={"path": sc.path.model_copy(update={"lateral_m": 0.1})})
    w = World(sc)
    v = ScriptedVehicle(w, robot(), sc)
    tp = TruthPublisher(w, v)
    est = tp.rows_estimate(0, 10.0)
    assert est.valid and len(est.rows) == 5
    # the middle row is 10 cm right (the 1 cm rough ground rolls the mound top by a few mm)
    assert est.lateral_offset_m == pytest.approx(-0.1, abs=5e-3)
    assert abs(est.heading_error_rad) < 1e-3
    pose = tp.pose_estimate(int(10e9), 10.0)
    assert pose.linear_velocity[0] == pytest.approx(0.4, abs=1e-3)

    sc = load_scenario("leader-straight")
    w = World(sc)
    v = ScriptedVehicle(w, robot(), sc)
    le, lp = TruthPublisher(w, v).leader_estimate(0, 2.0)
    # standing still: window 10 m ahead along the path minus the window's offset behind the axle
    assert le.detected and le.position[0] == pytest.approx(10.0 - 0.56, abs=0.05)  # ground tilts it
    assert abs(le.position[1]) < 0.02 and le.speed_mps == 0.0
    le, _ = TruthPublisher(w, v).leader_estimate(0, 30.0)
    assert le.speed_mps == pytest.approx(0.88, abs=1e-3)


def test_camera_truth_reports_visible_plants_image_rows_and_labels():
    """Per-camera truth from the frame's own buffers: visible plants, image rows, and the
    segmentation image — crop pixels carry the id of a crop plant in front of the camera,
    sky pixels have no depth, mulch and soil are labelled."""
    from agrihil.sim import segmentation as S

    sc = load_scenario("strawberry")
    cfg = robot({"cam": {"driver": "depthai", "url": "depthai://", "mount": {"z_m": 0.95, "pitch_deg": 30},
                         "options": {"rgb_resolution": [640, 400]}}})
    w, _, src = sim(sc, cfg)
    got = {}
    cam = src["cam"]
    cam.truth = lambda topic, m: got.setdefault(topic, m)
    f = cam.sample(int(5e9))
    plants = got["/truth/cam/plants"]
    assert len(plants.points) > 5 and np.all(plants.intensities > 0)
    rows = got["/truth/cam/rows"]
    centre = [r for r in rows.rows if r.id == 2][0]
    # the robot straddles the middle row: it runs up the middle of the image
    assert abs(centre.point[0] - f.intrinsics.cx) < 3 and abs(centre.direction[0]) < 0.02
    assert R_BODY_OPTICAL @ np.array([0, 0, 1.0]) == pytest.approx([1, 0, 0])
    seg = got["/truth/cam/segmentation"]
    assert seg.labels.shape == f.depth.shape == seg.instances.shape
    present = set(np.unique(seg.labels))
    assert {S.SOIL, S.MULCH, S.CROP} <= present <= set(range(len(S.LABEL_NAMES)))
    crop = seg.labels == S.CROP
    ids = np.unique(seg.instances[crop])
    assert len(ids) > 5 and ids.min() >= 1
    assert (w.plants.cls[ids - 1] == crops.CROP_CLASS).all()
    assert (seg.instances[~np.isin(seg.labels, (S.CROP, S.WEED))] == 0).all()
    assert np.isnan(f.depth[seg.labels == S.SKY]).all()
    # a crop pixel's depth is the distance to its own plant (not to the ground behind it)
    c, R = cam.camera_pose(5.0)
    v, u = np.argwhere(crop & np.isfinite(f.depth))[len(ids) // 2]
    K = f.intrinsics
    p = R @ np.array([(u - K.cx) / K.fx, (v - K.cy) / K.fy, 1.0]) * f.depth[v, u] + c
    stem = w.plants.position[seg.instances[v, u] - 1]
    assert np.hypot(*(p - stem)[:2]) < 0.5


def test_a_field_too_big_for_memory_is_one_clear_line():
    from agrihil.errors import UserError

    sc = flat(field__length_m=2000, field__width_m=500, field__terrain={"resolution_m": 0.05})
    with pytest.raises(UserError, match="field.terrain.resolution_m"):
        World(sc)


def test_camera_imu_rides_in_the_frames_in_the_optical_frame():
    """OAK-style IMU at 200 Hz in every RgbdFrame: at rest, the specific force is gravity's
    reaction seen from a camera pitched 30° down (optical: z forward, y down)."""
    _, _, src = sim(flat())
    cam: CameraSource = src["cam"]
    got = []
    for k in range(1, 6):
        got += list(cam.sample(k * 100_000_000).imu)
    stamps = [s.stamp_ns for s in got]
    assert stamps == [k * 5_000_000 for k in range(1, 101)]  # 200 Hz, none lost or repeated
    f = np.array([s.linear_acceleration for s in got]).mean(0)
    g = 9.80665
    assert f == pytest.approx([0.0, -g * math.cos(math.radians(30)), -g * math.sin(math.radians(30))],
                              abs=1e-6)
    assert np.abs(np.array([s.angular_velocity for s in got])).max() < 1e-9


def test_user_scenarios_extend_each_other_and_cycles_are_refused(tmp_path):
    (tmp_path / "base.yaml").write_text("name: base\nextends: maize\nseed: 5\n"
                                        "field:\n  rows:\n    count: 3\n")
    (tmp_path / "mine.yaml").write_text("name: mine\nextends: base.yaml\nfield:\n  rows:\n"
                                        "    spacing_m: 0.5\n")
    sc = load_scenario(tmp_path / "mine.yaml")
    assert (sc.name, sc.seed, sc.field.rows.count, sc.field.rows.spacing_m) == ("mine", 5, 3, 0.5)
    assert sc.field.rows.crop == "maize" and sc.vehicle == "rice_weeder"
    (tmp_path / "a.yaml").write_text("name: a\nextends: b.yaml\n")
    (tmp_path / "b.yaml").write_text("name: b\nextends: a.yaml\n")
    with pytest.raises(ConfigError, match="does not extend itself"):
        load_scenario(tmp_path / "a.yaml")


def test_every_hit_material_has_a_truth_label_other_than_sky() -> None:
    # an occluder box was labelled sky (label 0) once: a network trained on it would learn
    # that a box in front of the leader is open sky
    from agrihil.sim import segmentation as S
    from agrihil.sim.world import Material

    for m in Material:
        label = int(S.labels_of(np.array([m], np.uint8))[0])
        assert (label == S.SKY) == (m is Material.NONE), m.name
    assert S.LABEL_NAMES[S.labels_of(np.array([Material.OBSTACLE], np.uint8))[0]] == "obstacle"
