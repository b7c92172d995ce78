"""Row lines from a centre-line mask (seed 000 §2.4): fragments, IoU-Plus merge, filters.

1. **clean-up and fragments**: the mask is cut into horizontal bands; in each band the
   connected components (OpenCV) of at least ``min_px`` pixels are fragments, each reduced
   to its centre, one point (mean x) per image row; a piece whose box is wider than
   ``max_fragment_w_frac`` of the image is two rows that touch or a weed patch, unless it is
   one thin run on (almost) every image row: a row far out at the side, 60–75° from the
   vertical in CRDLD's labels. An image row where a fragment touches the image's left or
   right side is left out (``drop_border_runs``): the side cuts the run, its mean is pulled
   inwards and leans a row leaving the image sideways towards the vertical (SEVENTH's masks,
   one view: CRDLD line-fitting accuracy 65.5 → 69.1 % held out, 79.2 → 78.6 % on the
   training split, whose mean angle error fell 1.82 → 1.18°; centring such runs from their
   inner end instead kept the image rows but left 51–64° outliers). Banding keeps
   two rows that touch far away (perspective) from becoming one component; the merge below
   puts each row back together.
2. **least squares** (eqs. 1–3) per fragment. Seed 000 writes y = m·x + b, which cannot hold
   a vertical row (rows run bottom to top in the image); here every line is x = a·y + b
   (seed axes swapped once: a = 1/m), fitted by the same normal equations with x and y
   exchanged.
3. **IoU-Plus merge** (eqs. 4–7): two lines belong to one row when their expanded boxes
   overlap (2D IoU > 0, eq. 4) or, when they do not, overlap horizontally (H IoU ≥
   ``h_iou_min``, eq. 5), their angles differ by < ``max_dslope_deg`` (ΔSlope) and they
   lie within ``max_dcentroid_frac`` of the image width of each other across the row
   (ΔCentroid). Seed 000 compares centroids; two fragments of one broken row lie far apart
   along it, so here the distance is taken where the two lines meet: both straight fits
   at the middle of the image rows between them. (The shorter one's centroid against the
   longer one's fit, ``dcentroid_junction=False``, misses on curved rows: the long fit,
   extrapolated, leaves the curve; on CRBD's label masks through this chain the junction
   raised CRDA 0.796 → 0.819, with ΔSlope 20° for curved rows' fragments.) Merged lines are refitted on the union of their pixels, until nothing merges. A
   merge must also leave a row one quadratic explains (RMS ≤ ``merge_rms_frac``·W): far
   off, where rows converge, fragments of two rows pass IoU-Plus but bend like no row.
4. **direction filter**: lines more than ``max_angle_deg`` (75°) from the image vertical
   are horizontal noise.
5. **second stage** deduplication: lines sharing image rows whose x at their common middle
   y differs by less
   than ``dedup_px_frac``·W and whose angles differ by < ``dedup_deg``: the one covering
   more pixels stays.
6. **curved rows**: where the straight line's RMS residual exceeds ``curve_rms_px`` a
   quadratic x = c₂y² + c₁y + c₀ is the row model (CRBD's rows are mostly curved).

Every IoU-Plus part and the second stage can be switched off (``LineConfig``), so seed 000
Table 2's ablation can be rerun (``agrihil eval camera-rows --ablation``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import cv2
import numpy as np


@dataclass
class LineConfig:
    bands: int = 8
    min_px_frac: float = 2e-4  # of the image area: smaller fragments are weeds or noise
    max_fragment_w_frac: float = 0.2  # wider band pieces are rows that touch, or weed patches
    max_gap_rows_frac: float = 0.1  # ... unless a gap splits no more of their image rows
    drop_border_runs: bool = True  # image rows where a fragment touches the image's side
    expand_px_frac: float = 0.02  # box expansion (of the image width)
    use_iou: bool = True  # eq. 4
    use_h_iou: bool = True  # eq. 5
    use_dslope: bool = True
    use_dcentroid: bool = True
    h_iou_min: float = 0.1
    max_dslope_deg: float = 20.0  # fragments of a curved CRBD row differ by up to ~20°
    max_dcentroid_frac: float = 0.04
    # ΔCentroid measured where the two lines meet (``d_junction_px``); False: the shorter
    # line's centroid to the longer's fit (``d_centroid_px``), which misses on curved rows
    dcentroid_junction: bool = True
    max_angle_deg: float = 75.0  # from the image vertical (CRDLD labels rows out to 74°)
    second_stage: bool = True
    dedup_px_frac: float = 0.03
    dedup_deg: float = 6.0
    curve_rms_px: float = 1.5
    merge_rms_frac: float = 0.008  # a merged row must fit one quadratic this well (of W)
    # a final row is at least this long (of the image height), along itself: a row far out
    # at the side crosses few image rows. 0.2, not 0.15: the network's short stray lines
    min_rows_frac: float = 0.2


@dataclass
class RowFit:
    """One row in the image: x = poly(y) over [y_top, y_bottom], and the pixels behind it."""

    coef: np.ndarray  # numpy.polyval order: highest power first (degree 1 or 2)
    line: tuple[float, float]  # (a, b) of the straight least-squares fit x = a·y + b
    y_top: float
    y_bottom: float
    pixels: np.ndarray  # (N, 2) x, y: the mask's centre, a point per image row and fragment
    box: tuple[float, float, float, float] = (0.0, 0.0, 0.0, 0.0)  # x, y, w, h (eqs. 6–7)
    centroid: tuple[float, float] = (0.0, 0.0)  # eq. 3
    id: int = -1

    @property
    def coverage(self) -> int:
        """Image rows the line's mask covers (one point per row and fragment)."""
        return len(self.pixels)

    def x_at(self, y: np.ndarray | float) -> np.ndarray:
        """x of the row at image row(s) y; a curve goes on as its tangent beyond its ends
        (a quadratic extrapolated bends away fast)."""
        y = np.asarray(y, float)
        if len(self.coef) < 3:
            return polyval(self.coef, y)
        c2, c1, _ = self.coef
        yc = np.clip(y, self.y_top, self.y_bottom)
        return polyval(self.coef, yc) + (2 * c2 * yc + c1) * (y - yc)

    def x_at_scalar(self, y: float) -> float:
        """:meth:`x_at` of one y in plain floats (the same operations, none of numpy's
        per-call cost: the second stage asks this for every pair of lines)."""
        if len(self.coef) < 3:
            a, b = self.coef
            return float(a * y + b)
        c2, c1, c0 = (float(c) for c in self.coef)
        yc = min(max(y, self.y_top), self.y_bottom)
        return ((c2 * yc + c1) * yc + c0) + (2 * c2 * yc + c1) * (y - yc)

    @property
    def length(self) -> float:
        """Length along the straight fit, in pixels (a row far out at the image's side runs
        nearly across it: few image rows, but as long as the others)."""
        return (self.y_bottom - self.y_top) * math.hypot(1.0, self.line[0])

    @property
    def slope(self) -> float:
        """dx/dy of the straight fit."""
        return self.line[0]

    def line_x(self, y: float) -> float:
        return self.line[0] * y + self.line[1]

    @property
    def angle_deg(self) -> float:
        """Angle from the image vertical (positive: leaning right going down)."""
        return math.degrees(math.atan(self.slope))

    def scaled(self, s: float) -> RowFit:
        """The same row on an image ``s`` times as large (x and y both)."""
        deg = len(self.coef) - 1
        coef = np.array([c * s ** (1 - (deg - k)) for k, c in enumerate(self.coef)])
        bx, by, bw, bh = self.box
        return RowFit(coef, (self.line[0], self.line[1] * s), self.y_top * s, self.y_bottom * s,
                      self.pixels * s, (bx * s, by * s, bw * s, bh * s),
                      (self.centroid[0] * s, self.centroid[1] * s), self.id)

    def shifted(self, dy: float) -> RowFit:
        """The same row ``dy`` pixels lower (a crop's rows in the whole image's pixels):
        x = p(y − dy), expanded."""
        if len(self.coef) < 3:
            a, b = self.coef
            coef = np.array([a, b - a * dy])
        else:
            c2, c1, c0 = self.coef
            coef = np.array([c2, c1 - 2 * c2 * dy, c2 * dy * dy - c1 * dy + c0])
        bx, by, bw, bh = self.box
        return RowFit(coef, (self.line[0], self.line[1] - self.line[0] * dy),
                      self.y_top + dy, self.y_bottom + dy, self.pixels + np.array([0.0, dy]),
                      (bx, by + dy, bw, bh), (self.centroid[0], self.centroid[1] + dy), self.id)

    def polyline(self, n: int = 12) -> np.ndarray:
        """(n, 2) points x, y top to bottom."""
        ys = np.linspace(self.y_top, self.y_bottom, n)
        return np.column_stack([self.x_at(ys), ys])


def polyval(coef: np.ndarray, y: np.ndarray) -> np.ndarray:
    """``np.polyval`` by Horner's rule, the same operations in the same order (so the same
    values) without its array checks, which cost more than the sum on a row's points."""
    out = coef[0] * y if len(coef) > 1 else np.full_like(y, coef[0])
    for c in coef[1:-1]:
        out = (out + c) * y
    return out + coef[-1] if len(coef) > 1 else out


def least_squares(px: np.ndarray) -> tuple[float, float]:
    """Seed 000 eqs. 1–3 with x and y exchanged: x = a·y + b through the centroid."""
    a, b, _, _ = _line_and_centroid(px[:, 0].astype(float), px[:, 1].astype(float))
    return a, b


def _line_and_centroid(x: np.ndarray, y: np.ndarray) -> tuple[float, float, float, float]:
    n = len(x)  # means as ndarray.mean takes them (its sum, over n), without its checks
    xm, ym = float(np.add.reduce(x)) / n, float(np.add.reduce(y)) / n  # eq. 3
    dy = y - ym
    syy = float(dy @ dy)
    a = float((x - xm) @ dy / syy) if syy > 0 else 0.0  # eq. 2
    return a, xm - a * ym, xm, ym


def quadratic(y: np.ndarray, x: np.ndarray) -> np.ndarray:
    """Least-squares x = c₂y² + c₁y + c₀ (numpy.polyval order), by the 3 × 3 normal equations
    in centred, scaled y: np.polyfit gives the same coefficients, but its SVD and checks cost
    more than the fit itself on the few hundred points of a row, tens of times a frame."""
    ym = float(y.mean())
    s = max(float(y.max()) - ym, ym - float(y.min())) or 1.0
    t = (y - ym) / s
    t2 = t * t
    s1, s2, s3, s4 = t.sum(), t2.sum(), t2 @ t, t2 @ t2  # the normal equations' sums
    c2, c1, c0 = np.linalg.solve(np.array([[s4, s3, s2], [s3, s2, s1], [s2, s1, len(t)]]),
                                 np.array([t2 @ x, t @ x, x.sum()]))
    # back from t = (y − ym)/s to y
    return np.array([c2 / s**2, c1 / s - 2 * c2 * ym / s**2,
                     c0 - c1 * ym / s + c2 * ym**2 / s**2])


def fit(px: np.ndarray, cfg: LineConfig, pad: float, curve: bool = False) -> RowFit:
    """The straight fit of ``px``; with ``curve``, a quadratic where the line fits badly."""
    x, y = px[:, 0].astype(float), px[:, 1].astype(float)
    a, b, xm, ym = _line_and_centroid(x, y)
    coef = np.array([a, b])
    y0, y1 = float(np.minimum.reduce(y)), float(np.maximum.reduce(y))
    if curve and cfg.curve_rms_px > 0 and y1 - y0 > 20:
        r = x - (a * y + b)
        rms = math.sqrt(float(np.add.reduce(r * r)) / len(r))
        if rms > cfg.curve_rms_px:
            coef = quadratic(y, x)
    x0, x1 = float(np.minimum.reduce(x)), float(np.maximum.reduce(x))
    return RowFit(coef, (a, b), y0, y1 + 1.0, px,
                  (x0 - pad, y0 - pad, x1 - x0 + 1 + 2 * pad, y1 - y0 + 1 + 2 * pad), (xm, ym))


def fit_many(px: np.ndarray, starts: np.ndarray, pad: float) -> list[RowFit]:
    """:func:`fit` (straight) of each group ``px[starts[k]:starts[k + 1]]`` at once."""
    x, y = px[:, 0], px[:, 1]
    n = np.diff(np.append(starts, len(px)))
    xm = np.add.reduceat(x, starts) / n  # eq. 3
    ym = np.add.reduceat(y, starts) / n
    dy = y - np.repeat(ym, n)
    syy = np.add.reduceat(dy * dy, starts)
    sxy = np.add.reduceat((x - np.repeat(xm, n)) * dy, starts)
    with np.errstate(invalid="ignore", divide="ignore"):
        a = np.where(syy > 0, sxy / syy, 0.0)  # eq. 2
    b = xm - a * ym
    x0, x1 = np.minimum.reduceat(x, starts), np.maximum.reduceat(x, starts)
    y0, y1 = np.minimum.reduceat(y, starts), np.maximum.reduceat(y, starts)
    cut = starts.tolist() + [len(px)]
    groups = [px[i:j] for i, j in zip(cut[:-1], cut[1:])]  # np.split's views, without its cost
    # plain floats, a list per field: indexing numpy scalars cost more than the fits
    return [RowFit(np.array([ak, bk]), (ak, bk), y0k, y1k + 1.0, g,
                   (x0k - pad, y0k - pad, x1k - x0k + 1 + 2 * pad, y1k - y0k + 1 + 2 * pad),
                   (xmk, ymk))
            for ak, bk, y0k, y1k, x0k, x1k, xmk, ymk, g in zip(
                a.tolist(), b.tolist(), y0.tolist(), y1.tolist(), x0.tolist(), x1.tolist(),
                xm.tolist(), ym.tolist(), groups)]


def fragments(mask: np.ndarray, cfg: LineConfig) -> list[RowFit]:
    """Per horizontal band, its connected components as fitted fragments. One labelling of
    the whole mask with an empty row inserted between bands (so nothing connects across a
    band edge) does what one labelling per band did, at one call's overhead.

    Only the columns between the mask's first and last set one are labelled (a vehicle's
    mask is cut to a corridor a third of the image wide): the components, and OpenCV's
    raster order of their labels, are the same; the crop starts on an even column so
    the 2 × 2 blocks OpenCV's 8-connected labelling scans fall as on the whole mask."""
    h, w = mask.shape
    pad = cfg.expand_px_frac * w
    min_px = max(3, int(cfg.min_px_frac * h * w))
    cols = np.flatnonzero(mask.any(axis=0))
    if not len(cols):
        return []
    x0 = int(cols[0]) & ~1
    edges = np.linspace(0, h, cfg.bands + 1).round().astype(int)[1:-1]
    split = np.insert(mask[:, x0:int(cols[-1]) + 1], edges, 0, axis=0)
    n, labels, stats, _ = cv2.connectedComponentsWithStats(split, connectivity=8)
    # the labelled pixels in raster order, as np.nonzero lists them, at a fifth of its cost
    pts = cv2.findNonZero(split).reshape(-1, 2)
    xx, yy = pts[:, 0], pts[:, 1]
    lab = labels[yy, xx]
    xx = xx + x0  # back to mask x
    yy = yy - np.searchsorted(edges + np.arange(len(edges)), yy, side="right")  # back to mask y
    keep = stats[:, cv2.CC_STAT_AREA] >= min_px
    keep[0] = False
    sel = keep[lab]
    # every kept fragment's pixels grouped by (fragment, image row) in one stable sort, so
    # the centres and fits of all fragments come from a few array operations, not a
    # Python loop over the fragments. One point (mean x) per image row and fragment: a
    # mask of any width (a learned one is wider where the network is unsure) then weighs
    # every image row once, and the merge refits a few points per row, not every pixel.
    order = np.argsort(lab[sel], kind="stable")
    lab, xx, yy = lab[sel][order], xx[sel][order], yy[sel][order]
    if not len(lab):
        return []
    new_row = np.concatenate(([True], (lab[1:] != lab[:-1]) | (yy[1:] != yy[:-1])))
    first = np.flatnonzero(new_row)
    counts = np.diff(np.append(first, len(yy)))
    cx = np.add.reduceat(xx.astype(float), first) / counts
    cy, clab = yy[first].astype(float), lab[first]
    starts = np.flatnonzero(np.concatenate(([True], clab[1:] != clab[:-1])))
    # a box wider than max_fragment_w is rows that touch or a weed patch, unless the piece is
    # one thin run on each image row: a row far out at the image's side, 60–75° from the
    # vertical (rows that touch leave a gap between them on most image rows)
    lim = cfg.max_fragment_w_frac * w
    thin = stats[clab[starts], cv2.CC_STAT_WIDTH] <= lim
    rows_n = np.diff(np.append(starts, len(first)))
    xmin, xmax = np.minimum.reduceat(xx, first), np.maximum.reduceat(xx, first)
    if not thin.all():
        across = xmax - xmin + 1
        gap = np.add.reduceat((across - counts > 1).astype(float), starts)
        thin |= ((np.maximum.reduceat(across, starts) <= lim)
                 & (gap <= cfg.max_gap_rows_frac * rows_n))
    ok = np.repeat(thin, rows_n)
    if cfg.drop_border_runs:
        # a run cut by the image's side has its mean pulled inwards: a row leaving the
        # image sideways would lean towards the vertical (1.4° on a 21 px synthetic stroke)
        ok &= (xmin > 0) & (xmax < w - 1)
        left = np.add.reduceat(ok.astype(np.int64), starts)
        ok &= np.repeat((left >= 2) | (left == rows_n), rows_n)  # one point: no direction
    if not ok.all():
        cx, cy, clab = cx[ok], cy[ok], clab[ok]
        if not len(cx):
            return []
        starts = np.flatnonzero(np.concatenate(([True], clab[1:] != clab[:-1])))
    return fit_many(np.column_stack([cx, cy]), starts, pad)


def _overlap(a0: float, a1: float, b0: float, b1: float) -> float:
    return max(0.0, min(a1, b1) - max(a0, b0))


def iou_2d(bi: tuple[float, ...], bj: tuple[float, ...]) -> float:
    """Seed 000 eq. 4 with eqs. 6–7 (boxes x, y, w, h)."""
    iw = _overlap(bi[0], bi[0] + bi[2], bj[0], bj[0] + bj[2])
    ih = _overlap(bi[1], bi[1] + bi[3], bj[1], bj[1] + bj[3])
    inter = iw * ih
    return inter / (bi[2] * bi[3] + bj[2] * bj[3] - inter)


def iou_2d_many(bi: np.ndarray, bj: np.ndarray) -> np.ndarray:
    """:func:`iou_2d` of every box in ``bi`` (n, 4) with every box in ``bj`` (m, 4): (n, m),
    the same arithmetic."""
    bi, bj = bi[:, None, :], bj[None, :, :]
    iw = np.maximum(0.0, np.minimum(bi[..., 0] + bi[..., 2], bj[..., 0] + bj[..., 2])
                    - np.maximum(bi[..., 0], bj[..., 0]))
    ih = np.maximum(0.0, np.minimum(bi[..., 1] + bi[..., 3], bj[..., 1] + bj[..., 3])
                    - np.maximum(bi[..., 1], bj[..., 1]))
    inter = iw * ih
    return inter / (bi[..., 2] * bi[..., 3] + bj[..., 2] * bj[..., 3] - inter)


def h_iou(bi: tuple[float, ...], bj: tuple[float, ...]) -> float:
    """Seed 000 eq. 5: overlap of the boxes' x-ranges."""
    iw = _overlap(bi[0], bi[0] + bi[2], bj[0], bj[0] + bj[2])
    return iw / (bi[2] + bj[2] - iw)


def d_slope_deg(li: RowFit, lj: RowFit) -> float:
    return abs(li.angle_deg - lj.angle_deg)


def d_centroid_px(li: RowFit, lj: RowFit) -> float:
    """Across-row centroid distance: the shorter line's centroid to the longer line's straight
    fit (x at the centroid's y) — the longer line's slope is the one to trust so far out."""
    short, long_ = sorted((li, lj), key=lambda l: l.y_bottom - l.y_top)
    x, y = short.centroid
    return abs(x - long_.line_x(y))


def d_junction_px(li: RowFit, lj: RowFit) -> float:
    """Across-row distance where two lines meet: both straight fits at the middle of the
    image rows between them (of the gap, or of their overlap)."""
    y = 0.5 * (max(li.y_top, lj.y_top) + min(li.y_bottom, lj.y_bottom))
    return abs(li.line_x(y) - lj.line_x(y))


def same_row(li: RowFit, lj: RowFit, cfg: LineConfig, width: int) -> bool:
    """IoU-Plus: the four criteria of seed 000 §2.4, each switchable."""
    if cfg.use_iou or cfg.use_h_iou:
        overlap = cfg.use_iou and iou_2d(li.box, lj.box) > 0
        if not overlap and cfg.use_h_iou:
            overlap = h_iou(li.box, lj.box) >= cfg.h_iou_min
        if not overlap:
            return False
    if cfg.use_dslope and d_slope_deg(li, lj) >= cfg.max_dslope_deg:
        return False
    if cfg.use_dcentroid and (d_junction_px(li, lj) if cfg.dcentroid_junction else
                              d_centroid_px(li, lj)) >= cfg.max_dcentroid_frac * width:
        return False
    return True


def merge(lines: list[RowFit], cfg: LineConfig, width: int) -> list[RowFit]:
    """IoU-Plus merge until no pair merges (the nearest pair along y first).

    The pairwise scan, with :func:`same_row` of every pair scored at the start (on arrays,
    :func:`same_row_pairs`, or on a vehicle's ~15 lines a frame more cheaply in plain
    floats, :func:`_same_row_py`: the same verdicts) and kept current as lines grow: a grown
    line's verdicts on the later lines at once (:func:`_rescore_later`; a pass reads only
    those of its row), the earlier lines' on it at the next pass (:func:`_rescore_earlier`:
    they were scanned already in this one). Only pairs that pass are refitted, in the order
    the scan tries them, so the result is the scan's. A grown line is refitted from its parts' summed
    moments (:func:`_moments`) and boxes; its pixels are joined once, at the end. The scan
    works on Python lists: a line's verdicts, moments and extent are a dozen numbers, where
    numpy's per-call cost was most of the merge's."""
    if not (cfg.use_iou or cfg.use_h_iou or cfg.use_dslope or cfg.use_dcentroid):
        return list(lines)  # the baseline (Table 2 row A): every fragment is a line
    if not lines:
        return []
    pad = cfg.expand_px_frac * width
    rows = sorted(lines, key=lambda l: l.centroid[1])
    n = len(rows)
    props = [list(_props(r)) for r in rows]
    # every line's pixels end to end, once: its moments and its x extent by reduceat (a
    # min and a max per line cost two numpy calls each, ~100 lines a frame)
    px = np.vstack([r.pixels for r in rows])
    starts = np.cumsum([0] + [len(r.pixels) for r in rows[:-1]])
    mom = _moments(px, starts, width).tolist()
    ext = np.column_stack([np.minimum.reduceat(px[:, 0], starts),
                           np.maximum.reduceat(px[:, 0], starts),
                           [r.y_top for r in rows], [r.y_bottom for r in rows]]).tolist()
    parts = [[r.pixels] for r in rows]
    alive = [True] * n
    if n > 32:  # the array version: on a whole image's ~80 fragments it is the cheaper
        p = np.array(props)
        same = same_row_pairs(p, p, cfg, width).tolist()
    else:  # same[i][j], i < j: IoU-Plus's verdict (only those are read)
        same = [[False] * n for _ in range(n)]
        for i in range(n):
            _rescore_later(same[i], i, props, alive, cfg, width)
    grown: set[int] = set()  # lines grown in this pass
    while True:
        for g in grown:  # the earlier lines' verdicts on what grew: current for this pass
            if alive[g]:
                _rescore_earlier(same, g, props, alive, cfg, width)
        grown = set()
        for i in range(n):
            if not alive[i]:
                continue
            for j in range(i + 1, n):
                if not (alive[j] and same[i][j]):
                    continue
                ei, ej = ext[i], ext[j]
                lo = min(ei[2], ej[2])
                hi = max(ei[3], ej[3]) - 1.0  # the pixels' last y
                m = [u + v for u, v in zip(mom[i], mom[j])]
                if _one_curve(m, hi - lo, cfg, width):
                    mom[i] = m
                    ext[i] = [min(ei[0], ej[0]), max(ei[1], ej[1]), lo, hi + 1.0]
                    parts[i] += parts[j]
                    props[i] = _grown_props(m, ext[i], pad, width)
                    alive[j] = False  # the grown line goes on along the row; the outer
                    grown.add(i)  # loop comes back for what it reaches only now
                    _rescore_later(same[i], i, props, alive, cfg, width)
        if not grown:
            break
    return [rows[i] if len(parts[i]) == 1 else _grown_row(props[i], ext[i], parts[i])
            for i in range(n) if alive[i]]


def _rescore_later(verdict: list[bool], i: int, props: list[list[float]], alive: list[bool],
                   cfg: LineConfig, width: int) -> None:
    """Line ``i``'s verdicts (``verdict``, its row of the merge's table) on every later live
    line, :func:`_same_row_py`; boxes apart in x (most pairs: its first test) without the
    call."""
    p = props[i]
    pl, pr = p[0], p[0] + p[2]
    x_test = cfg.use_iou or cfg.use_h_iou
    for k in range(i + 1, len(props)):
        if alive[k]:
            q = props[k]
            verdict[k] = (not (x_test and (q[0] >= pr or pl >= q[0] + q[2]))
                          and _same_row_py(p, q, cfg, width))


def _rescore_earlier(same: list[list[bool]], g: int, props: list[list[float]],
                     alive: list[bool], cfg: LineConfig, width: int) -> None:
    """Every earlier live line's verdict on line ``g`` (column ``g`` of the merge's table),
    as :func:`_rescore_later`."""
    q = props[g]
    ql, qr = q[0], q[0] + q[2]
    x_test = cfg.use_iou or cfg.use_h_iou
    for k in range(g):
        if alive[k]:
            p = props[k]
            same[k][g] = (not (x_test and (ql >= p[0] + p[2] or p[0] >= qr))
                          and _same_row_py(p, q, cfg, width))


def _grown_props(m: list[float], ext: list[float], pad: float, width: int) -> list[float]:
    """:func:`_props` of a merged line from its summed moments (t = y/W − 0.5) and its
    pixels' extent (x min, x max, y top, y bottom): :func:`fit` without the pixels."""
    n, s1, s2, _, _, sx, stx, _, _ = m
    tm, xm = s1 / n, sx / n
    stt = s2 - s1 * tm
    alpha = (stx - s1 * xm) / stt if stt > 1e-12 * n else 0.0  # eq. 2, in t
    a = alpha / width
    ym = (tm + 0.5) * width
    b = xm - a * ym
    x0, x1, y0, y_bottom = ext
    y1 = y_bottom - 1.0
    return [x0 - pad, y0 - pad, x1 - x0 + 1 + 2 * pad, y1 - y0 + 1 + 2 * pad,
            math.degrees(math.atan(a)), xm, ym, a, b, y_bottom - y0]


def _grown_row(props: list[float], ext: list[float], parts: list[np.ndarray]) -> RowFit:
    bx, by, bw, bh, _, cx, cy, a, b, _ = props
    return RowFit(np.array([a, b]), (a, b), ext[2], ext[3], np.vstack(parts),
                  (bx, by, bw, bh), (cx, cy))


_PROPS = ("bx", "by", "bw", "bh", "angle", "cx", "cy", "a", "b", "extent")


def _props(r: RowFit) -> tuple[float, ...]:
    """What IoU-Plus reads of a line, in ``_PROPS`` order."""
    return (*r.box, r.angle_deg, *r.centroid, *r.line, r.y_bottom - r.y_top)


def same_row_pairs(li: np.ndarray, lj: np.ndarray, cfg: LineConfig, width: int) -> np.ndarray:
    """:func:`same_row` of every line of ``li`` (rows of ``_props``) as the first with every
    line of ``lj`` as the second, (n, m), the same arithmetic on arrays; with an overlap
    criterion on, boxes apart in x fail (the scan never scored them)."""
    p, q = li[:, None, :].T, lj[None, :, :].T  # (k, 1, n) and (k, m, 1): each property
    ok = np.ones((len(lj), len(li)), bool)  # transposed (m, n) until the end
    if cfg.use_iou or cfg.use_h_iou:
        ok &= ~((q[0] >= p[0] + p[2]) | (p[0] >= q[0] + q[2]))
        overlap = np.zeros_like(ok)
        if cfg.use_iou:  # eq. 4
            overlap = iou_2d_many(lj[:, :4], li[:, :4]) > 0  # symmetric
        if cfg.use_h_iou:  # eq. 5
            iw = np.maximum(0.0, np.minimum(p[0] + p[2], q[0] + q[2]) - np.maximum(p[0], q[0]))
            overlap |= iw / (p[2] + q[2] - iw) >= cfg.h_iou_min
        ok &= overlap
    if cfg.use_dslope:
        ok &= np.abs(p[4] - q[4]) < cfg.max_dslope_deg
    if cfg.use_dcentroid and cfg.dcentroid_junction:  # as d_junction_px
        y = 0.5 * (np.maximum(p[1], q[1]) + np.minimum(p[1] + p[3], q[1] + q[3]))
        ok &= np.abs((p[7] - q[7]) * y + p[8] - q[8]) < cfg.max_dcentroid_frac * width
    elif cfg.use_dcentroid:  # as d_centroid_px: the shorter line's centroid, the longer's fit
        short_i = p[9] <= q[9]
        sx, sy = np.where(short_i, p[5], q[5]), np.where(short_i, p[6], q[6])
        la, lb = np.where(short_i, q[7], p[7]), np.where(short_i, q[8], p[8])
        ok &= np.abs(sx - (la * sy + lb)) < cfg.max_dcentroid_frac * width
    return ok.T


def same_row_one(li: np.ndarray, lj: np.ndarray, cfg: LineConfig, width: int) -> np.ndarray:
    """:func:`same_row_pairs` of one line ``li`` (a row of ``_props``) with every line of
    ``lj``, (m,): the same arithmetic in plain floats (:func:`_same_row_py`)."""
    p = li.tolist()
    return np.array([_same_row_py(p, q, cfg, width) for q in lj.tolist()], bool)


def _same_row_py(p: list[float], q: list[float], cfg: LineConfig, width: int) -> bool:
    """:func:`same_row_pairs` of line ``p`` (as the first) and ``q`` (``_props`` lists), in
    plain floats: the merge asks this a few hundred times a frame, one pair at a time,
    where numpy's per-call cost would be most of the array version's."""
    p0, p1, p2, p3, p4, p5, p6, p7, p8, p9 = p
    q0, q1, q2, q3, q4, q5, q6, q7, q8, q9 = q
    if cfg.use_iou or cfg.use_h_iou:
        if q0 >= p0 + p2 or p0 >= q0 + q2:
            return False
        iw = max(0.0, min(q0 + q2, p0 + p2) - max(q0, p0))
        overlap = False
        if cfg.use_iou:  # eq. 4, as iou_2d_many
            inter = iw * max(0.0, min(q1 + q3, p1 + p3) - max(q1, p1))
            overlap = inter / (q2 * q3 + p2 * p3 - inter) > 0
        if not overlap and cfg.use_h_iou:  # eq. 5
            overlap = iw / (p2 + q2 - iw) >= cfg.h_iou_min
        if not overlap:
            return False
    if cfg.use_dslope and not abs(p4 - q4) < cfg.max_dslope_deg:
        return False
    dc_max = cfg.max_dcentroid_frac * width
    if cfg.use_dcentroid and cfg.dcentroid_junction:
        y = 0.5 * (max(p1, q1) + min(p1 + p3, q1 + q3))
        return abs((p7 - q7) * y + p8 - q8) < dc_max
    if cfg.use_dcentroid:
        sx, sy, la, lb = (p5, p6, q7, q8) if p9 <= q9 else (q5, q6, p7, p8)
        return abs(sx - (la * sy + lb)) < dc_max
    return True


def _moments(px: np.ndarray, starts: np.ndarray, width: int) -> np.ndarray:
    """Per line (its pixels ``px[starts[k]:starts[k + 1]]``), the sums a least-squares fit
    of x(t) needs, t = y/W − 0.5 (a fixed, well-scaled origin, so two lines' sums add up to
    their union's): n, Σt…Σt⁴, Σx, Σtx, Σt²x, Σx²."""
    x, t = px[:, 0], px[:, 1] / width - 0.5
    t2 = t * t
    cols = np.column_stack([np.ones_like(t), t, t2, t2 * t, t2 * t2, x, t * x, t2 * x, x * x])
    return np.add.reduceat(cols, starts, axis=0)


def _one_curve(m: list[float], y_span: float, cfg: LineConfig, width: int) -> bool:
    """Whether a quadratic x(y) (a line when the pixels span ≤ 20 image rows) explains the
    union of two lines' pixels, from their summed :func:`_moments`: where rows converge far
    away, fragments of two rows pass IoU-Plus, but together they bend like no row. The
    squared residual is Σx² − cᵀb of the normal equations A c = b."""
    if cfg.merge_rms_frac <= 0:
        return True
    n, s1, s2, s3, s4, sx, stx, st2x, sxx = m
    explained = sx * sx / n  # x = mean: every pixel on one image row
    if y_span > 20:  # Cramer's rule on the symmetric 3 × 3 system (numpy's solve costs more)
        m00, m01, m02 = s2 * n - s1 * s1, s3 * n - s2 * s1, s3 * s1 - s2 * s2
        det = s4 * m00 - s3 * m01 + s2 * m02
        if abs(det) > 1e-12 * n ** 3:
            c2 = (st2x * m00 - s3 * (stx * n - s1 * sx) + s2 * (stx * s1 - s2 * sx)) / det
            c1 = (s4 * (stx * n - s1 * sx) - st2x * m01 + s2 * (s3 * sx - s2 * stx)) / det
            c0 = (s4 * (s2 * sx - s1 * stx) - s3 * (s3 * sx - s2 * stx) + st2x * m02) / det
            explained = c2 * st2x + c1 * stx + c0 * sx
    else:
        det = s2 * n - s1 * s1
        if det > 1e-12 * n * n:
            c1, c0 = (stx * n - s1 * sx) / det, (s2 * sx - s1 * stx) / det
            explained = c1 * stx + c0 * sx
    return math.sqrt(max(0.0, sxx - explained) / n) <= cfg.merge_rms_frac * width


def direction_filter(lines: list[RowFit], cfg: LineConfig) -> list[RowFit]:
    return [l for l in lines if abs(l.angle_deg) <= cfg.max_angle_deg]


def deduplicate(lines: list[RowFit], cfg: LineConfig, width: int) -> list[RowFit]:
    """Second stage: of lines close in x (at their shared middle y) and angle, the largest."""
    keep: list[RowFit] = []
    for l in sorted(lines, key=lambda l: -l.coverage):
        dup = False
        for k in keep:
            top, bottom = max(l.y_top, k.y_top), min(l.y_bottom, k.y_bottom)
            if bottom <= top:
                continue  # one above the other: fragments of a row, not two lines on it
            y = 0.5 * (top + bottom)
            if (abs(l.x_at_scalar(y) - k.x_at_scalar(y)) < cfg.dedup_px_frac * width
                    and d_slope_deg(l, k) < cfg.dedup_deg):
                dup = True
                break
        if not dup:
            keep.append(l)
    return keep


def fit_rows(mask: np.ndarray, cfg: LineConfig | None = None) -> list[RowFit]:
    """The whole §2.4 chain on one mask; rows left to right (at the image bottom)."""
    cfg = cfg or LineConfig()
    h, w = mask.shape
    rows = merge(fragments(mask, cfg), cfg, w)
    rows = direction_filter(rows, cfg)
    if cfg.second_stage:
        rows = deduplicate(rows, cfg, w)
    rows = [r for r in rows if r.length >= cfg.min_rows_frac * h]
    rows = [fit(r.pixels, cfg, cfg.expand_px_frac * w, curve=True) for r in rows]
    return sorted(rows, key=lambda r: r.x_at_scalar(r.y_bottom))


def ablation_configs(base: LineConfig | None = None) -> dict[str, LineConfig]:
    """Seed 000 Table 2's rows A–D on this pipeline."""
    b = base or LineConfig()
    off = dict(use_iou=False, use_h_iou=False, use_dslope=False, use_dcentroid=False,
               second_stage=False)
    return {
        # the seed's baseline: one line per connected component of the whole mask (the bands
        # exist only for the merge to put rows back together)
        "A_baseline": replace(b, **off, bands=1),
        "B1_iou_hiou": replace(b, **{**off, "use_iou": True, "use_h_iou": True}),
        "B2_iou_hiou_dslope": replace(b, **{**off, "use_iou": True, "use_h_iou": True,
                                             "use_dslope": True}),
        "B3_iou_hiou_dcentroid": replace(b, **{**off, "use_iou": True, "use_h_iou": True,
                                                "use_dcentroid": True}),
        "B4_dslope_dcentroid": replace(b, **{**off, "use_dslope": True, "use_dcentroid": True}),
        "C_iou_plus": replace(b, second_stage=False),
        "D_iou_plus_dedup": b,
    }


__all__ = ["LineConfig", "RowFit", "fit_rows", "fragments", "merge", "same_row", "iou_2d",
           "iou_2d_many", "h_iou", "deduplicate", "direction_filter", "ablation_configs", "least_squares",
           "same_row_pairs", "same_row_one"]
