"""Crop monitoring (seed 002): area from depth, depth filter, reprojection, the segmenter's
watershed and sub-classes, and Algorithm 1's counter on scripted sequences."""

from __future__ import annotations

import math
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from agrihil.messages import CameraIntrinsics, Pose, camera_optical_to_base
from agrihil.perception.monitoring.geometry import (area_m2, back_project, camera_motion,
                                                    depth_share_pct, project, reproject_pixels)
from agrihil.perception.monitoring.measure import FilterConfig, frame_detections, passes
from agrihil.perception.monitoring.segmenter import (ClassicalConfig, ClassicalSegmenter, Instance,
                                                     stem_basins, stems_on_ground)
from agrihil.perception.monitoring.tracker import (CRITERIA, Detection, Tracker, TrackerConfig,
                                                   Tracklet, in_view)
from hil_tests.monitoring_scene import (CROP_RGB, K, MOUNT, WEED_RGB, Disc, Stalk, base_pose,
                                       render, scene)

E = camera_optical_to_base(MOUNT)


def test_area_of_a_plane_square_at_a_known_depth() -> None:
    # a 0.20 m square facing the camera at 1.25 m is 16 px wide at fx = 100: 0.04 m²
    depth = np.full((K.height, K.width), 3.0, np.float32)
    rgb = np.zeros((K.height, K.width, 3), np.uint8)
    rgb[:] = (120, 100, 80)
    depth[50:66, 70:86] = 1.25
    rgb[50:66, 70:86] = (70, 120, 45)
    from agrihil.messages import RgbdFrame
    frame = RgbdFrame(0, 0, "camera_optical", rgb, depth, K, MOUNT)
    (inst,) = ClassicalSegmenter().segment(frame)
    assert len(inst.pixels) == 256
    det = frame_detections(frame, [inst], np.eye(4), E, Tracker(TrackerConfig(), K, E),
                           FilterConfig())[0]
    assert det.area_m2 == pytest.approx(0.04, rel=1e-6)  # eq. 5: Σ d²/(fx·fy)
    assert area_m2(np.full(4, 2.0), 100.0, 50.0) == pytest.approx(4 * 4.0 / 5000.0)


def test_area_of_a_disc_seen_from_above() -> None:
    disc = Disc(0.6, 0.0, 0.10, 0.3)
    frame = render(base_pose(0.0), [disc])
    (inst,) = ClassicalSegmenter().segment(frame)
    det = frame_detections(frame, [inst], base_pose(0.0), E, Tracker(TrackerConfig(), K, E),
                           FilterConfig())[0]
    assert det.area_m2 == pytest.approx(math.pi * 0.1 ** 2, rel=0.05)
    assert det.world_xyz[:2] == pytest.approx([0.6, 0.0], abs=0.01)
    assert det.world_xyz[2] == pytest.approx(0.3, abs=0.01)


def test_depth_share_keeps_masks_more_than_half_inside_the_band() -> None:
    d = np.array([0.5, 1.0, 1.5, 3.0, np.nan])
    assert depth_share_pct(d, 0.4, 2.0) == pytest.approx(60.0)  # a hole is not inside
    cfg = FilterConfig(min_depth_m=0.4, max_depth_m=2.0)
    inst = Instance(np.arange(4), K.width, "plant", "crop")

    def det(share: float) -> Detection:
        return Detection(inst, 0, np.ones(4), 0.0, share, np.zeros(3), np.eye(4))

    assert passes(det(60.0), cfg) and not passes(det(50.0), cfg)  # q > 50 %, strictly
    assert passes(det(10.0), FilterConfig(depth_filter=False))


def test_reprojection_follows_a_known_motion() -> None:
    wi = base_pose(2.0, 0.5, 0.1)
    wj = base_pose(2.3, 0.55, 0.18)  # 30 cm on, turning
    pts_world = np.array([[2.9, 0.4, 0.0], [3.1, 0.7, 0.25], [2.7, 0.3, 0.1]])

    def to_cam(world_base: np.ndarray) -> np.ndarray:
        cam = world_base @ E
        return (np.linalg.inv(cam) @ np.c_[pts_world, np.ones(3)].T).T[:, :3]

    pi, pj = to_cam(wi), to_cam(wj)
    ui, vi, _ = project(pi, K)
    h = camera_motion(wi, wj, E)  # eq. 7
    assert h == pytest.approx(np.linalg.inv(wj @ E) @ (wi @ E))
    uj, vj, ok = reproject_pixels(ui, vi, pi[:, 2], K, h)  # eq. 8
    ej, fj, _ = project(pj, K)
    assert ok.all()
    assert uj == pytest.approx(ej, abs=1e-9) and vj == pytest.approx(fj, abs=1e-9)
    assert back_project(ui, vi, pi[:, 2], K) == pytest.approx(pi)


def _stalk_plant(x: float, y: float, rgb: tuple[int, int, int]) -> list[Disc | Stalk]:
    """A 30 cm plant: a stalk and two 14 and 10 cm leaf discs up it."""
    return [Stalk(x, y, 0.01, 0.30, rgb), Disc(x, y, 0.07, 0.18, rgb), Disc(x, y, 0.05, 0.30, rgb)]


def test_watershed_splits_touching_plants_and_colour_gives_the_sub_class() -> None:
    # two plants 12 cm apart whose leaves overlap, seen at a slant (the maize camera's 40°):
    # one green component, two stems (the stalks put the most area over one spot). Flat
    # discs seen from straight above have no such peak: their area is even over the disc
    k = CameraIntrinsics(320, 240, 300.0, 300.0, 159.5, 119.5)
    mount = Pose(0.0, 0.0, 1.0, 0.0, 0.7, 0.0)
    x = 1.0 / math.tan(0.7)
    frame = render(base_pose(0.0), _stalk_plant(x, 0.06, CROP_RGB) +
                   _stalk_plant(x, -0.06, WEED_RGB), k=k, mount=mount)
    seg = ClassicalSegmenter()
    veg, _ = seg.masks(frame.rgb.astype(np.float32))
    import cv2
    assert cv2.connectedComponents(veg.astype(np.uint8))[0] == 2  # background + one blob
    insts = seg.segment(frame)
    assert len(insts) == 2
    assert sorted(i.sub_class for i in insts) == ["crop", "weed"]


def _plant_on_ground(x: float, core_cm2: float, core_m: float, skirt_cm2: float = 0.0,
                     skirt_m: float = 1.0) -> tuple[np.ndarray, np.ndarray]:
    """A plant's visible area placed on the ground, as step 3 sees it: points on a 2.5 mm grid
    around a stem at (x, 0) with areas of a dense core over the stem plus a broad skirt of
    leaves (isotropic Gaussians of the given total areas and widths)."""
    step = 0.0025
    g = np.arange(-0.3, 0.3 + 1e-9, step)
    gx, gy = np.meshgrid(g, g, indexing="ij")
    r2 = gx ** 2 + gy ** 2
    dens = sum(a * 1e-4 * np.exp(-r2 / (2 * s * s)) / (2 * math.pi * s * s)
               for a, s in ((core_cm2, core_m), (skirt_cm2, skirt_m)) if a > 0)
    area = dens * step ** 2
    keep = area > 1e-3 * area.max()
    return np.column_stack([gx[keep] + x, gy[keep]]), area[keep]


def test_a_smaller_plant_13_cm_from_a_larger_one_gets_a_stem_of_its_own() -> None:
    # maize seed 12's short tracks: a 30 cm² plant 13 cm from a 200 cm² one whose leaves reach
    # over it; smoothed at plant scale its density peak is only a shoulder of the neighbour's
    # (the old rule, local maxima of that smoothing alone, found one stem from 12 to 13 cm)
    big = _plant_on_ground(0.0, 100, 0.03, 100, 0.08)
    small = _plant_on_ground(0.13, 30, 0.02)
    xy = np.concatenate([big[0], small[0]])
    area = np.concatenate([big[1], small[1]])
    stems = stems_on_ground(xy, area, ClassicalConfig())
    assert len(stems) == 2
    assert sorted(stems[:, 0]) == pytest.approx([0.0, 0.13], abs=0.02)
    # one plant as large as both, with the same leaves: still one stem
    (stem,) = stems_on_ground(*_plant_on_ground(0.0, 130, 0.03, 100, 0.08), ClassicalConfig())
    assert stem == pytest.approx([0.0, 0.0], abs=0.01)


def test_a_large_plant_cut_by_the_border_keeps_its_leaves_so_its_neighbour_is_in_view() -> None:
    # strawberry seed 13 plants 131/132: a large plant cut by the image's right edge, a small
    # one ahead of it whose stem is nearer the large plant's outer leaves than the large
    # plant's own. The nearest stem gave the small plant those leaves up to the border, so
    # its mask never passed the field-of-view check; the density's valley keeps them home
    k = CameraIntrinsics(300, 240, 300.0, 300.0, 159.5, 119.5)
    mount = Pose(0.0, 0.0, 1.0, 0.0, 0.7, 0.0)
    big = [Stalk(1.1, -0.64, 0.01, 0.30), Disc(1.1, -0.64, 0.14, 0.18),
           Disc(1.1, -0.64, 0.1, 0.30)]
    small = [Stalk(1.3, -0.6, 0.008, 0.12), Disc(1.3, -0.6, 0.04, 0.10)]
    frame, inst = scene(base_pose(0.0), big + small, k=k, mount=mount)
    plant = np.array([0] + [1] * len(big) + [2] * len(small))[inst].ravel()
    masks = {int(np.bincount(plant[m.pixels]).argmax()): m
             for m in ClassicalSegmenter().segment(frame)}
    assert sorted(masks) == [1, 2]
    assert not in_view(masks[1].bbox(), k, 1)  # cut by the border
    assert in_view(masks[2].bbox(), k, 1)
    assert np.mean(plant[masks[2].pixels] == 2) > 0.9


def _blob(g: np.ndarray, centre: list[float], sigma: float, area_m2: float) -> np.ndarray:
    w = np.exp(-((g - centre) ** 2).sum(1) / (2 * sigma ** 2))
    return area_m2 * w / w.sum()


def test_a_leaf_tip_with_a_peak_of_its_own_stays_with_its_plant_and_the_small_plant_apart() -> None:
    # strawberry seed 7 plant 255's kind: a large plant (here 370 cm², its stem at 0) whose leaf
    # curls a quarter turn out to a denser tip 16 cm away; the straight line from tip to stem
    # crosses bare ground, so the tip passes as a stem, but along its leaf the density stays
    # above 90 % of the tip's peak and the tip holds under a tenth of the plant's area. A
    # small plant (40 cm²) 15 cm the other way has a valley between them: it stays apart
    g = np.mgrid[-0.3:0.3:0.002, -0.3:0.3:0.002].reshape(2, -1).T
    r, th = np.hypot(*g.T), np.arctan2(g[:, 1], g[:, 0])
    on_leaf = (r >= 0.03) & (r <= 0.16)
    leaf = np.where(on_leaf, np.exp(-((th - 1.6 * (r - 0.03) / 0.13) * r) ** 2 / 2e-4), 0.0)
    tip = [0.16 * np.cos(1.6), 0.16 * np.sin(1.6)]
    area = (_blob(g, [0.0, 0.0], 0.04, 0.03) + 0.006 * leaf / leaf.sum()
            + _blob(g, tip, 0.012, 0.001) + _blob(g, [0.0, -0.15], 0.02, 0.004))
    keep = area > 1e-9
    xy, area = g[keep], area[keep]
    cfg = ClassicalConfig()
    stems = stems_on_ground(xy, area, cfg)
    assert len(stems) == 3  # the tip is a peak prominent on the straight line
    lab = stem_basins(xy, area, stems, cfg)
    at = lambda p: lab[np.argmin(((xy - p) ** 2).sum(1))]  # noqa: E731
    assert at(tip) == at([0.0, 0.0]) != at([0.0, -0.15])
    assert area[lab == at([0.0, -0.15])].sum() == pytest.approx(0.004, rel=0.05)
    assert area[lab == at([0.0, 0.0])].sum() == pytest.approx(0.037, rel=0.05)


def test_sub_class_follows_the_crop_colour_of_the_frame_not_a_fixed_ratio() -> None:
    # the simulator's maize after its camera realism change: crop R/G 0.77, weeds 0.85 (both
    # above the old fixed 0.70, so every plant was a weed); the weed is yellower than the crop
    # in the same light, so it is told apart against the frame's own crop colour
    crop, weed = (92, 120, 66), (102, 120, 69)
    discs = [Disc(0.3 + 0.2 * (i % 3), -0.2 + 0.4 * (i // 3), 0.05, 0.2, weed if i == 4 else crop)
             for i in range(6)]
    seg = ClassicalSegmenter()
    insts = seg.segment(render(base_pose(0.0), discs))
    assert len(insts) == 6
    assert sorted(i.sub_class for i in insts) == ["crop"] * 5 + ["weed"]
    # a frame with too few plants to say what the crop looks like keeps the last frame's crop
    (alone,) = seg.segment(render(base_pose(0.0), [Disc(0.5, 0.0, 0.05, 0.2, weed)]))
    assert alone.sub_class == "weed"


def test_thin_blades_survive_and_specks_do_not() -> None:
    # a rice-like plant: twelve 1-px blades from one base (a 3×3 opening erased all of them),
    # and single green pixels on the soil (noise a plant mask must not keep)
    import cv2
    frame = render(base_pose(0.0), [])
    rgb = frame.rgb.copy()
    base = (80, 60)
    for a in np.linspace(0.0, 2 * math.pi, 12, endpoint=False):
        tip = (int(80 + 12 * math.cos(a)), int(60 + 12 * math.sin(a)))
        cv2.line(rgb, base, tip, CROP_RGB, thickness=1)
    blade = (rgb == CROP_RGB).all(axis=2)
    for u, v in [(10, 10), (150, 12), (12, 110), (148, 108)]:
        rgb[v, u] = CROP_RGB
    seg = ClassicalSegmenter()
    veg, _ = seg.masks(rgb.astype(np.float32))
    assert (veg & blade).sum() >= 0.9 * blade.sum()
    assert not (veg & ~blade).any()
    insts = seg.segment(replace(frame, rgb=rgb))
    assert len(insts) == 1 and len(insts[0].pixels) >= 0.9 * blade.sum()


ROW = [Disc(1.0 + 0.3 * i, 0.1 * (-1) ** i, 0.05 + 0.01 * (i % 3), 0.2) for i in range(6)]
XS = np.arange(0.0, 2.6, 0.04)  # 4 cm per frame: a plant crosses the footprint in ~24


@pytest.fixture(scope="module")
def drive() -> list:
    """The drive over ROW rendered and segmented once, for every criterion."""
    seg = ClassicalSegmenter()
    out = []
    for x in XS:
        pose = base_pose(float(x))
        frame = render(pose, ROW)
        out.append((pose, frame, seg.segment(frame)))
    return out


def _count(drive: list, criterion: str, skip: int = 1, min_matches: int = 10) -> int:
    tr = Tracker(TrackerConfig(criterion=criterion, min_matches=min_matches), K, E)
    for n, (pose, frame, insts) in enumerate(drive[::skip]):
        tr.update(n, pose, frame_detections(frame, insts, pose, E, tr,
                                            FilterConfig(max_depth_m=2.0)))
    tr.close()
    return len(tr.counted())


@pytest.mark.parametrize("criterion", CRITERIA)
def test_every_plant_of_a_drive_is_counted_once(drive: list, criterion: str) -> None:
    assert _count(drive, criterion) == 6


@pytest.mark.parametrize("criterion", ["iou_reprojection", "dynamic_radius_reprojection"])
def test_reprojection_keeps_counting_over_five_frame_skips(drive: list, criterion: str) -> None:
    # 20 cm between processed frames: more than a plant's size, so only reprojection matches
    assert _count(drive, criterion, skip=5, min_matches=3) == 6
    plain = criterion.replace("_reprojection", "")
    assert _count(drive, plain, skip=5, min_matches=3) != 6


@pytest.mark.parametrize("criterion", ["iou_reprojection", "dynamic_radius_reprojection"])
def test_reprojection_moves_masks_with_odometry_not_a_jumping_pose(drive: list,
                                                                   criterion: str) -> None:
    # fusion's pose jumps sideways between frames (GNSS corrections: 4 px median, 11 px p90
    # between maize frames) while wheel odometry is smooth; reprojection moves the masks with
    # the odometry (seed 002 eq. 7's W), the world positions still come from the pose
    def count(odometry: bool) -> int:
        tr = Tracker(TrackerConfig(criterion=criterion, min_matches=3), K, E)
        for n, (odom, frame, insts) in enumerate(drive[::5]):
            pose = base_pose(float(odom[0, 3]), 0.08 * (-1) ** n)
            dets = frame_detections(frame, insts, pose, E, tr, FilterConfig(max_depth_m=2.0))
            for d in dets:
                d.motion_base = odom if odometry else None
            tr.update(n, pose, dets, odom if odometry else None)
        tr.close()
        return len(tr.counted())

    assert count(odometry=True) == 6
    assert count(odometry=False) != 6


def _det(u: float, v: float, r: float = 6.0) -> Detection:
    vv, uu = np.mgrid[0:K.height, 0:K.width]
    pix = np.flatnonzero((np.hypot(uu - u, vv - v) <= r).reshape(-1)).astype(np.int64)
    return Detection(Instance(pix, K.width, "plant", "crop"), 0, np.ones(len(pix)), 0.0, 100.0,
                     np.zeros(3), np.eye(4))


@pytest.mark.parametrize("criterion", ["iou", "dynamic_radius"])
def test_counter_on_a_scripted_sequence_with_an_object_leaving_and_reentering(criterion: str
                                                                              ) -> None:
    tr = Tracker(TrackerConfig(criterion=criterion), K, E)
    # A: 12 frames, missed for 3 (< α = 5), 6 more → one tracklet of 18, counted once.
    # B: 12 frames, out of view for 7 (≥ α), back for 12 → a second tracklet: counted twice.
    # C: 6 frames only → fewer than 10 matches, never counted.
    ended = []
    for n in range(40):
        dets = []
        if n < 12 or 15 <= n < 21:
            dets.append(_det(40, 20 + n))  # 4 px on after the gap
        if n < 12 or 19 <= n < 31:
            dets.append(_det(120, 20 + 2 * (n % 19)))
        if 30 <= n < 36:
            dets.append(_det(80, 30 + 2 * n - 60))
        ended += tr.update(n, np.eye(4), dets)
    ended += tr.close()
    lengths = sorted(len(t.detections) for t in ended)
    assert lengths == [12, 12, 18]
    assert len(tr.counted()) == 3 and len(tr.finished) == 4


def _bar(u0: int, v0: int, u1: int, v1: int, along_m: float) -> Detection:
    vv, uu = np.mgrid[v0:v1 + 1, u0:u1 + 1]
    pix = np.sort((vv * K.width + uu).ravel()).astype(np.int64)
    return Detection(Instance(pix, K.width, "plant", "crop"), 0, np.ones(len(pix)), 0.0, 100.0,
                     np.zeros(3), np.eye(4), base_xyz=np.array([along_m, 0.0, 0.0]))


def _merged_run(b_along_m: float) -> Tracker:
    """Two plants of a row (A upright, B across below it, 12 cm apart unless told) with masks
    of their own in frames 0 and 4 and one merged mask in frames 1–3, while a third plant C
    enters the view inside B's radius; the camera stands still, five-frame skips' 3 matches."""
    tr = Tracker(TrackerConfig("dynamic_radius_reprojection", min_matches=3), K, E)
    for n in range(5):
        a, b = _bar(50, 20, 59, 69, 0.30), _bar(40, 72, 79, 81, b_along_m)
        if n in (0, 4):
            dets = [a, b]
        else:  # A's bar reaching down to B's, and B's: one mask
            down = _bar(50, 20, 59, 71, 0.30)
            merged = np.union1d(down.instance.pixels, b.instance.pixels)
            dets = [replace(down, instance=replace(down.instance, pixels=merged))]
        if n > 0:
            dets.append(_bar(64, 86, 71, 93, 0.10))
        tr.update(n, np.eye(4), dets)
    tr.close()
    return tr


def _along_of(t: Tracklet) -> list[float]:
    return [float(d.base_xyz[0]) for d in t.detections]


def test_a_plant_merged_into_its_neighbours_mask_takes_no_new_plants_mask() -> None:
    # the segmenter merges a plant with its neighbour in some frames (maize seed 12 plant
    # 1012); its tracklet took a new plant's mask inside its radius meanwhile, and the new
    # plant had no tracklet of its own. Now B is seen in the merge's first frame (then A's
    # moved mask holds B's too) and keeps its own masks; C gets its tracklet
    tr = _merged_run(0.18)
    lives = sorted(_along_of(t) for t in tr.finished)
    assert lives == [[0.1] * 4, [0.18, 0.18], [0.3] * 5]
    b = next(t for t in tr.finished if t.detections[0].base_xyz[0] == 0.18)
    assert b.hidden == 1 and not tr.counts(b)  # 2 masks of the 3 skips ask for
    assert Tracker(replace(tr.cfg, merged_counts=True), K, E).counts(b)
    # two pieces of one plant (4 cm apart along the row, splits.py's case) are not two plants
    assert all(t.hidden == 0 for t in _merged_run(0.26).finished)


def test_masks_touching_the_border_are_not_in_view() -> None:
    tr = Tracker(TrackerConfig(), K, E)
    assert tr.in_fov(_det(80, 60).instance)
    assert not tr.in_fov(_det(3, 60).instance)
    assert not tr.in_fov(_det(80, K.height - 4).instance)


def test_monitoring_pipeline_publishes_each_counted_plant_once(drive: list) -> None:
    from agrihil.config import load_vehicle
    from agrihil.messages import PoseEstimate, quat_from_rpy
    from agrihil.perception.monitoring.component import PLANTS_TOPIC, MonitoringComponent
    from agrihil.stack import build_pipelines

    root = Path(__file__).resolve().parents[1]
    built = build_pipelines(["monitoring"], load_vehicle(root / "configs" / "rice_weeder.yaml"),
                            fusion=lambda v: [])
    assert [type(c) for c in built] == [MonitoringComponent] and built[0].camera == "camera"
    comp = MonitoringComponent("camera", filters=FilterConfig(max_depth_m=2.0))
    out: list = []
    comp.publish = lambda topic, msg: out.append((topic, msg))  # type: ignore[method-assign]
    comp.now_ns = lambda: 0  # type: ignore[method-assign]
    comp._on_frame(replace(drive[0][1], stamp_ns=1))  # before any pose: skipped, counted
    for n, (pose, frame, _) in enumerate(drive):
        t = (n + 1) * 100_000_000
        comp._on_pose(PoseEstimate(t, "world", "base_link", tuple(pose[:3, 3]),
                                   quat_from_rpy(0.0, 0.0, 0.0)))
        comp._on_frame(replace(frame, stamp_ns=t))
    comp.on_stop()
    pts = np.concatenate([m.points for topic, m in out if topic == PLANTS_TOPIC])
    assert comp.counts["no_pose"] == 1 and len(pts) == 6
    for d in ROW:
        assert np.min(np.hypot(pts[:, 0] - d.x, pts[:, 1] - d.y)) < 0.02
    areas = np.concatenate([m.intensities for topic, m in out if topic == PLANTS_TOPIC])
    assert sorted(areas) == pytest.approx(sorted(math.pi * d.radius ** 2 for d in ROW), rel=0.08)


def test_monitoring_pipeline_waits_for_a_pose_that_lags_its_frames(drive: list) -> None:
    # fusion's pose lags real time by its reorder queue (0.15 s): each pose arrives two frames
    # (0.2 s) after the frame of its time; frames wait for it instead of being dropped or
    # measured with the last, stale pose
    from agrihil.messages import PoseEstimate, quat_from_rpy
    from agrihil.perception.monitoring.component import PLANTS_TOPIC, MonitoringComponent

    comp = MonitoringComponent("camera", filters=FilterConfig(max_depth_m=2.0))
    out: list = []
    comp.publish = lambda topic, msg: out.append((topic, msg))  # type: ignore[method-assign]
    comp.now_ns = lambda: 0  # type: ignore[method-assign]
    stamps = [(n + 1) * 100_000_000 for n in range(len(drive))]
    poses = [PoseEstimate(t, "world", "base_link", tuple(p[:3, 3]), quat_from_rpy(0.0, 0.0, 0.0))
             for t, (p, _, _) in zip(stamps, drive)]
    for n, (t, (_, frame, _)) in enumerate(zip(stamps, drive)):
        comp._on_frame(replace(frame, stamp_ns=t, recv_ns=t))
        if n >= 2:
            comp._on_pose(poses[n - 2])
    for p in poses[-2:]:
        comp._on_pose(p)
    comp.on_stop()
    assert comp.counts["no_pose"] == 0 and comp.frames == len(drive)
    pts = np.concatenate([m.points for topic, m in out if topic == PLANTS_TOPIC])
    assert len(pts) == 6
    for d in ROW:
        assert np.min(np.hypot(pts[:, 0] - d.x, pts[:, 1] - d.y)) < 0.02


def _live_count(drive: list, odometry: bool) -> tuple[int, dict]:
    """The live component over every 5th frame of the drive, fusion's pose jumping ±8 cm
    sideways between frames, with or without a smooth /odom beside it."""
    from agrihil.messages import Odometry, PoseEstimate, quat_from_rpy
    from agrihil.perception.monitoring.component import PLANTS_TOPIC, MonitoringComponent

    comp = MonitoringComponent("camera", filters=FilterConfig(max_depth_m=2.0),
                               tracker=TrackerConfig("dynamic_radius_reprojection", min_matches=3))
    out: list = []
    comp.publish = lambda topic, msg: out.append((topic, msg))  # type: ignore[method-assign]
    comp.now_ns = lambda: 0  # type: ignore[method-assign]
    comp.report = lambda *a, **k: None  # type: ignore[method-assign]
    for n, (odom, frame, _) in enumerate(drive[::5]):
        t = (n + 1) * 100_000_000
        x = float(odom[0, 3])
        comp._on_pose(PoseEstimate(t, "world", "base_link", (x, 0.08 * (-1) ** n, 0.0),
                                   quat_from_rpy(0.0, 0.0, 0.0)))
        if odometry:
            comp._on_odom(Odometry(t, x, 0.0, 0.0, 0.4, 0.0))
        comp._on_frame(replace(frame, stamp_ns=t, recv_ns=t))
    comp.on_stop()
    return sum(len(m.points) for topic, m in out if topic == PLANTS_TOPIC), comp.counts


def test_monitoring_pipeline_reprojects_with_wheel_odometry_when_the_vehicle_has_it(
        drive: list) -> None:
    # the live twin of test_reprojection_moves_masks_with_odometry_not_a_jumping_pose: /odom
    # moves the masks, so the jumping pose no longer splits tracklets; without /odom the
    # component falls back to the pose (and counts wrong, as the offline tracker does)
    with_odom, counts = _live_count(drive, odometry=True)
    assert with_odom == 6 and counts["no_odom"] == 0 and counts["no_pose"] == 0
    without, counts = _live_count(drive, odometry=False)
    assert without != 6 and counts["no_pose"] == 0
