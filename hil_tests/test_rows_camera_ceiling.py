"""Camera rows' line stage on perfect masks (the ceiling without the network): the rows a
CRDLD label mask holds far out at the image's sides (60–75° from the vertical, a few image
rows tall) survive the fragment, direction and length filters, and CRBD's result matrix is
built from rows that reach the near field."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from agrihil.perception.rows_camera.formats import crbd_matrix
from agrihil.perception.rows_camera.lines import (
    LineConfig, direction_filter, fit, fit_rows, fragments,
)

W = 320
CFG = LineConfig()  # eight bands of 40 image rows on a 320 × 320 mask


def _stroke(mask: np.ndarray, x0: float, y0: float, x1: float, y1: float) -> None:
    cv2.line(mask, (round(x0), round(y0)), (round(x1), round(y1)), 255, 3)


def _deg(r) -> float:
    return float(np.degrees(np.arctan(r.slope)))


def test_fragments_keep_a_thin_steep_row_and_drop_two_rows_that_touch():
    # in one band: a row 68° from the vertical (its box 89 px wide, over 0.2·W) and, apart,
    # two rows meeting in a V (box 80 px wide): one thin run per image row against two
    mask = np.zeros((W, W), np.uint8)
    _stroke(mask, 200, 2, 200 + 36 * np.tan(np.radians(68)), 38)
    _stroke(mask, 60, 2, 100, 38)
    _stroke(mask, 140, 2, 100, 38)
    frags = fragments(mask, CFG)
    assert len(frags) == 1
    assert _deg(frags[0]) == pytest.approx(68, abs=1.5)


def test_the_direction_filter_keeps_side_rows_out_to_75_degrees():
    def line(deg: float):
        ys = np.arange(100, 140)
        return fit(np.column_stack([50 + np.tan(np.radians(deg)) * (ys - 100), ys]), CFG, 0.0)

    kept = direction_filter([line(a) for a in (0, 55, 72, -72, 80)], CFG)
    assert [round(_deg(r)) for r in kept] == [0, 55, 72, -72]


def test_a_row_is_kept_by_its_length_not_by_the_image_rows_it_spans():
    # 55° from the vertical over 40 image rows (0.125·H, under min_rows_frac) is 70 px long
    # (0.22·H); a vertical stub of 40 image rows is 40 px long: noise. The side row starts
    # 2 px in from the image's side: the image rows where a row touches the side are left
    # out (``drop_border_runs``), which would take this one just under the length
    mask = np.zeros((W, W), np.uint8)
    _stroke(mask, 2, 200, 2 + 40 * np.tan(np.radians(55)), 239)
    _stroke(mask, 250, 120, 250, 159)
    _stroke(mask, 160, 0, 160, W - 1)
    rows = fit_rows(mask, CFG)
    assert len(rows) == 2
    side = min(rows, key=lambda r: r.y_bottom - r.y_top)
    assert _deg(side) == pytest.approx(55, abs=1.5) and side.length > CFG.min_rows_frac * W


def test_a_side_row_74_degrees_off_the_vertical_is_found_whole():
    # CRDLD's outermost labelled rows: 74° over 36 image rows, beside a vertical row
    mask = np.zeros((W, W), np.uint8)
    _stroke(mask, 180, 201, 180 + 36 * np.tan(np.radians(74)), 237)
    _stroke(mask, 100, 0, 100, W - 1)
    rows = fit_rows(mask, CFG)
    assert len(rows) == 2
    assert _deg(rows[1]) == pytest.approx(74, abs=1.5)


def _vertical(x: float, y0: int, y1: int, a: float = 0.0):
    ys = np.arange(y0, y1)
    px = np.array([(x + a * (y - y0) + k, y) for y in ys for k in (-1, 0, 1)], float)
    return fit(px, LineConfig(), 0.0)


def test_the_crbd_matrix_ignores_a_far_fragment_that_reaches_the_bottom_by_extrapolation():
    # three rows at 100, 160, 220 and a piece of a far row (image rows 0–30) leaning so that,
    # extended, it meets the bottom at 130: between two rows the CRDA comb would take
    rows = [_vertical(x, 0, 240) for x in (100, 160, 220)]
    far = _vertical(130 - 239 * 0.6, 0, 31, 0.6)
    assert float(far.x_at(239.0)) == pytest.approx(130, abs=1.0)
    u = crbd_matrix(rows + [far], 320, 240)
    assert np.allclose(u[-1], [100, 160, 220], atol=0.5)
    # with no row reaching the lower half, the far ones are all there is
    only_far = crbd_matrix([far], 320, 240)
    assert only_far[-1, 1] == pytest.approx(130, abs=1.0)
