"""Camera rows (seed 000): IoU-Plus on hand-made fragments, the tracker's ids through a
dropout, the ablation switches, and the whole pipeline on a simulated paddy frame against
the simulator's truth (image lines and base_link rows)."""

from __future__ import annotations

import math
from dataclasses import replace

import cv2
import numpy as np
import pytest
from scipy.ndimage import gaussian_filter1d
from scipy.signal import find_peaks

from agrihil.perception.rows_camera.lines import (
    LineConfig, RowFit, ablation_configs, deduplicate, fit, fit_rows, h_iou, iou_2d, merge,
    same_row, same_row_one, same_row_pairs,
)
from agrihil.perception.rows_camera.segment import ClassicalConfig, band_peaks
from agrihil.perception.rows_camera.tracker import RowTracker, TrackerConfig

W = 320
CFG = LineConfig()
PAD = CFG.expand_px_frac * W


def _segment(x0: float, y0: float, x1: float, y1: float, width: int = 3) -> np.ndarray:
    """Pixels (x, y) of a straight stroke ``width`` px wide from (x0, y0) to (x1, y1)."""
    ys = np.arange(int(y0), int(y1))
    xs = x0 + (x1 - x0) * (ys - y0) / (y1 - y0)
    return np.array([(round(x) + k, y) for x, y in zip(xs, ys) for k in range(width)])


def _frag(*a: float) -> RowFit:
    return fit(_segment(*a), CFG, PAD)


def test_iou_and_h_iou_are_seed_000_eqs_4_and_5():
    a, b = (0.0, 0.0, 10.0, 10.0), (5.0, 5.0, 10.0, 10.0)
    assert iou_2d(a, b) == pytest.approx(25 / 175)
    assert iou_2d(a, (20.0, 0.0, 5.0, 5.0)) == 0.0
    # no 2D overlap, but the x-ranges overlap by 5 of 15
    assert h_iou(a, (5.0, 30.0, 10.0, 10.0)) == pytest.approx(5 / 15)


def test_a_broken_row_is_merged_and_its_neighbour_kept_apart():
    # one row leaning right, broken by a 40 px gap (missing seedlings); its neighbour 30 px
    # to the right with nearly the same lean
    top, bottom = _frag(150, 100, 160, 140), _frag(170, 180, 180, 220)
    neighbour = _frag(180, 100, 190, 140)
    assert iou_2d(top.box, bottom.box) == 0.0 and h_iou(top.box, bottom.box) > 0  # eq. 5 case
    assert same_row(top, bottom, CFG, W)
    assert not same_row(top, neighbour, CFG, W)
    rows = merge([top, neighbour, bottom], CFG, W)
    assert len(rows) == 2
    merged = max(rows, key=lambda r: r.coverage)
    assert merged.coverage == top.coverage + bottom.coverage
    assert merged.slope == pytest.approx(0.25, abs=0.01)  # the whole row's lean, refitted


def test_ablation_switches_change_the_merge():
    top, bottom = _frag(150, 100, 160, 140), _frag(170, 180, 180, 220)
    cross = _frag(150, 180, 120, 220)  # leaning the other way below the gap
    cfgs = ablation_configs(CFG)
    assert len(merge([top, bottom], cfgs["A_baseline"], W)) == 2  # nothing merges
    assert len(merge([top, bottom], cfgs["D_iou_plus_dedup"], W)) == 1
    # without ΔSlope the crossing fragment is taken for the same row: it meets the top one
    # at the gap (a V), so ΔCentroid at the junction lets it pass; the centroid-to-line
    # measure stops it, and ΔSlope does in the full IoU-Plus
    assert same_row(top, cross, cfgs["B3_iou_hiou_dcentroid"], W) is True
    assert same_row(top, cross, replace(cfgs["B3_iou_hiou_dcentroid"],
                                        dcentroid_junction=False), W) is False
    assert same_row(top, cross, cfgs["B1_iou_hiou"], W) is True
    assert same_row(top, cross, cfgs["C_iou_plus"], W) is False


def test_a_curved_row_cut_into_bands_is_put_back_together():
    # two parallel curved rows (x = x0 + 0.0015·y², 70 px apart): the bands cut each into
    # fragments whose straight fits differ by ~15° and, extrapolated, leave the curve
    mask = np.zeros((240, W), np.uint8)
    ys = np.arange(240)
    for x0 in (60, 130):
        pts = np.column_stack([x0 + 0.0015 * ys ** 2, ys]).round().astype(np.int32)
        cv2.polylines(mask, [pts], False, 255, 3)
    rows = fit_rows(mask, CFG)
    assert len(rows) == 2
    assert all(r.y_top <= 1 and r.y_bottom >= 239 for r in rows)  # each row whole
    for r, x0 in zip(rows, (60, 130)):  # and followed by the curved model
        assert np.abs(r.x_at(ys.astype(float)) - (x0 + 0.0015 * ys ** 2)).max() < 2.0


def test_the_array_iou_plus_agrees_with_the_pairwise_one_in_every_ablation():
    # the merge scores all pairs at once; each verdict must be same_row's, pair by pair
    rng = np.random.default_rng(3)
    frags = [_frag(*(rng.uniform(0, W), y, rng.uniform(0, W), y + rng.uniform(10, 60)))
             for y in rng.uniform(0, 170, 40)]
    frags += [_frag(150, 100, 160, 140), _frag(170, 180, 180, 220)]  # a broken row
    props = np.array([(*f.box, f.angle_deg, *f.centroid, *f.line, f.y_bottom - f.y_top)
                      for f in frags])
    for cfg in ablation_configs(CFG).values():
        want = np.array([[same_row(a, b, cfg, W) for b in frags] for a in frags])
        apart = np.array([[b.box[0] >= a.box[0] + a.box[2] or a.box[0] >= b.box[0] + b.box[2]
                           for b in frags] for a in frags])
        if cfg.use_iou or cfg.use_h_iou:
            want &= ~apart  # boxes apart in x are never scored
        assert (same_row_pairs(props, props, cfg, W) == want).all()
        assert all((same_row_one(p, props, cfg, W) == w).all() for p, w in zip(props, want))
        if cfg.use_iou or cfg.use_h_iou or cfg.use_dslope or cfg.use_dcentroid:
            assert want.any() and not want.all()  # both verdicts occur


def test_a_row_leaving_the_image_sideways_keeps_its_angle():
    """A wide stroke cut by the image's right side: the image rows where it touches the side
    have their centre pulled inwards, and counted they lean the row towards the vertical."""
    mask = np.zeros((240, W), np.uint8)
    cv2.line(mask, (100, -40), (420, 216), 255, 21)
    true = math.degrees(math.atan(320 / 256))
    (row,) = fit_rows(mask, CFG)
    assert CFG.drop_border_runs and abs(row.angle_deg - true) < 0.2
    assert row.y_bottom < 130  # the image rows on the side are left out
    (kept,) = fit_rows(mask, replace(CFG, drop_border_runs=False))
    assert abs(kept.angle_deg - true) > 1.0


def test_second_stage_keeps_the_larger_of_two_lines_on_one_row():
    big, small = _frag(100, 0, 110, 240), _frag(104, 0, 114, 240)
    small.pixels = small.pixels[::3]  # covers a third as many pixels
    other = _frag(160, 0, 170, 240)
    kept = deduplicate([small, big, other], CFG, W)
    assert len(kept) == 2 and kept[0] is big and kept[1] is other
    # the switch: fragments of two touching strokes, no merge; the second stage halves them
    mask = np.zeros((240, W), np.uint8)
    mask[:, 100:104] = 255
    mask[:, 105:107] = 255
    a = replace(ablation_configs(CFG)["A_baseline"], min_rows_frac=0.0, bands=CFG.bands)
    assert len(fit_rows(mask, a)) == 2 * CFG.bands
    assert len(fit_rows(mask, replace(a, second_stage=True))) == CFG.bands


def _rows_at(xs: list[float]) -> list[RowFit]:
    return [_frag(x, 60, x + 5, 220) for x in xs]


def test_tracker_keeps_ids_through_a_three_frame_dropout_and_drops_after_four():
    tr = RowTracker(W)
    ids = []
    for k in range(5):  # the rows drift 2 px right per frame (the vehicle turns)
        rows = _rows_at([80 + 2 * k, 160 + 2 * k, 240 + 2 * k])
        tr.update(rows)
        ids.append([r.id for r in rows])
    assert ids[0] == [0, 1, 2] and all(i == ids[0] for i in ids)
    assert {t.state for t in tr.tracks} == {"active"}
    for k in range(5, 8):  # row 1 missing for three frames
        rows = _rows_at([80 + 2 * k, 240 + 2 * k])
        tr.update(rows)
        assert [r.id for r in rows] == [0, 2]
    assert [t.state for t in tr.tracks if t.id == 1] == ["inactive"]
    rows = _rows_at([96, 176, 256])  # frame 8
    tr.update(rows)
    assert [r.id for r in rows] == [0, 1, 2]  # the prediction carried it to where it reappears
    for k in range(9, 13):  # a four-frame dropout: the track is gone, the row comes back new
        tr.update(_rows_at([80 + 2 * k, 240 + 2 * k]))
    rows = _rows_at([106, 186, 266])  # frame 13
    tr.update(rows)
    assert [r.id for r in rows] == [0, 3, 2] and 1 not in {t.id for t in tr.tracks}


def _three_rows_then(tr: RowTracker, split: list[RowFit]) -> list[int]:
    """Rows 0-2 drifting 2 px a frame for five frames, then ``split`` (frame 5); the ids
    of frame 5's rows that are kept."""
    for k in range(5):
        tr.update(_rows_at([80 + 2 * k, 160 + 2 * k, 240 + 2 * k]))
    tr.update(split)
    return [r.id for r in split]


def test_a_second_line_on_a_tracked_row_is_no_new_track_that_takes_the_row_over():
    # issue #16: the line stage hands over row 1 as its upper part and a line whose lower
    # end is on the row but whose top bends off (joined to a stray piece); the Hungarian
    # gives the track the piece, and the bent line, born as a new track, took the row the
    # next frame (an ID switch)
    for suppress in (True, False):
        tr = RowTracker(W, TrackerConfig(suppress_duplicates=suppress))
        piece, bent = _frag(170, 60, 172.5, 140), _frag(176, 60, 175, 220)
        split = [_frag(90, 60, 95, 220), piece, bent, _frag(250, 60, 255, 220)]
        ids = _three_rows_then(tr, split)
        rows = _rows_at([92, 172, 252])  # frame 6: row 1 whole again
        tr.update(rows)
        if suppress:
            assert ids == [0, 1, 2] and all(r is not bent for r in split)  # dropped
            assert [r.id for r in rows] == [0, 1, 2] and len(tr.tracks) == 3
        else:  # seed 000's births: the switch
            assert ids == [0, 1, 3, 2] and [r.id for r in rows] == [0, 3, 2]


def test_of_two_lines_on_a_new_row_only_the_longer_is_born():
    tr = RowTracker(W)
    piece, whole = _frag(101, 60, 103, 140), _frag(100, 60, 105, 220)
    rows = [piece, whole, _frag(160, 60, 165, 220)]
    tr.update(rows)
    assert len(rows) == 2 and rows[0] is whole  # the piece dropped, the whole row born
    assert [r.id for r in rows] == [0, 1] and len(tr.tracks) == 2


def test_a_new_row_beside_a_tracked_one_is_still_born():
    # slanted rows at the image side: their boxes overlap, so eq. 14 costs a neighbour
    # below max_cost; apart where they end near the camera, the new row is a row
    tr = RowTracker(W)
    for k in range(5):
        tr.update([_frag(130 + k, 60, 2 + k, 220)])
    rows = [_frag(135, 60, 7, 220), _frag(155, 60, 55, 220)]
    assert tr.costs(rows)[0, 1] < tr.cfg.max_cost
    tr.update(rows)
    assert [r.id for r in rows] == [0, 1]


def test_the_scalar_kalman_filter_is_eqs_8_to_12_in_matrix_form():
    # the tracker runs eqs. 8-12 as two 2-state and two 1-state filters: a track fed the
    # same detections must hold the state and covariance the 6 x 6 form gives
    c = RowTracker(W).cfg
    A = np.eye(6)
    A[0, 4] = A[1, 5] = 1.0  # eq. 13
    H = np.hstack([np.eye(4), np.zeros((4, 2))])
    Q = np.diag([c.q_pos_px, c.q_pos_px, c.q_slope, c.q_extent_px, c.q_vel_px, c.q_vel_px]) ** 2
    R = np.diag([c.r_pos_px, c.r_pos_px, c.r_slope, c.r_extent_px]) ** 2
    tr = RowTracker(W)
    rng = np.random.default_rng(2)
    for k in range(12):  # one row drifting and growing, matched every frame but two
        x0 = 100 + k + rng.normal(0, 0.3)
        rows = [] if k in (4, 5) else [_frag(x0, 60 - k, x0 + 5 + k / 9, 200 + k)]
        tr.update(rows)
        if k == 0:
            x = np.array([*rows[0].centroid, rows[0].slope, rows[0].y_bottom - rows[0].y_top,
                          0.0, 0.0])
            P = np.diag([c.r_pos_px, c.r_pos_px, c.r_slope, c.r_extent_px, 10.0, 10.0]) ** 2
            continue
        x, P = A @ x, A @ P @ A.T + Q  # eqs. 8-9
        if rows:
            z = np.array([*rows[0].centroid, rows[0].slope, rows[0].y_bottom - rows[0].y_top])
            K = P @ H.T @ np.linalg.inv(H @ P @ H.T + R)  # eq. 10
            x, P = x + K @ (z - H @ x), (np.eye(6) - K @ H) @ P  # eqs. 11-12
        (t,) = tr.tracks
        assert t.id == 0 and t.state == ("inactive" if k in (4, 5) else "active")
        np.testing.assert_allclose(t.x, x, rtol=1e-12, atol=1e-12)
        p = t.P  # the nonzero entries: (μx, vx) block, (μy, vy) block, var a, var h
        np.testing.assert_allclose(
            p, [P[0, 0], P[0, 4], P[4, 0], P[4, 4], P[1, 1], P[1, 5], P[5, 1], P[5, 5],
                P[2, 2], P[3, 3]], rtol=1e-12, atol=1e-15)
        off = np.ones((6, 6), bool)
        off[np.ix_([0, 4], [0, 4])] = off[np.ix_([1, 5], [1, 5])] = False
        off[2, 2] = off[3, 3] = False
        assert not P[off].any()  # nothing else couples: the scalar form is the whole filter


# --------------------------------------------------------------------------- simulated frame


@pytest.fixture(scope="module")
def paddy_frame():
    """One rendered rice-paddy frame from the rice weeder's camera (320 × 180) with truth."""
    from pathlib import Path

    from agrihil.config import load_vehicle
    from agrihil.sim.scenario import load_scenario
    from agrihil.sim.sensors import build_sources
    from agrihil.sim.truth import TruthPublisher
    from agrihil.sim.vehicle import ScriptedVehicle
    from agrihil.sim.world import World

    sc = load_scenario("rice-paddy")
    cam = sc.sensors.camera.model_copy(update={"render_scale": 0.25})
    sc = sc.model_copy(update={"sensors": sc.sensors.model_copy(update={"camera": cam})})
    veh = load_vehicle(Path(__file__).resolve().parents[1] / "configs" / "rice_weeder.yaml")
    w = World(sc)
    v = ScriptedVehicle(w, veh, sc)
    src = build_sources(veh, w, v, sc)["camera"]
    got: dict = {}
    src.truth = lambda topic, m: got.__setitem__(topic, m)
    t_ns = 2_000_000_000
    frame = src.sample(t_ns)
    return frame, got["/truth/camera/rows"], TruthPublisher(w, v).rows_estimate(t_ns, 2.0)


def test_lines_on_a_simulated_frame_match_the_truth(paddy_frame):
    """The rows either side of the image centre within 6 px (of 320) of
    ``/truth/camera/rows`` on the lower half of the image, and within 3° of its direction."""
    from agrihil.perception.rows_camera.detector import CameraRowDetector

    frame, truth, _ = paddy_frame
    H, Wf = frame.rgb.shape[:2]
    res = CameraRowDetector().detect(frame.stamp_ns, frame.rgb, frame.intrinsics, frame.mount)
    ys = np.linspace(0.5 * H, 0.95 * H, 5)
    centre = sorted(truth.rows, key=lambda r: abs(r.point[0] + r.direction[0] / r.direction[1]
                                                  * (H - 1 - r.point[1]) - Wf / 2))[:2]
    assert len(centre) == 2
    for t in centre:
        (u0, v0, _), (du, dv, _) = t.point, t.direction
        xt = u0 + du / dv * (ys - v0)
        best = min(res.rows, key=lambda r: float(np.abs(r.x_at(ys) - xt).mean()))
        assert np.abs(best.x_at(ys) - xt).max() < 6.0
        assert abs(math.degrees(math.atan(best.slope) - math.atan(du / dv))) < 3.0


def test_the_guidance_row_in_base_link_matches_truth(paddy_frame):
    """Through the mount and the flat ground: /rows/camera's guidance row within 4 cm and 3°
    of the nearest true row (/truth/rows), published by the component on a lockstep bus."""
    from agrihil.perception.rows_camera.component import CameraRowsComponent
    from agrihil.runtime import Runtime

    frame, _, truth = paddy_frame
    got: dict[str, list] = {"/rows/camera": [], "/rows/camera/image": []}
    with Runtime("lockstep", seed=0, strict=True) as rt:
        rt.add(CameraRowsComponent("/camera/rgbd"))
        for topic, box in got.items():
            rt.bus.subscribe(topic, box.append)
        rt.run_for(0.01)
        rt.bus.publish("/camera/rgbd", frame)
        rt.run_for(0.01)
    (est,), (img,) = got["/rows/camera"], got["/rows/camera/image"]
    assert est.valid and est.source == "camera" and est.frame_id == "base_link"
    assert img.frame_id == "camera_image" and len(img.rows) >= 4
    assert all(0 < r.confidence <= 1 and r.direction[1] < 0 for r in img.rows)  # bottom → top
    true = min(truth.rows, key=lambda r: abs(r.point[1] - est.lateral_offset_m))
    assert abs(est.lateral_offset_m - true.point[1]) < 0.04
    assert abs(est.heading_error_rad - math.atan2(true.direction[1], true.direction[0])) < math.radians(3)
    assert -1.0 <= est.steering_command <= 1.0


def test_a_frame_without_a_colour_image_is_counted_not_fatal(paddy_frame):
    from dataclasses import replace as dc_replace

    from agrihil.perception.rows_camera.component import CameraRowsComponent
    from agrihil.runtime import Runtime

    frame = paddy_frame[0]
    diags, rows = [], []
    with Runtime("lockstep", seed=0, strict=True) as rt:
        comp = CameraRowsComponent("/camera/rgbd")
        rt.add(comp)
        rt.bus.subscribe("/diagnostics", diags.append)
        rt.bus.subscribe("/rows/camera", rows.append)
        rt.run_for(0.01)
        rt.bus.publish("/camera/rgbd", dc_replace(frame, rgb=frame.rgb[..., 0]))  # grey
        rt.run_for(0.01)
    assert comp.failures == 1 and rows == []
    warn = [d for d in diags if d.name == "rows_camera"]
    assert len(warn) == 1 and "rgb: expected an (H, W, 3) image" in warn[0].message


def test_rows_camera_is_a_pipeline_on_the_camera_fusion_syncs():
    from pathlib import Path

    from agrihil.config import load_vehicle
    from agrihil.perception.rows_camera.component import CameraRowsComponent
    from agrihil.stack import PIPELINES, PLANNED

    assert "rows_camera" in PIPELINES and "rows_camera" not in PLANNED
    veh = load_vehicle(Path(__file__).resolve().parents[1] / "configs" / "rice_weeder.yaml")
    comps = PIPELINES["rows_camera"][2](veh)
    assert [type(c) for c in comps] == [CameraRowsComponent]
    assert comps[0].rgbd_topic == "/fusion/sync/camera/rgbd"


def test_band_peaks_are_each_bands_own_find_peaks_even_with_twin_peaks():
    # all bands go through one find_peaks call; two exactly equal peaks closer than the
    # distance rule (mirror-image rows, as renders give) must still resolve as a band's own
    # call resolves them
    cfg = ClassicalConfig()
    rng = np.random.default_rng(5)
    masks = [(rng.random((108, 192)) > 0.93).astype(np.uint8) * 255 for _ in range(3)]
    twin = np.zeros((108, 192), np.uint8)
    twin[:, 28:31] = twin[:, 60:64] = 255
    twin[:, 128] = twin[:, 133] = 255
    for m in masks + [twin]:
        h, w = m.shape
        edges = np.linspace(0, h, cfg.bands + 1).round().astype(int)
        sigma = max(1.0, cfg.sigma_frac * w)
        cum = np.vstack([np.zeros((1, w)), np.cumsum(m > 0, axis=0, dtype=np.float64)])
        prof = gaussian_filter1d((cum[edges[1:]] - cum[edges[:-1]]) / np.diff(edges)[:, None],
                                 sigma, axis=1, mode="nearest")
        want = [find_peaks(p, prominence=cfg.prominence * max(p.max(), 1e-6),
                           height=cfg.min_fill, distance=max(1, int(2 * sigma)))[0]
                for p in prof]
        got = band_peaks(m, cfg)
        assert len(got) == len(want)
        for (_, x), ref in zip(got, want):
            assert x.tolist() == ref.tolist()


def test_the_component_pays_the_one_off_costs_when_built_and_starts_afresh(paddy_frame,
                                                                          monkeypatch):
    # the first frame used to import scipy.signal (0.6 s of a 10 s closed loop's p99): the
    # pipeline runs once on a made-up field when it is built, and forgets it
    from agrihil.perception.rows_camera import segment
    from agrihil.perception.rows_camera.component import CameraRowsComponent
    from agrihil.perception.rows_camera.detector import CameraRowDetector

    calls = []
    monkeypatch.setitem(segment.SEGMENTERS, "classical",
                        lambda: lambda rgb: calls.append(rgb.shape) or segment.classical(rgb))
    comp = CameraRowsComponent("/camera/rgbd")
    assert len(calls) >= 1 and comp.detector.tracker is None
    frame = paddy_frame[0]
    args = (frame.stamp_ns, frame.rgb, frame.intrinsics, frame.mount)
    warm, fresh = comp.detector.detect(*args), CameraRowDetector().detect(*args)
    assert [r.id for r in warm.rows] == [r.id for r in fresh.rows]
    assert warm.estimate == fresh.estimate


def test_a_shifted_row_is_the_same_row_lower_in_the_image():
    rng = np.random.default_rng(3)
    y = np.arange(20.0, 120.0)
    for x in (3.0 + 0.2 * y, 40.0 + 0.3 * y - 0.002 * y ** 2):
        r = fit(np.column_stack([x + rng.normal(0, 0.3, len(y)), y]), CFG, PAD, curve=True)
        s = r.shifted(37.0)
        ys = np.linspace(0.0, 150.0, 7)
        assert np.allclose(s.x_at(ys + 37.0), r.x_at(ys))
        assert s.line_x(60.0 + 37.0) == pytest.approx(r.line_x(60.0))
        assert (s.y_top, s.y_bottom, s.centroid[1], s.box[1]) == pytest.approx(
            (r.y_top + 37, r.y_bottom + 37, r.centroid[1] + 37, r.box[1] + 37))


def test_ground_to_pixels_inverts_pixels_to_ground_and_the_roi_top_is_where_the_ground_ends(
        paddy_frame):
    from agrihil.perception.rows_camera.ground import (
        ground_to_pixels, near_top_row, pixels_to_ground,
    )

    frame = paddy_frame[0]
    intr, mount, plane = frame.intrinsics, frame.mount, (0.01, -0.02, 0.03)
    uv = np.array([[10.0, 170.0], [160.0, 60.0], [300.0, 100.0]])
    g = pixels_to_ground(uv, intr, mount, plane)
    assert np.allclose(g[:, 2], 0.01 * g[:, 0] - 0.02 * g[:, 1] + 0.03)
    assert np.allclose(ground_to_pixels(g, intr, mount), uv)
    top = near_top_row(intr, mount, plane, 3.0)
    rows = np.arange(intr.height, dtype=float)
    for u in (0.0, intr.cx, intr.width - 1.0):
        x = pixels_to_ground(np.column_stack([np.full_like(rows, u), rows]), intr, mount,
                             plane)[:, 0]
        assert not (x[:top] <= 3.0).any()
    assert (x[top:] <= 3.05).all()  # the centre column; the top row is the corners' (roll 0)
    assert near_top_row(intr, mount, plane, 0.1) == 0  # no ground that near: the whole image


def test_the_vehicle_pipeline_searches_the_ground_near_the_vehicle_and_keeps_its_guidance(
        paddy_frame):
    """``for_control`` (the stack's rows_camera): rows only on the ground within 3.5 m ahead
    and 1.2 m either side (the whole image finds rows beyond both), and the same guidance
    row, within 4 cm and 3° of the truth."""
    from agrihil.perception.rows_camera.detector import CameraRowDetector, CameraRowsConfig
    from agrihil.perception.rows_camera.ground import pixels_to_ground

    frame, _, truth = paddy_frame
    args = (frame.stamp_ns, frame.rgb, frame.intrinsics, frame.mount)
    whole = CameraRowDetector().detect(*args)
    near = CameraRowDetector(CameraRowsConfig.for_control("classical", 3.5, 1.2)).detect(*args)

    def ground(res):
        return pixels_to_ground(np.vstack([r.pixels for r in res.rows]), frame.intrinsics,
                                frame.mount)

    gw, gn = ground(whole), ground(near)
    assert gw[:, 0].max() > 4.0 and np.abs(gw[:, 1]).max() > 1.8
    assert gn[:, 0].max() < 3.5 + 0.05 and np.abs(gn[:, 1]).max() < 1.2 + 0.05
    est = near.estimate
    true = min(truth.rows, key=lambda r: abs(r.point[1] - est.lateral_offset_m))
    assert abs(est.lateral_offset_m - true.point[1]) < 0.04
    assert abs(est.heading_error_rad - math.atan2(true.direction[1], true.direction[0])) < math.radians(3)
    assert abs(est.lateral_offset_m - whole.estimate.lateral_offset_m) < 0.02


def test_all_rows_polylines_and_ground_lines_at_once_are_each_rows_own(paddy_frame):
    # the detector projects every row in a few array operations: the same points as each
    # row's polyline, the same least-squares lines (to rounding) as one row at a time,
    # including a row reaching so far ahead that its far points miss the ground (beyond
    # 15 m), and one above the horizon
    from agrihil.perception.rows_camera.ground import (
        ground_lines, pixels_to_ground, row_polylines,
    )

    frame = paddy_frame[0]
    intr, mount, plane = frame.intrinsics, frame.mount, (0.01, -0.02, 0.03)
    y = np.arange(20.0, 170.0)
    rows = [fit(np.column_stack([x, y]), CFG, PAD, curve=True)
            for x in (3.0 + 0.9 * y, 200.0 - 0.4 * y + 0.003 * y ** 2, 160.0 + 0.0 * y)]
    assert len(rows[1].coef) == 3 and len(rows[0].coef) == 2
    rows.append(RowFit(np.array([0.1, 150.0]), (0.1, 150.0), -90.0, 40.0, np.zeros((0, 2))))
    rows.append(RowFit(np.array([0.0, 90.0]), (0.0, 90.0), -200.0, -150.0, np.zeros((0, 2))))
    for n in (2, 16):
        assert np.array_equal(row_polylines(rows, n), np.stack([r.polyline(n) for r in rows]))
    poly = row_polylines(rows, 16)
    missed = np.isnan(pixels_to_ground(poly.reshape(-1, 2), intr, mount, plane)[:, 0])
    assert missed.reshape(5, 16)[3].any() and not missed.reshape(5, 16)[3].all()
    each, together = ground_lines(list(poly), intr, mount, plane), ground_lines(poly, intr,
                                                                               mount, plane)
    assert [g is None for g in each] == [g is None for g in together] == [False] * 4 + [True]
    for a, b in zip(each[:4], together[:4]):
        assert (b.y0, b.slope, b.x_near, b.x_far) == pytest.approx(
            (a.y0, a.slope, a.x_near, a.x_far), rel=1e-12, abs=1e-12)
    assert row_polylines([], 16).shape == (0, 16, 2) and ground_lines(poly[:0], intr, mount,
                                                                      plane) == []


def test_centre_lines_join_each_peak_to_its_nearest_in_the_band_below():
    # all bands' peaks are joined in one pass: the same segments as a band pair at a time
    # (the nearest peak below, the left one of two as near, none beyond link_frac)
    import cv2

    from agrihil.perception.rows_camera.segment import centre_lines

    cfg = ClassicalConfig()
    rng = np.random.default_rng(11)
    masks = [(rng.random((108, 192)) > 0.9).astype(np.uint8) * 255 for _ in range(3)]
    tie = np.zeros((108, 192), np.uint8)  # a row between two: the lower band's peaks tie
    tie[:54, 100:103] = tie[54:, 96:99] = tie[54:, 104:107] = 255
    for m in masks + [tie]:
        h, w = m.shape
        want = np.zeros_like(m)
        bands = band_peaks(m, cfg)
        for (ya, xa), (yb, xb) in zip(bands[:-1], bands[1:]):
            for x in xa:
                if len(xb) and np.abs(xb - x).min() < cfg.link_frac * w:
                    x1 = xb[np.abs(xb - x).argmin()]
                    cv2.line(want, (round(x), round(ya)), (round(x1), round(yb)), 255,
                             max(1, round(cfg.line_frac * w)))
        assert np.array_equal(centre_lines(m, cfg), want)


def test_exg_bytes_from_the_table_are_the_float_pipelines_for_every_colour():
    # plant_mask thresholds ExG's byte looked up from integer channel sums: it must be the
    # byte exg's float32 arithmetic gives, for all 2^24 colours (16 slabs of red)
    from agrihil.perception.rows_camera.segment import exg, exg8, exg_byte

    gb = np.stack(np.meshgrid(np.arange(256), np.arange(256), indexing="ij"), -1)
    for r0 in range(0, 256, 16):
        rgb = np.empty((16, 256, 256, 3), np.uint8)
        rgb[..., 0] = np.arange(r0, r0 + 16)[:, None, None]
        rgb[..., 1:] = gb
        img = rgb.reshape(16 * 256, 256, 3)
        assert np.array_equal(exg8(img), exg_byte(exg(img)))
