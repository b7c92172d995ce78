"""Seed 001's LiDAR rows, step by step, on hand-made scan lines."""

from __future__ import annotations

import math

import numpy as np
import pytest

from agrihil.messages import DiagnosticLevel, PointCloud, Pose, PoseEstimate, quat_from_rpy
from agrihil.perception.rows_lidar import (
    POSE_TOPIC,
    LidarRowDetector,
    LidarRowsComponent,
    LidarRowsConfig,
    Mount,
    centre_points,
    keep_rows,
    row_labels,
    smoothed_roll,
    t_lidar,
    z_threshold,
)
from agrihil.runtime import Runtime

SEED_RIG = Mount(h_l_m=1.22, alpha_rad=math.radians(54.5))  # seed 001 §3
SCAN_AHEAD = 0.45 + SEED_RIG.l_x()  # mount x + L_X: where the scan line lies in base_link


def test_eq9_gives_the_seeds_t_lidar_for_its_rig():
    """Seed 001 §3: θ ∈ [10°, 12°], H_l = 1220 mm, w_l = 0.75, 300 mm rows → T_lidar 23.54–23.65."""
    assert t_lidar(LidarRowsConfig(fov_half_deg=10.0), SEED_RIG) == pytest.approx(23.65, abs=0.01)
    assert t_lidar(LidarRowsConfig(fov_half_deg=12.0), SEED_RIG) == pytest.approx(23.54, abs=0.01)
    assert SEED_RIG.l_x() == pytest.approx(0.871, abs=0.001)  # eq. 5: H_l·tan β


def test_eq6_weights_the_newest_roll_most_over_ten_terms():
    hist = [0.0] * 9 + [1.0]  # newest last
    assert smoothed_roll(hist, 0.5, 10) == pytest.approx(0.5)
    assert smoothed_roll([1.0] + [0.0] * 9, 0.5, 10) == pytest.approx(0.5 ** 10)
    assert smoothed_roll([1.0] * 20, 0.5, 10) == pytest.approx(1 - 0.5 ** 10)  # ten terms only


def _scan(x: float, rows: dict[float, bool], *, roll_deg: float = 0.0, plant_h: float = 0.10,
          half_w: float = 0.04, y_span: float = 0.4, weeds: tuple[float, ...] = ()) -> np.ndarray:
    """One scan line in the world at forward position x: ground z = y·tan(roll) (the vehicle
    rolls with the ground), plants of height ``plant_h`` where ``rows`` says a plant stands."""
    y = np.arange(-y_span, y_span, 0.0095)  # ~URG-04LX step on the ground for the seed's rig
    z = y * math.tan(math.radians(roll_deg))
    for y0, present in rows.items():
        if present:
            z = np.where(np.abs(y - y0) < half_w, z + plant_h, z)
    for yw in weeds:
        z = np.where(np.abs(y - yw) < 0.02, z + plant_h, z)
    return np.column_stack([np.full(len(y), x), y, z])


def _pose(x: float, roll_deg: float = 0.0) -> Pose:
    return Pose(x, 0.0, 0.0, math.radians(roll_deg), 0.0, 0.0)


def test_a_roll_of_8_degrees_raises_the_threshold_so_the_high_ground_is_not_a_plant():
    """Eqs. 5–8: on ground tilted 8° the variable threshold keeps the uphill ground out of the
    non-ground points; the fixed threshold (Fig. 6's comparison) takes it for plants."""
    cfgs = {m: LidarRowsConfig(mode=m) for m in ("variable", "fixed")}
    got = {}
    for mode, cfg in cfgs.items():
        det = LidarRowDetector(SEED_RIG, cfg)
        for i in range(12):  # the smoothing model fills up with the 8° roll
            x = 0.03 * i
            r = det.add_scan(i, _scan(x + SCAN_AHEAD, {-0.15: True, 0.15: True}, roll_deg=8.0,
                                               plant_h=0.15),
                             _pose(x, 8.0))
        got[mode] = r
    v = got["variable"]
    assert v.roll_pred_rad == pytest.approx(math.radians(8.0) * (1 - 0.5 ** 10))
    assert v.z_chai_m == pytest.approx(SEED_RIG.l_y(math.radians(12)) * math.tan(math.radians(8)),
                                       rel=1e-3)
    plants_only = 2 * len(np.arange(-0.04, 0.04, 0.0095))  # points on the two plants, at most
    assert v.non_ground_count <= plants_only
    assert got["fixed"].non_ground_count > plants_only + 5  # uphill ground counted as plant
    assert sorted(round(c[1], 2) for c in v.centres) == [-0.15, 0.15]


def test_centre_points_split_classes_at_the_t_lidar_width():
    y = np.array([-0.17, -0.15, -0.13, 0.13, 0.15, 0.17])
    c = centre_points(y, np.zeros(6), 0.225)
    assert c[:, 1].tolist() == pytest.approx([-0.15, 0.15])
    near = centre_points(np.r_[y[:3], -0.05], np.zeros(4), 0.225)  # a weed 8 cm off the row
    assert near[:, 1].tolist() == pytest.approx([-0.11])  # the seed's classes merge it
    apart = centre_points(np.r_[y[:3], -0.05], np.zeros(4), 0.225, gap_m=0.05)
    assert apart[:, 1].tolist() == pytest.approx([-0.15, -0.05])
    one = centre_points(np.array([0.01, 0.05]), np.zeros(2), 0.225)  # a single class: its midpoint
    assert one[:, 1].tolist() == pytest.approx([0.03])


def test_eq11_labels_rows_either_side_of_the_path_and_strips_between():
    codes = row_labels(np.array([0.15, -0.15, 0.45, 0.0, 0.14]), 0.30, 0.0, gate_m=0.1125)
    assert codes.tolist() == [0, -2, 2, -1, 0]  # row 0 left, row −1 right, row 1, strip, row 0


def test_t_number_drops_a_weed_class_and_keeps_both_rows():
    codes = np.array([0] * 30 + [-2] * 24 + [2] * 3 + [-1] * 2)
    assert keep_rows(codes, 0.5) == {0, -1}
    assert keep_rows(codes, 1.0) == {0, -1}  # the weed classes lower the seed's mean enough
    assert keep_rows(np.array([0] * 30 + [-2] * 24), 1.0) == {0}  # why the default is 0.5


def _drive(det: LidarRowDetector, n: int, step: float, rows_at: dict[float, object],
           weeds: tuple[float, ...] = (), weeds_x: tuple[float, float] = (0.0, 0.0)) -> list:
    out = []
    for i in range(n):
        x = step * i
        xs = x + SCAN_AHEAD
        present = {y0: f(xs) if callable(f) else bool(f) for y0, f in rows_at.items()}
        plants = {y0: p and (xs % 0.14) < 0.08 for y0, p in present.items()}  # 14 cm spacing
        w = weeds if weeds_x[0] <= xs < weeds_x[1] else ()
        out.append(det.add_scan(i * 100_000_000, _scan(xs, plants, weeds=w), _pose(x)))
    return out


def test_a_row_with_a_50cm_gap_is_still_found_at_its_place():
    det = LidarRowDetector(SEED_RIG)
    gap = lambda xs: not (2.0 <= xs < 2.5)  # noqa: E731 — the left row is missing for 50 cm
    results = _drive(det, 100, 0.03, {0.15: gap, -0.15: True})
    inside = [r.estimate for r in results if 2.0 <= 0.03 * results.index(r) + SCAN_AHEAD < 2.5]
    assert inside and all(e.valid for e in inside)
    for e in inside + [results[-1].estimate]:
        ys = sorted(r.point[1] for r in e.rows)
        assert ys == pytest.approx([-0.15, 0.15], abs=0.01)
        assert e.lateral_offset_m == pytest.approx(0.0, abs=0.01)
        assert abs(e.heading_error_rad) < math.radians(0.5)


def test_a_weed_cluster_between_the_rows_does_not_move_them():
    """A 40 cm patch of weeds as tall as the rice, 6 cm off the right row's edge."""
    det = LidarRowDetector(SEED_RIG)
    results = _drive(det, 80, 0.03, {0.15: True, -0.15: True}, weeds=(-0.03,),
                     weeds_x=(2.0, 2.4))
    assert any(len(r.centres) == 3 for r in results)  # the weed was a class of its own
    e = results[-1].estimate
    assert e.valid and len(e.rows) == 2
    assert sorted(r.point[1] for r in e.rows) == pytest.approx([-0.15, 0.15], abs=0.01)


def test_z_threshold_is_the_ground_mean_plus_z_chai_plus_pth():
    z = np.r_[np.zeros(90), np.full(10, 0.2)]  # 10 % plants
    assert z_threshold(z, 0.01, 0.03) == pytest.approx(0.04)


def test_a_lidar_that_never_sees_ground_gives_invalid_estimates_and_a_reason():
    """Pitched up (every return far above the ground): valid=false, reason in /diagnostics."""
    rt = Runtime("lockstep")
    comp = rt.add(LidarRowsComponent(Pose(0.45, 0, 1.22, 0, math.radians(54.5), 0)))
    got, diags = [], []
    rt.bus.subscribe("/rows/lidar", got.append)
    rt.bus.subscribe("/diagnostics", diags.append)
    rt.start()
    for i in range(5):
        t = (i + 1) * 100_000_000
        rt.bus.publish(POSE_TOPIC, PoseEstimate(t - 50_000_000, "world", "base_link",
                                                (0.0, 0.0, 0.0), quat_from_rpy(0, 0, 0)))
        rt.bus.publish(POSE_TOPIC, PoseEstimate(t + 50_000_000, "world", "base_link",
                                                (0.0, 0.0, 0.0), quat_from_rpy(0, 0, 0)))
        wall = np.column_stack([np.full(50, 3.0), np.linspace(-1, 1, 50), np.full(50, 2.0)])
        rt.bus.publish("/fusion/lidar_cloud", PointCloud(t, "world", wall.astype(np.float32)))
        rt.run_until(t + 10_000_000)
    assert len(got) == 5 and not any(e.valid for e in got)
    warn = [d for d in diags if d.name == "rows_lidar"]
    assert warn and warn[0].level == DiagnosticLevel.WARN and "no ground" in warn[0].message
    assert comp.failed == 5


def test_a_scan_lost_on_the_wire_is_not_a_pose_jump():
    """At 1 m/s a lost scan doubles the travel between two scans (10 → 20 cm): the travel is
    checked against the velocity over the scans' stamps, so only a real jump restarts."""
    det = LidarRowDetector(SEED_RIG)
    rows = {0.15: True, -0.15: True}
    for i in [*range(10), *range(11, 20), *range(22, 30)]:  # scans 10, 20 and 21 lost
        x = 0.1 * i
        det.add_scan(i * 100_000_000, _scan(x + SCAN_AHEAD, rows), _pose(x))
    assert det.resets == 0
    det.add_scan(30 * 100_000_000, _scan(3.0 + SCAN_AHEAD, rows), _pose(3.0 + 0.08))  # 8 cm jump
    assert det.resets == 1


def test_the_lane_locks_from_the_first_trusted_pose_while_the_vehicle_stands():
    """Fusion's first poses are untrusted and off (here 0.4 m and 0.3 rad: no heading yet); the
    scans placed with them are skipped, and from the first trusted pose the standing vehicle
    gets the lane it stands in (rows at ±15 cm), not a line fitted along its scan lines."""
    rt = Runtime("lockstep")
    rt.add(LidarRowsComponent(Pose(0.45, 0, 1.22, 0, math.radians(54.5), 0)))
    got: list = []
    rt.bus.subscribe("/rows/lidar", got.append)
    rt.start()
    rows = {0.15: True, -0.15: True}
    for i in range(16):
        t = (i + 1) * 100_000_000
        trusted = i >= 6
        y, yaw = (0.0, 0.0) if trusted else (0.4, 0.3)
        for tp in (t - 50_000_000, t + 50_000_000):
            rt.bus.publish(POSE_TOPIC, PoseEstimate(tp, "world", "base_link", (1.0, y, 0.0),
                                                    quat_from_rpy(0, 0, yaw), degraded=not trusted))
        pts = _scan(SCAN_AHEAD, rows)
        world = pts @ Pose(yaw=yaw).rotation().T + np.array([1.0, y, 0.0])
        rt.bus.publish("/fusion/lidar_cloud", PointCloud(t, "world", world.astype(np.float32)))
        rt.run_until(t + 10_000_000)
    assert [e.stamp_ns for e in got][0] == 700_000_000  # the scans before it: nothing published
    valid = [e for e in got if e.valid]
    assert valid
    for e in valid:
        assert sorted(r.point[1] for r in e.rows) == pytest.approx([-0.15, 0.15], abs=0.01)
        assert e.lateral_offset_m == pytest.approx(0.0, abs=0.01)
        assert e.heading_error_rad == pytest.approx(0.0, abs=1e-6)


def _stand(det: LidarRowDetector, n: int, rows: dict[float, bool], weeds: tuple[float, ...],
           x: float = 0.0) -> list:
    """``n`` scans of a standing vehicle at ``x``: the same scan line, its weeds in every one."""
    return [det.add_scan(i * 100_000_000, _scan(x + SCAN_AHEAD, rows, weeds=weeds), _pose(x))
            for i in range(n)]


def test_a_weed_on_a_standing_vehicles_scan_line_is_not_a_row():
    """A paddy start: the weeder stands with a weed 4 cm left of its lane centre on the scan
    line, seen as often as each row. The rows' phase is the one both rows share (the mean of
    all points' phases put the left row's bin over the weed and the row between them)."""
    det = LidarRowDetector(SEED_RIG)
    standing = _stand(det, 12, {0.15: True, -0.15: True}, (0.04,))
    valid = [r.estimate for r in standing if r.estimate.valid]
    assert valid
    for e in valid:
        assert sorted(r.point[1] for r in e.rows) == pytest.approx([-0.15, 0.15], abs=0.01)
        assert e.lateral_offset_m == pytest.approx(0.0, abs=0.01)


def test_nothing_is_valid_before_both_rows_of_the_lane_are_seen_a_spacing_apart():
    """Standing where the left row has a gap, the right row and a weed 19 cm apart are no lane;
    driving on, the first valid estimate is the true pair."""
    det = LidarRowDetector(SEED_RIG)
    standing = _stand(det, 12, {0.15: False, -0.15: True}, (0.04,))
    assert not any(r.estimate.valid for r in standing)
    moving = [det.add_scan((12 + i) * 100_000_000, _scan(0.03 * i + SCAN_AHEAD,
                                                         {0.15: True, -0.15: True}),
                           _pose(0.03 * i)) for i in range(20)]
    first = next(r.estimate for r in moving if r.estimate.valid)
    assert sorted(r.point[1] for r in first.rows) == pytest.approx([-0.15, 0.15], abs=0.01)
    assert first.lateral_offset_m == pytest.approx(0.0, abs=0.01)
