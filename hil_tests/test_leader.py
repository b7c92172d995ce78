"""Seed 004's leader pipeline on hand-made frames: positioning, the depth detector, the track,
the lost leader and the component's topics."""

from __future__ import annotations

import math

import numpy as np
import pytest

from agrihil.fusion.depth_cloud import base_rays
from agrihil.messages import (LeaderEstimate, PointCloud, Pose, PoseEstimate,
                              RgbdFrame, camera_optical_to_base, quat_from_rpy)
from agrihil.perception.leader.depth_detector import (DepthDetector, _percentile_sorted,
                                                      _sorted_by_group, _strip_means)
from agrihil.perception.leader.detector import CAB_WINDOW, TRACTOR, Detection
from agrihil.perception.leader.estimator import LeaderEstimator
from agrihil.perception.leader.positioning import locate, robust_depth
from agrihil.perception.leader.track import LeaderTrack
from agrihil.runtime import Runtime
from hil_tests.leader_fixtures import INTR, MOUNT, frame, scene, stereo


# --------------------------------------------------------------------------- positioning


def test_positioning_on_a_box_over_a_known_depth_plane() -> None:
    """A fronto-parallel plane 8 m deep behind a box, background 30 m, holes and outliers:
    the box centre's ray at 8 m, through the mount, is where the leader is."""
    rng = np.random.default_rng(1)
    depth = np.full((INTR.height, INTR.width), 30.0, np.float32)
    box = Detection(300, 120, 372, 170, 1.0)
    depth[120:170, 300:372] = 8.0
    holes = rng.random(depth.shape) < 0.1
    depth[holes] = np.nan
    depth[130:133, 330:334] = 2.0  # a bird in front of the window
    pos = locate(depth, box, INTR, MOUNT)
    assert pos is not None
    uc, vc = box.centre
    ray = np.array([(uc - 0.5 - INTR.cx) / INTR.fx, (vc - 0.5 - INTR.cy) / INTR.fy, 1.0])
    truth = (camera_optical_to_base(MOUNT) @ np.append(ray * 8.0, 1.0))[:3]
    assert pos.depth_m == pytest.approx(8.0, abs=1e-5)
    np.testing.assert_allclose(pos.base, truth, atol=2e-3)
    assert pos.base[0] > 10.5  # 8 m of optical depth ahead of a camera 2.9 m ahead of base_link


def test_robust_depth_undoes_the_disparity_steps_a_median_snaps_to() -> None:
    """At 10 m an OAK's depth comes in 0.36 m steps; the median lands on one, the inverse-depth
    mean of the inliers averages across them."""
    rng = np.random.default_rng(2)
    z_true = 10.3
    z = stereo(np.full(800, z_true), rng)
    med = float(np.median(z))
    est, n = robust_depth(z)
    assert n > 700
    assert abs(est - z_true) < 0.05
    assert abs(est - z_true) < abs(med - z_true)


def test_positioning_needs_depth_in_the_box() -> None:
    depth = np.full((INTR.height, INTR.width), np.nan, np.float32)
    assert locate(depth, Detection(300, 120, 372, 170, 1.0), INTR, MOUNT) is None


# --------------------------------------------------------------------------- depth detector


def test_depth_detector_picks_the_nearest_large_object_not_the_post() -> None:
    depth = scene()
    dets = DepthDetector().detect(frame(depth))
    labels = [d.label for d in dets]
    assert labels == [CAB_WINDOW, TRACTOR]
    pos = locate(depth, dets[0], INTR, MOUNT)
    assert pos is not None
    assert pos.base[0] == pytest.approx(10.0, abs=0.03)
    assert pos.base[1] == pytest.approx(0.3, abs=0.05)
    assert 1.5 < pos.base[2] < 2.45  # the upper rear face, where the window is


def test_depth_detector_reads_a_turned_leaders_heading_from_its_rear_face() -> None:
    for deg in (0.0, 20.0, -30.0):
        depth = scene(leader_x=9.0, leader_y=0.0, post=False, yaw=math.radians(deg))
        dets = DepthDetector().detect(frame(depth))
        assert dets[0].label == CAB_WINDOW and dets[0].yaw_rad is not None
        assert math.degrees(dets[0].yaw_rad) == pytest.approx(deg, abs=1.0)
        pos = locate(depth, dets[0], INTR, MOUNT)
        # the face's centre from its points in plan view; the box's centre ray missed a
        # turned face's centre by perspective (its near half spans more pixels): 0.10 m at 30°
        off = math.hypot(pos.base[0] - 9.0, pos.base[1]) if pos is not None else math.inf
        assert off < 0.02


def test_depth_detector_finds_a_turned_cabs_centre_with_its_side_in_view() -> None:
    """A leader turned 30° either way shows a side face beside its rear (the S-curve's
    case): the side is cut off, the heading read from the rear alone and the centre taken
    on the face, not by the box's centre ray (which, with the side left in, missed the centre
    by 0.13–0.27 m and read the heading up to 11° short)."""
    for deg in (30.0, -30.0, 35.0):
        depth = scene(leader_x=8.0, leader_y=0.5 * math.copysign(1, deg), post=False,
                      yaw=math.radians(deg), side_m=1.5)
        dets = DepthDetector().detect(frame(depth))
        assert dets[0].label == CAB_WINDOW and dets[0].yaw_rad is not None
        assert math.degrees(dets[0].yaw_rad) == pytest.approx(deg, abs=3.0)
        pos = locate(depth, dets[0], INTR, MOUNT)
        assert pos is not None
        assert math.hypot(pos.base[0] - 8.0, pos.base[1] - 0.5 * math.copysign(1, deg)) < 0.03


def test_depth_detector_sees_nothing_in_an_empty_corridor() -> None:
    rays, o = base_rays(INTR, MOUNT)
    with np.errstate(divide="ignore", invalid="ignore"):
        t = -o[2] / rays[2].astype(np.float64)
    depth = np.where(t > 0, t, np.nan).reshape(INTR.height, INTR.width)
    assert DepthDetector().detect(frame(depth)) == []


def test_depth_detectors_percentiles_and_strip_means_are_numpys() -> None:
    """The detector's sorted-array percentiles are np.percentile's to the bit (value and
    dtype, float and integer inputs, scalar and paired q); its strip means are np.median's
    and np.mean's per strip (float64 sums instead of float32 ones: within 1e-6); its group
    sort is np.lexsort's."""
    rng = np.random.default_rng(3)
    for n in (1, 2, 7, 100, 2501):
        for a in ((rng.normal(size=n) * 5).astype(np.float32), rng.integers(0, 640, n)):
            for q in (5, 99, (2, 98), (0.0, 100.0), (1.0, 99.0)):
                got, want = _percentile_sorted(np.sort(a), q), np.percentile(a, q)
                assert np.asarray(got).dtype == np.asarray(want).dtype
                assert np.array_equal(got, want), (n, q)
    x = np.round(rng.normal(8.0, 0.5, 3000) / 0.15).astype(np.float32) * np.float32(0.15)
    y = rng.normal(0.0, 1.0, 3000).astype(np.float32)
    k = rng.integers(0, 15, 3000)  # strip 15 left empty
    xm, ym = _strip_means(x, y, k, np.bincount(k, minlength=16))
    for i in range(15):
        xi, yi = x[k == i], y[k == i]
        near = np.abs(xi - np.median(xi)) < 0.4
        assert xm[i] == pytest.approx(float(xi[near].mean()), abs=1e-6)
        assert ym[i] == pytest.approx(float(yi[near].mean()), abs=1e-6)
    assert np.isnan(xm[15]) and np.isnan(ym[15])
    signed = np.concatenate([x - 8.0, y * 1e-20]).astype(np.float32)  # both signs, tiny ones
    groups = rng.integers(0, 16, len(signed))
    assert np.array_equal(_sorted_by_group(signed, groups), signed[np.lexsort((signed, groups))])


# --------------------------------------------------------------------------- track


def test_track_gives_heading_and_speed_of_a_straight_constant_speed_leader() -> None:
    """The leader drives at 0.88 m/s on a 30° course; measurements carry stereo-like noise."""
    rng = np.random.default_rng(3)
    tr = LeaderTrack()
    heading, v = math.radians(30.0), 0.88
    for k in range(300):  # 10 s at 30 fps
        t = k / 30
        p = np.array([5.0, 2.0]) + v * t * np.array([math.cos(heading), math.sin(heading)])
        tr.update(int(t * 1e9), p + rng.normal(0.0, 0.05, 2), 10.0, heading)
    assert tr.speed() == pytest.approx(v, abs=0.03)
    assert tr.heading == pytest.approx(heading, abs=math.radians(2.0))
    pts, times = tr.path()
    assert np.all(np.diff(times) > 0)
    gaps = np.hypot(*np.diff(pts[:, :2], axis=0).T)
    assert gaps.min() >= 0.2 and gaps.max() < 0.5
    assert np.all(pts[:, 2] == 0)


def test_track_rejects_a_jump_and_restarts_after_repeated_ones() -> None:
    tr = LeaderTrack()
    for k in range(30):
        tr.update(k * 33_000_000, np.array([10.0, 0.0]), 10.0, 0.0)
    assert not tr.update(30 * 33_000_000, np.array([14.0, 3.0]), 10.0, 0.0)
    assert tr.stats.rejected == 1
    for k in range(31, 36):
        tr.update(k * 33_000_000, np.array([14.0, 3.0]), 10.0, 0.0)
    assert tr.stats.resets == 1
    assert tr.x is not None and tr.x[0] == pytest.approx(14.0)


class _Scripted:
    """A detector that sees the leader in the first ``n`` frames only."""

    name = "scripted"

    def __init__(self, n: int) -> None:
        self.n, self.k = n, 0

    def detect(self, frame: RgbdFrame) -> list[Detection]:
        self.k += 1
        return [Detection(300, 120, 372, 170, 1.0)] if self.k <= self.n else []


def test_a_lost_leader_stays_undetected_with_seconds_since_seen_counting() -> None:
    depth = np.full((INTR.height, INTR.width), 8.0, np.float32)
    est = LeaderEstimator(_Scripted(10), MOUNT)
    out = [est.process(frame(depth, int(k * 1e8)), Pose()).estimate for k in range(45)]
    assert all(e.detected for e in out[:10])
    lost = out[10:]
    assert not any(e.detected for e in lost)
    since = [e.seconds_since_seen for e in lost]
    assert since == pytest.approx([0.1 * (k + 1) for k in range(len(lost))])
    assert math.isfinite(lost[0].position[0])  # coasting on the track's prediction
    assert math.isnan(lost[-1].position[0])  # beyond lost_after_s: no position


# --------------------------------------------------------------------------- component


def test_leader_pipeline_publishes_estimates_and_the_world_path() -> None:
    """The registered pipeline on the bus: the follower drives east at 1 m/s, the leader 10 m
    ahead at the same speed; /leader holds x ≈ 10, /leader/path the world track."""
    from agrihil.config import load_vehicle
    from agrihil.perception.leader.component import LeaderComponent
    from agrihil.stack import PIPELINES
    from hil_tests.conftest import ROOT

    vehicle = load_vehicle(ROOT / "configs" / "follower_tractor.yaml")
    comps = PIPELINES["leader"][2](vehicle)
    assert [type(c) for c in comps] == [LeaderComponent]
    comp = comps[0]
    assert comp.rgbd_topic == "/fusion/sync/camera/rgbd"
    got: dict[str, list] = {"/leader": [], "/leader/path": []}
    rt = Runtime("lockstep")
    rt.add(comp)
    rt.start()
    for topic in got:
        rt.bus.subscribe(topic, got[topic].append)
    depth = scene(leader_x=10.0 - 0.55, leader_y=0.0, post=False)
    for k in range(40):
        t_ns = int(k * 1e8)
        pose = PoseEstimate(t_ns, "world", "base_link", (k * 0.1, 0.0, 0.0),
                            quat_from_rpy(0.0, 0.0, 0.0), linear_velocity=(1.0, 0.0, 0.0),
                            angular_velocity=(0.0, 0.0, 0.0))
        rt.bus.publish("/fusion/pose", pose)
        rt.bus.publish(comp.rgbd_topic, frame(depth, t_ns))
        rt.run_until(t_ns)
    rt.stop()
    est: list[LeaderEstimate] = got["/leader"]
    assert len(est) == 40 and all(e.detected for e in est)
    assert est[-1].position[0] == pytest.approx(9.45, abs=0.05)
    assert est[-1].speed_mps == pytest.approx(1.0, abs=0.1)
    assert abs(est[-1].heading_rad) < math.radians(5)
    path: PointCloud = got["/leader/path"][-1]
    assert path.frame_id == "world" and path.points.dtype == np.float32
    assert path.times_ns is not None and len(path.times_ns) == len(path.points) >= 10
    assert path.points[-1, 0] == pytest.approx(3.9 + 9.45, abs=0.25)  # ≤ one crumb behind
