"""Still-image outputs of the camera row detector: CRBD's ``.tmg`` and a JSON of polylines.

- ``.tmg`` (CRBD, Vidović et al. 2016; ``../shared/realdata/CRBD/README.md``): the matrix U of
  240 lines × 3 tab-separated x values (``%f``, each followed by a tab) — on each image row of the 320 × 240 image, the
  0-based columns of three *adjacent* detected rows, left to right. Here: the detected row
  nearest the image centre at the bottom and its neighbours on either side, of the rows that
  reach the image's lower half (when a side has
  none, it is placed one local row spacing away, the spacing of the other side); rows are
  extended over the whole image height by their own model.
- ``lines``: ``{"width": W, "height": H, "rows": [{"id": i, "points": [[x, y], ...]}]}`` in the
  image's own pixels, one polyline per row, points top to bottom.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from agrihil.perception.rows_camera.lines import RowFit

CRBD_W, CRBD_H = 320, 240
NEAR_FRAC = 0.5  # a row the matrix is built from reaches below this much of the height


def crbd_matrix(rows: list[RowFit], width: int, height: int, m: int = 3) -> np.ndarray:
    """U (240, m) for rows fitted on a ``width`` × ``height`` image (scaled to 320 × 240)."""
    sx, sy = CRBD_W / width, CRBD_H / height
    ys = (np.arange(CRBD_H) + 0.5) / sy - 0.5  # CRBD row centres in the source image
    # rows seen only far away (where rows converge) reach the bottom by extrapolation alone,
    # often between two real rows: they take part only when no row reaches the lower half
    low = [r for r in rows if r.y_bottom >= NEAR_FRAC * height]
    rows = low or rows
    if not rows:
        return np.full((CRBD_H, m), CRBD_W / 2.0)
    xs = np.array([r.x_at(ys) for r in rows]) * sx  # (rows, 240)
    order = np.argsort(xs[:, -1])
    xs = xs[order]
    c = int(np.argmin(np.abs(xs[:, -1] - CRBD_W / 2.0)))
    half = m // 2
    cols = []
    for k in range(-half, half + 1):
        i = c + k
        if 0 <= i < len(xs):
            cols.append(xs[i])
        else:
            cols.append(None)
    # a missing neighbour: one spacing beyond the last known row on that side
    for k in range(len(cols)):
        if cols[k] is None:
            known = [j for j in range(len(cols)) if cols[j] is not None]
            if len(known) >= 2:
                step = (cols[known[-1]] - cols[known[0]]) / (known[-1] - known[0])
            else:
                step = np.full(CRBD_H, 0.0)
            j = min(known, key=lambda j: abs(j - k))
            cols[k] = cols[j] + (k - j) * step
    return np.column_stack(cols)


def write_tmg(path: Path, u: np.ndarray) -> None:
    """CRBD's result format byte for byte as the authors' ``.tmg`` files: ``%f<TAB>`` per
    value (a trailing tab included), LF line ends."""
    Path(path).write_text("".join("".join(f"{v:.6f}\t" for v in row) + "\n"
                                  for row in np.asarray(u, float)))


def read_tmg(path: Path) -> np.ndarray:
    return np.loadtxt(path, ndmin=2)


def lines_json(rows: list[RowFit], width: int, height: int, points: int = 12) -> dict:
    return {"width": int(width), "height": int(height),
            "rows": [{"id": int(r.id if r.id >= 0 else i),
                      "points": [[round(float(x), 2), round(float(y), 2)]
                                 for x, y in r.polyline(points)]}
                     for i, r in enumerate(rows)]}


def write_lines(path: Path, rows: list[RowFit], width: int, height: int) -> None:
    Path(path).write_text(json.dumps(lines_json(rows, width, height)) + "\n")
