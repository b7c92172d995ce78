"""The stereo model's per-pixel loops (:mod:`agrihil.sim.stereo`), compiled by numba.

Why hand-written loops and not numpy: the disparity model is ~20 elementwise steps and the
left/right check a running minimum along each row; as numpy temporaries they cost 9–13 ms a
frame at 640×400 and ~40 at 1280×720 (each step a pass over 1–4 MB, and numpy's
``minimum.accumulate`` is a scalar loop, so the check went through OpenCV's erode/dilate over
a window). One compiled pass per pixel does the same float32 arithmetic in the same order,
so the outputs are bit-identical to the numpy formulation of before (checked on whole
frames of three scenarios: issue 14's note).
Compiled once per machine (``cache=True``: numba keeps the machine code beside this file).
"""

from __future__ import annotations

import numpy as np
from numba import njit

_F32_INF = np.float32(np.inf)


@njit(cache=True, nogil=True, error_model="numpy")  # x/0 = inf, as numpy
def hidden_rows(z: np.ndarray, half_fb: np.float32, tol_px: np.float32,
                hidden: np.ndarray) -> None:  # pragma: no cover - compiled
    """The left/right check of :func:`agrihil.sim.stereo.occluded` into ``hidden`` (H, W
    bool): from the right imager pixel u lands at x = u − d/2 (d/2 = ``half_fb`` / z; 0
    where nothing was hit) and is hidden iff a pixel right of it lands left of x − tol;
    mirrored for the left imager. The running minimum over the whole row to the right is the
    erode of before (a pixel beyond its window cannot cross over)."""
    H, W = z.shape
    half = np.empty(W, np.float32)
    for v in range(H):
        for u in range(W):
            zz = z[v, u]
            half[u] = half_fb / zz if (zz > 0) and (zz < _F32_INF) else np.float32(0.0)
        m = _F32_INF
        for u in range(W - 1, -1, -1):
            x = np.float32(u) - half[u]
            hidden[v, u] = m < x - tol_px
            m = min(m, x)
        m = -_F32_INF
        for u in range(W):
            x = np.float32(u) + half[u]
            if m > x + tol_px:
                hidden[v, u] = True
            m = max(m, x)


@njit(cache=True, nogil=True, error_model="numpy")  # x/0 = inf, as numpy
def measure_pixels(z: np.ndarray, seen: np.ndarray, cost: np.ndarray, n_cost: np.ndarray,
                   n_disp: np.ndarray, n_hole: np.ndarray, fb: np.float32, sig_slope: np.float32,
                   sig0: np.float32, inv_step: np.float32, step: np.float32, min_d: np.float32,
                   min_z: np.float32, max_z: np.float32, threshold: np.float32,
                   hole_q: np.float32, depth: np.ndarray,
                   conf: np.ndarray) -> None:  # pragma: no cover - compiled
    """:meth:`agrihil.sim.stereo.StereoModel.measure` per pixel: ``cost`` the matching cost
    from contrast (0..255 before noise), ``step`` 0 for continuous disparity, ``max_z`` inf
    for no range limit, ``hole_q`` inf for no dropouts; writes ``depth`` (NaN = invalid) and
    ``conf`` (both C-contiguous: written through flat views)."""
    # one flat loop with no branch that depends on the data (`|` for `or`, the step test
    # hoisted): LLVM vectorises it, where the short-circuit `or` chain inside two loops ran
    # a pixel at a time on mispredicted branches (640×400: ~1.3–2.9 ms, now ~0.35; the same
    # float32 operations in the same order, so the same bits)
    zf, sf, cf = z.ravel(), seen.ravel(), cost.ravel()
    ncf, ndf, nhf = n_cost.ravel(), n_disp.ravel(), n_hole.ravel()
    df, of = depth.ravel(), conf.ravel()
    quantise = step > 0
    for i in range(zf.size):
        zz = zf[i]
        d = fb / zz  # inf depth → 0 disparity
        c = cf[i] + ncf[i] * np.float32(12.0)
        c = min(max(c, np.float32(0.0)), np.float32(255.0))
        # matching noise rises as texture fades: ×1 on texture, ×3 where the cost is high
        s = c * sig_slope
        s += sig0
        s *= ndf[i]
        d += s
        if quantise:
            d = np.float32(np.rint(d * inv_step)) * step
        dz = fb / d
        bad = ((d < min_d) | (dz < min_z) | (c > threshold) | (not sf[i])
               | (dz > max_z) | (nhf[i] > hole_q))
        df[i] = np.float32(np.nan) if bad else dz
        hit = (zz > 0) & (zz < _F32_INF)  # finite and in front (NaN: neither)
        of[i] = np.uint8(c) if hit else np.uint8(255)
