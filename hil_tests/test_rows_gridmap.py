"""Seed 003's grid-map rows, step by step, on hand-made clouds and maps."""

from __future__ import annotations

import math

import numpy as np
import pytest

from agrihil.messages import PointCloud, SafetyLevel
from agrihil.perception.rows_gridmap import (
    LINES,
    GridMapConfig,
    GridMapRowDetector,
    GridMapRowsComponent,
    Line2,
    contour_clusters,
    define_row,
    grid_map,
    steering,
    vegetation,
    window_clusters,
)
from agrihil.runtime import Runtime

CFG = GridMapConfig()


def _field(offset: float = 0.0, slope: float = 0.0, *, gaps: dict[float, tuple[float, float]]
           | None = None, weeds: list[tuple[float, float, float]] = (), spacing: float = 1.0,
           step: float = 0.01) -> np.ndarray:
    """A ground-aligned cloud: ground at z = 0 and three rows 30 cm wide and 20 cm high at
    lateral offset + k·spacing + slope·x; ``gaps`` {row k: (x0, x1)} leaves a row out; ``weeds``
    (x, y, radius) stand 15 cm high."""
    x, y = np.meshgrid(np.arange(0.0, 3.0, step), np.arange(-2.0, 2.0, step), indexing="ij")
    x, y = x.ravel(), y.ravel()
    z = np.zeros_like(x)
    for k in (-1, 0, 1):
        centre = offset + k * spacing + slope * x
        on = np.abs(y - centre) < 0.15
        if gaps and k in gaps:
            on &= ~((x >= gaps[k][0]) & (x < gaps[k][1]))
        z[on] = 0.2
    for wx, wy, r in weeds:
        z[np.hypot(x - wx, y - wy) < r] = 0.15
    return np.column_stack([x, y, z])


def _image(pts: np.ndarray, cfg: GridMapConfig = CFG) -> np.ndarray:
    return grid_map(vegetation(pts, cfg), cfg)


def test_vegetation_uses_the_fixed_or_the_dynamic_height_threshold():
    pts = _field()
    fixed = vegetation(pts, CFG)
    assert len(fixed) and np.all(fixed[:, 2] > CFG.height_m)
    dyn = vegetation(pts, GridMapConfig(height_mode="dynamic"))
    assert len(dyn) == pytest.approx(len(fixed), rel=0.05)  # halfway up the z-range: the mounds
    assert len(vegetation(pts, GridMapConfig(height_m=0.25))) == 0


@pytest.mark.parametrize("line", LINES)
def test_every_line_method_recovers_a_slanted_centre_row(line):
    det = GridMapRowDetector()
    slope = math.tan(math.radians(3.0))
    r = det.detect(0, _field(0.08, slope), "window", line)
    assert r.estimate.valid, r.failure
    tol = 0.06 if line == "hough" else 0.02  # the average of Hough segments spreads (seed 003)
    assert r.estimate.lateral_offset_m == pytest.approx(0.08, abs=tol)
    assert r.estimate.heading_error_rad == pytest.approx(math.radians(3.0), abs=math.radians(1.0))


def test_contour_clustering_merges_a_row_split_by_a_50cm_gap():
    img = _image(_field(gaps={0: (1.2, 1.7)}))
    clusters = contour_clusters(img, CFG)
    assert len(clusters) == 3  # the two halves of the centre row are one cluster again
    centre = min(clusters, key=lambda c: abs(c.offset_m))
    x = CFG.map_x_m[0] + (centre.vu[:, 0] + 0.5) * CFG.resolution_m
    assert x.min() < 1.0 and x.max() > 2.0 and abs(centre.offset_m) < 0.02


def test_window_clustering_follows_a_row_through_a_50cm_gap():
    det = GridMapRowDetector()
    r = det.detect(0, _field(0.05, gaps={0: (1.2, 1.7)}), "window", "lsq")
    assert r.estimate.valid and r.estimate.lateral_offset_m == pytest.approx(0.05, abs=0.01)


def test_two_rows_merged_by_weeds_are_one_too_wide_cluster_for_contours_not_for_windows():
    """Weeds bridge the centre and the left row: contour clustering sees one cluster wider than
    a row and drops it (the outer rows then define the centre); windows keep the rows apart."""
    weeds = [(x, 0.5, 0.36) for x in np.arange(0.2, 2.9, 0.2)]
    pts = _field(weeds=weeds)
    img = _image(pts)
    offsets = sorted(round(c.offset_m, 1) for c in contour_clusters(img, CFG))
    assert 0.0 not in offsets and 1.0 not in offsets  # the merged pair is gone
    det = GridMapRowDetector()
    w = det.detect(0, pts, "window", "ransac")
    assert w.estimate.valid and w.estimate.lateral_offset_m == pytest.approx(0.0, abs=0.03)
    assert {0, 1, -1} <= set(w.lines)


def test_a_weed_cluster_between_rows_does_not_move_the_centre_row():
    det = GridMapRowDetector()
    pts = _field(weeds=[(1.5, 0.45, 0.08)])
    for clustering in ("contour", "window"):
        r = det.detect(0, pts, clustering, "ransac")
        assert r.estimate.valid, (clustering, r.failure)
        assert r.estimate.lateral_offset_m == pytest.approx(0.0, abs=0.015), clustering


def test_window_clustering_finds_the_three_rows():
    clusters = window_clusters(_image(_field(0.1)), CFG)
    assert sorted(c.offset_m for c in clusters) == pytest.approx([-0.9, 0.1, 1.1], abs=0.015)


def test_row_definition_falls_back_to_the_outer_rows_and_rejects_disagreement():
    outer = {1: Line2(1.05, 0.0), -1: Line2(-0.95, 0.0)}
    line, why = define_row(outer, CFG)
    assert not why and line.y0 == pytest.approx(0.05)
    line, why = define_row({0: Line2(0.2, 0.0), **outer}, CFG)
    assert line is None and "disagree" in why
    line, why = define_row({0: Line2(0.4, 0.0)}, CFG)
    assert line is None and "beyond" in why


def test_steering_is_the_offset_2m_ahead_over_one_metre_clipped():
    assert steering(Line2(0.1, 0.05), CFG) == pytest.approx(0.2)
    assert steering(Line2(0.2, 0.5), CFG) == 1.0
    assert steering(Line2(-0.2, -0.5), CFG) == -1.0


def test_consecutive_failures_publish_one_stop_request():
    rt = Runtime("lockstep")
    comp = rt.add(GridMapRowsComponent(GridMapConfig(stop_after_failures=3)))
    rows, stops = [], []
    rt.bus.subscribe("/rows/gridmap", rows.append)
    rt.bus.subscribe("/rows/gridmap/stop", stops.append)
    rt.start()
    good = _field().astype(np.float32)
    empty = np.zeros((0, 3), np.float32)
    for i, pts in enumerate([good, empty, empty, good, empty, empty, empty, empty, empty]):
        rt.bus.publish("/fusion/ground_cloud", PointCloud(i, "base_link", pts))
        rt.run_until((i + 1) * 1_000_000)
    assert [e.valid for e in rows] == [True, False, False, True] + [False] * 5
    assert len(stops) == 1 and stops[0].state == SafetyLevel.STOPPING and stops[0].stamp_ns == 6
    assert comp.failures == 7


def test_huber_line_is_opencvs_huber_fit():
    """``huber_line`` replaces cv2.fitLine(DIST_HUBER) for speed: the same line on a row
    cluster with 10 % of its pixels scattered (weeds), within 0.01 px/px and 0.1 px."""
    import cv2

    from agrihil.perception.rows_gridmap import huber_line

    rng = np.random.default_rng(3)
    for n in (300, 3000):
        x = rng.uniform(0, 150, n)
        y = 40 + 0.05 * x + rng.normal(0, 3, n)
        y[: n // 10] += rng.uniform(-30, 30, n // 10)
        p = np.column_stack([x, y]).astype(np.float32)
        cx, cy, cx0, cy0 = cv2.fitLine(p, cv2.DIST_HUBER, 0, 0.01, 0.01).ravel()
        vx, vy, x0, y0 = huber_line(p.astype(np.float64))
        assert vy / vx == pytest.approx(cy / cx, abs=0.01)
        assert y0 + vy / vx * (75 - x0) == pytest.approx(cy0 + cy / cx * (75 - cx0), abs=0.1)
