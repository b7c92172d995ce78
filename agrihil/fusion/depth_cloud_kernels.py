"""The depth cloud's per-pixel passes (:mod:`agrihil.fusion.depth_cloud`), compiled by numba.

Why a hand-written loop and not numpy: back-projection, the pass-through ROI and the gather of
the kept pixels were six numpy passes over the whole image (valid mask, flat indices, three
multiply-adds over gathered rays, the ROI mask, four gathers): ~20 ms a frame at 640×360,
most of the ground plane's cost in the demo at that size. One compiled pass per pixel does
the same float32 arithmetic in the same order (a product rounded to float32, then the sum; no
fused multiply-add without fastmath), with the bounds compared in float32 as NumPy 2 compares
a float32 array with a Python float, so the kept points are bit-identical. The voxel grid's
integer coordinates likewise (six numpy passes a coordinate before, ~10 ms a frame).
Compiled once per machine (``cache=True``: numba keeps the machine code beside this file).
"""

from __future__ import annotations

import numpy as np
from numba import njit


@njit(cache=True, nogil=True)
def roi_points(depth: np.ndarray, rays: np.ndarray, origin: np.ndarray, d_lo: np.float32,
               d_hi: np.float32, lo: np.ndarray, hi: np.ndarray, z_lo: bool, z_hi: bool,
               x: np.ndarray, y: np.ndarray, z: np.ndarray,
               index: np.ndarray) -> int:  # pragma: no cover - compiled
    """Valid pixels of flat float32 ``depth`` (``d_lo`` < d ≤ ``d_hi``; NaN is not) into
    base_link, ``p = origin + d · rays[:, pixel]``, kept iff inside ``lo``–``hi`` (x and y
    always, z's lower and upper bound only where ``z_lo`` / ``z_hi``): written to x, y, z and
    the pixel's flat index in pixel order; returns how many."""
    n = 0
    for i in range(depth.size):
        d = depth[i]
        if not (d > d_lo and d <= d_hi):
            continue
        px = rays[0, i] * d + origin[0]
        if not (px >= lo[0] and px <= hi[0]):
            continue
        py = rays[1, i] * d + origin[1]
        if not (py >= lo[1] and py <= hi[1]):
            continue
        pz = rays[2, i] * d + origin[2]
        if (z_lo and not pz >= lo[2]) or (z_hi and not pz <= hi[2]):
            continue
        x[n] = px
        y[n] = py
        z[n] = pz
        index[n] = i
        n += 1
    return n


@njit(cache=True, nogil=True)
def voxel_index(col: np.ndarray, inv_leaf: float, out: np.ndarray) -> None:  # pragma: no cover
    """Voxel coordinate of every value of one float32 column into ``out`` (int64):
    ``floor(float64(v) · inv_leaf)`` less its minimum, the numpy steps' values in one pass
    and a second for the shift."""
    lo = np.int64(0)
    for k in range(col.size):
        i = np.int64(np.floor(np.float64(col[k]) * inv_leaf))
        out[k] = i
        if k == 0 or i < lo:
            lo = i
    for k in range(col.size):
        out[k] -= lo
