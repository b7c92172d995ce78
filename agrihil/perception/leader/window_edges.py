"""Sub-pixel left and right edges of the cab rear window in the full-resolution frame, inside
the learned detector's box.

The network reads a 256-px-wide input and regresses its box at stride 8 (20 px of a 640-px
frame), so its window centre scatters 2–3 px at 640 px (0.02–0.03 m lateral at 6.5 m);
the lateral position needs the centre to well under a pixel. The window is a uniform
rectangle in a cab of another colour, so along the image columns of the box's middle rows its
colour stays at the interior's and then changes within one mixed pixel. Per side, going out
from the box centre: the first column whose mean colour lies more than ``contrast`` from the
interior's (median of the box's middle columns) is outside; the mixed pixels' distances,
as fractions of the first pure outside column's, place the edge within the pixel (colour
mixes linearly with the covered area). A side with no such column inside the search band
(±``search`` of the box width), or a result moving an edge further than that, keeps the
network's edge. No library offers this: OpenCV's sub-pixel corner and edge tools look for
corners or need a known model of the edge profile.
"""

from __future__ import annotations

import numpy as np


def _side(d: np.ndarray, start: int, step: int, contrast: float) -> float | None:
    """Edge coordinate (column units of ``d``, pixel edges) of the first outward crossing."""
    j = start
    while 0 < j < len(d) - 1 and d[j] < contrast:
        j += step
    if not 0 < j < len(d) - 1:
        return None
    ref = max(d[j], d[j + step])  # the first column fully outside
    inner = min(d[j - step] / ref, 1.0)  # outside share of the last "inside" column
    outer = min(d[j] / ref, 1.0)
    return j + (1 - outer) - inner if step > 0 else j + 1 - (1 - outer) + inner


def refine_columns(rgb: np.ndarray, u0: float, v0: float, u1: float, v1: float,
                   contrast: float = 20.0, search: float = 0.3) -> tuple[float, float]:
    """(u0, u1) of the window in pixel-edge columns; the box's own where a side is not found."""
    H, W = rgb.shape[:2]
    w, h = u1 - u0, v1 - v0
    reach = int(search * w) + 2
    r0, r1 = int(max(v0 + 0.25 * h, 0)), int(min(v1 - 0.25 * h, H))
    c0, c1 = int(max(u0 - reach, 0)), int(min(u1 + reach, W))
    m0, m1 = int(u0 + 0.3 * w) - c0, int(u1 - 0.3 * w) - c0
    if r1 - r0 < 2 or m1 - m0 < 2 or m0 < 0 or m1 > c1 - c0:
        return u0, u1
    profile = rgb[r0:r1, c0:c1].astype(np.float32).mean(axis=0)
    d = np.linalg.norm(profile - np.median(profile[m0:m1], axis=0), axis=1)
    centre = (m0 + m1) // 2
    left, right = _side(d, centre, -1, contrast), _side(d, centre, 1, contrast)
    out = [u0, u1]
    for k, e in ((0, left), (1, right)):
        if e is not None and abs(c0 + e - out[k]) <= reach:
            out[k] = c0 + e
    return out[0], out[1]
