"""Accuracy of image row detections: CRBD's CRDA and seed 000's line-fitting measures.

- **CRDA** (Vidović et al. 2016, CRBD ``CRDA.m``, transcribed in
  ``../shared/realdata/CRBD/README.md``): for shifts s = −⌊A/m⌋ … ⌊A/m⌋,
  score(s) = 1/(mN) Σ_j Σ_i max(1 − ((u*_{j,i,s} − U[v0+j, i])/(σ d_j))², 0) with
  u* = c_j + (s + i)·d_j + 160; CRDA = max_s score(s); m = 3, σ = 0.1, A = 9.
- **line fitting** (seed 000 §3.3, eqs. 15–16): a predicted row is correct when its mean
  perpendicular error to the labelled centre line (eq. 15, over N points of the predicted
  line) is < 14 px at 512 × 512 and its angle differs by < 3° (eq. 16). Labelled lines come
  from a label mask (white centre lines on black): connected components of the thresholded
  label below the image row where the rows stop touching, the mean x per image row each.
- **Table 2 counts**: AvgLines (lines per frame), FP (predicted lines with no labelled row
  of their own: a second line on a row, or none), FAF = FP per frame (%), Frag (labelled rows
  covered by more than one predicted line, or none).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import cv2
import numpy as np
from scipy.optimize import linear_sum_assignment

from agrihil.perception.rows_camera.lines import RowFit


def crda(u: np.ndarray, gt: np.ndarray, m: int = 3, sigma: float = 0.1, a: int = 9) -> float:
    """CRBD's CRDA of one image: ``u`` (240, m) detections, ``gt`` (N, 2) columns c, d."""
    gt = np.asarray(gt, float).reshape(-1, 2)
    n = len(gt)
    c, d = gt[:, 0], gt[:, 1]
    v0 = u.shape[0] - n
    uu = np.asarray(u, float)[v0:, :m]  # (N, m)
    i = np.arange(m) - (m - 1) // 2
    best = 0.0
    for s in range(-(a // m), a // m + 1):
        ustar = c[:, None] + (s + i[None, :]) * d[:, None] + 160.0
        e = (ustar - uu) / (sigma * d[:, None])
        best = max(best, float(np.maximum(1.0 - e * e, 0.0).sum() / (m * n)))
    return best


# --------------------------------------------------------------------------- labelled lines


@dataclass
class LabelRow:
    """A labelled centre line: mean x per image row (points (N, 2) x, y) and its line."""

    points: np.ndarray
    a: float  # x = a·y + b
    b: float


def label_rows(label: np.ndarray, min_px: int = 30) -> list[LabelRow]:
    """The labelled rows of a label mask (uint8; > 127 is a centre line). Labelled rows
    converge towards a vanishing point and touch there, so the mask is cut below the image
    row (tried every 1/16 of the height, upper half) from which it has the most connected
    components; each component's mean x per image row is its centre line."""
    fg = (np.asarray(label) > 127).astype(np.uint8)
    h = fg.shape[0]
    best: tuple[int, int, np.ndarray, np.ndarray] | None = None
    for cut in range(0, h // 2 + 1, max(1, h // 16)):
        n, lab, stats, _ = cv2.connectedComponentsWithStats(fg[cut:], connectivity=8)
        big = int(np.sum((stats[1:, cv2.CC_STAT_AREA] >= min_px)
                         & (stats[1:, cv2.CC_STAT_HEIGHT] >= 10)))
        if best is None or big > best[0]:
            best = (big, cut, lab, stats)
    assert best is not None
    _, cut, lab, stats = best
    out = []
    for k in range(1, len(stats)):
        if stats[k, cv2.CC_STAT_AREA] < min_px or stats[k, cv2.CC_STAT_HEIGHT] < 10:
            continue
        yy, xx = np.nonzero(lab == k)
        ys = np.unique(yy)
        xs = np.bincount(yy, weights=xx)[ys] / np.bincount(yy)[ys]
        ys = ys + cut
        a, b = np.polyfit(ys.astype(float), xs, 1)
        out.append(LabelRow(np.column_stack([xs, ys.astype(float)]), float(a), float(b)))
    return out


def mpe_px(row: RowFit, lab: LabelRow, n: int = 20) -> float:
    """Seed 000 eq. 15: mean distance of N points of the predicted line to the labelled line
    A·x + B·y + C = 0 (here x − a·y − b = 0), over the rows both cover."""
    y0, y1 = max(row.y_top, lab.points[:, 1].min()), min(row.y_bottom, lab.points[:, 1].max())
    if y1 <= y0:
        y0, y1 = row.y_top, row.y_bottom
    ys = np.linspace(y0, y1, n)
    xs = row.x_at(ys)
    return float(np.mean(np.abs(xs - lab.a * ys - lab.b)) / math.hypot(1.0, lab.a))


def angle_deg(row: RowFit, lab: LabelRow) -> float:
    """Seed 000 eq. 16 on the two lines' end points (both as x = a·y + b: same angle)."""
    return abs(math.degrees(math.atan(row.slope) - math.atan(lab.a)))


@dataclass
class LineScores:
    """Seed 000 Tables 1–2 samples, collected image by image."""

    images: int = 0
    predicted: int = 0
    labelled: int = 0
    correct: int = 0
    fp: int = 0
    frag: int = 0
    angle: list[float] = field(default_factory=list)
    mpe: list[float] = field(default_factory=list)
    per_image: list[tuple[str, float]] = field(default_factory=list)

    def add(self, name: str, rows: list[RowFit], labels: list[LabelRow], scale: float,
            mpe_max_px: float = 14.0, angle_max_deg: float = 3.0) -> None:
        """One image; ``scale`` turns its pixels into 512 × 512 ones (the seed's threshold)."""
        self.images += 1
        self.predicted += len(rows)
        self.labelled += len(labels)
        if not labels:
            self.fp += len(rows)
            self.per_image.append((name, 0.0 if rows else 1.0))
            return
        cost = np.array([[mpe_px(r, l) * scale for l in labels] for r in rows]).reshape(
            len(rows), len(labels))
        ri, li = linear_sum_assignment(cost) if len(rows) else (np.zeros(0, int), np.zeros(0, int))
        matched = set()
        good = 0
        for r, l in zip(ri, li):
            if cost[r, l] > 3 * mpe_max_px:
                continue  # too far to be this row: a false line
            matched.add(int(r))
            e, th = float(cost[r, l]), angle_deg(rows[r], labels[l])
            self.mpe.append(e)
            self.angle.append(th)
            if e < mpe_max_px and th < angle_max_deg:
                good += 1
        self.correct += good
        self.fp += len(rows) - len(matched)
        # a labelled row that more than one predicted line lies on, or none
        near = (cost < 3 * mpe_max_px).sum(axis=0) if len(rows) else np.zeros(len(labels))
        self.frag += int(np.sum(near != 1))
        self.per_image.append((name, good / len(labels)))

    def figures(self) -> dict[str, float]:
        a = np.asarray(self.angle)
        return {
            "line_fitting_accuracy_pct": 100.0 * self.correct / self.labelled if self.labelled else math.nan,
            "angle_error_max_deg": float(a.max()) if len(a) else math.nan,
            "angle_error_mean_deg": float(a.mean()) if len(a) else math.nan,
            "angle_error_sd_deg": float(a.std(ddof=1)) if len(a) > 1 else math.nan,
            "angle_error_rmse_deg": float(np.sqrt(np.mean(a ** 2))) if len(a) else math.nan,
            "mean_perpendicular_error_px": float(np.mean(self.mpe)) if self.mpe else math.nan,
            "avg_lines_count": self.predicted / self.images if self.images else math.nan,
            "avg_labelled_lines_count": self.labelled / self.images if self.images else math.nan,
            "fp_count": self.fp,
            "faf_pct": 100.0 * self.fp / self.images if self.images else math.nan,
            "frag_count": self.frag,
            "images_count": self.images,
        }
