"""Row-line tracking across frames (seed 000 §2.5): Kalman filter + Hungarian assignment.

Each track is a Kalman filter (eqs. 8–12) on x = (μx, μy, a, h, vx, vy): the line's centroid,
its slope a = dx/dy (seed 000's m with the image axes swapped, see ``lines``), its vertical
extent h, and the centroid's velocity, under eq. 13's constant-velocity transition (the
centroid moves by its velocity each frame; slope and extent are held). Detections are
z = (μx, μy, a, h). Association: ``scipy.optimize.linear_sum_assignment`` on eq. 14,
C = β₁(1 − IoU(B, B′)) + β₂‖μ − μ′‖/W + β₃|a − a′| with β = (0.5, 0.3, 0.2); a pair costing
more than ``max_cost`` is no match. Track states: ``initial`` (new), ``active`` (matched
again), ``inactive`` (missed); a track missed more than ``max_missed`` (3) frames in a row is
removed, so a row lost for up to three frames keeps its id. A filterpy-style library would
add a dependency for 20 lines of matrix algebra on a 6-state model, so the filter is written
out here, and in scalars: with H picking the first four states and P, Q, R diagonal at the
start, eqs. 8–12 never couple more than a position and its velocity, so the 6 × 6 filter is
two 2-state filters (μx, vx), (μy, vy) and two 1-state ones (a, h): the matrix form's
nonzero products (equal to ~1e-16, the rounding of sums taken in another order), without
numpy's per-call cost on 4 × 4 and 6 × 6 matrices (a dozen calls a track and frame, most of
the tracker's time). The association costs are plain floats too.

Births: seed 000 starts a track on every detection left unmatched. When the line stage hands
over one row as two lines (a piece of it, and the rest joined to a stray piece where rows
converge — a segmenter whose mask bridges rows far off does this; their angles differ by
more than the second stage's 6°), the Hungarian gives the row's track one of them and the
other, born a new track, took the row over the next frame: an ID switch (issue #16: every
switch of the SEVENTH checkpoint on the simulated paddies, and the shipped one's on other
seeds). So an unmatched line that meets a line held this frame — matched by a track, or
born before it (the longer first) — at the lower end of the image rows the two share
(within ``dup_px_frac``·W: near the camera rows lie furthest apart, far off they converge)
is that row again: it is dropped, not born (``suppress_duplicates``; False is seed 000's
tracker). No eq. 14 cost is asked: the bent line's box, centred on its pixels' centroid,
costs more than ``max_cost`` against the row's own track as often as not.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from scipy.optimize import linear_sum_assignment

from agrihil.perception.rows_camera.lines import RowFit


@dataclass
class TrackerConfig:
    betas: tuple[float, float, float] = (0.5, 0.3, 0.2)  # seed 000 eq. 14
    max_cost: float = 0.45
    max_missed: int = 3
    suppress_duplicates: bool = True  # an unmatched second line on a matched row: no birth
    dup_px_frac: float = 0.03  # of W; the line stage's second-stage distance (dedup_px_frac)
    q_pos_px: float = 2.0  # process noise per frame (px, slope, px)
    q_slope: float = 0.02
    q_extent_px: float = 5.0
    q_vel_px: float = 1.0
    r_pos_px: float = 3.0  # detection noise
    r_slope: float = 0.05
    r_extent_px: float = 10.0


@dataclass
class Track:
    """One row's filter. ``x`` = (μx, μy, a, h, vx, vy); ``P`` = the covariance's nonzero
    entries: the (μx, vx) block (p00, p04, p40, p44), the (μy, vy) block likewise, then the
    variances of a and h."""

    id: int
    x: list[float]
    P: list[float]
    state: str = "initial"  # initial | active | inactive
    hits: int = 1
    missed: int = 0
    row: RowFit | None = None  # the last detection matched


def measurement(r: RowFit) -> list[float]:
    mx, my = r.centroid
    return [mx, my, r.slope, r.y_bottom - r.y_top]


def line_box(m: list[float]) -> tuple[float, float, float, float]:
    """The line box (x, y, w, h) of (μx, μy, a, h, …) (a track's prediction or a
    detection): the line's end points at μy ± h/2."""
    mx, my, a, h = m[:4]
    x0, x1 = mx - a * h / 2, mx + a * h / 2
    return min(x0, x1), my - h / 2, abs(x1 - x0) + 1.0, max(h, 1.0)


@dataclass
class RowTracker:
    width: int
    cfg: TrackerConfig = field(default_factory=TrackerConfig)
    tracks: list[Track] = field(default_factory=list)
    next_id: int = 0

    def __post_init__(self) -> None:
        c = self.cfg
        self.q = [c.q_pos_px ** 2, c.q_pos_px ** 2, c.q_slope ** 2, c.q_extent_px ** 2,
                  c.q_vel_px ** 2, c.q_vel_px ** 2]  # diag Q
        self.r = [c.r_pos_px ** 2, c.r_pos_px ** 2, c.r_slope ** 2, c.r_extent_px ** 2]  # diag R

    def costs(self, rows: list[RowFit]) -> np.ndarray:
        """Seed 000 eq. 14 of every track (rows) against every detection (columns), in plain
        floats (a few tracks and rows a frame: numpy's per-call cost was most of it)."""
        b1, b2, b3 = self.cfg.betas
        z = [measurement(r) for r in rows]
        zb = [line_box(m) for m in z]
        out = []
        for t in self.tracks:
            x = t.x
            p0, p1, p2, p3 = line_box(x)
            line = []
            for m, (q0, q1, q2, q3) in zip(z, zb):
                iw = max(0.0, min(p0 + p2, q0 + q2) - max(p0, q0))  # eq. 14's IoU, as iou_2d
                ih = max(0.0, min(p1 + p3, q1 + q3) - max(p1, q1))
                inter = iw * ih
                iou = inter / (p2 * p3 + q2 * q3 - inter)
                dist = math.hypot(x[0] - m[0], x[1] - m[1]) / self.width
                line.append(b1 * (1.0 - iou) + b2 * dist + b3 * abs(x[2] - m[2]))
            out.append(line)
        return np.array(out)

    def _new(self, r: RowFit) -> Track:
        c = self.cfg
        t = Track(self.next_id, [*measurement(r), 0.0, 0.0],
                  [c.r_pos_px ** 2, 0.0, 0.0, 10.0 ** 2, c.r_pos_px ** 2, 0.0, 0.0, 10.0 ** 2,
                   c.r_slope ** 2, c.r_extent_px ** 2], row=r)
        self.next_id += 1
        return t

    def predict(self, t: Track) -> None:
        """Eqs. 8–9, x = A x, P = A P Aᵀ + Q, with eq. 13's A: each position moves by its
        velocity."""
        x, P, q = t.x, t.P, self.q
        for k, o in ((0, 0), (1, 4)):  # (μx, vx), (μy, vy): P entries o … o + 3
            p00, p04, p40, p44 = P[o:o + 4]
            x[k] = x[k] + x[k + 4]
            P[o:o + 4] = (p00 + p40 + (p04 + p44) + q[k], p04 + p44, p40 + p44,
                          p44 + q[k + 4])
        P[8] += q[2]
        P[9] += q[3]

    def correct(self, t: Track, z: list[float]) -> None:
        """Eqs. 10–12: K = P Hᵀ (H P Hᵀ + R)⁻¹, x += K (z − H x), P = (I − K H) P."""
        x, P, r = t.x, t.P, self.r
        for k, o in ((0, 0), (1, 4)):
            p00, p04, p40, p44 = P[o:o + 4]
            s = p00 + r[k]
            k0, k1 = p00 / s, p40 / s
            e = z[k] - x[k]
            x[k], x[k + 4] = x[k] + k0 * e, x[k + 4] + k1 * e
            P[o:o + 4] = ((1.0 - k0) * p00, (1.0 - k0) * p04, p40 - k1 * p00, p44 - k1 * p04)
        for k, o in ((2, 8), (3, 9)):
            g = P[o] / (P[o] + r[k])
            x[k] = x[k] + g * (z[k] - x[k])
            P[o] = (1.0 - g) * P[o]

    def duplicate(self, r: RowFit, seen: RowFit) -> bool:
        """``r`` lies on the row of ``seen`` (a detection matched this frame): the two
        share image rows and meet at the lower end of them."""
        top, bottom = max(r.y_top, seen.y_top), min(r.y_bottom, seen.y_bottom)
        return bottom > top and (abs(r.x_at_scalar(bottom) - seen.x_at_scalar(bottom))
                                 < self.cfg.dup_px_frac * self.width)

    def unique(self, rows: list[RowFit], new: list[int], held: list[RowFit]) -> list[int]:
        """Of the unmatched ``rows[j]``, j in ``new``, those on no row ``held`` this frame
        (by a matched track, or by a longer new line: of two lines on a row seen for the
        first time the longer is born, as the second stage keeps the larger)."""
        keep = []
        for j in sorted(new, key=lambda j: -rows[j].coverage):
            if not any(self.duplicate(rows[j], k) for k in held):
                keep.append(j)
                held.append(rows[j])
        return sorted(keep)

    def update(self, rows: list[RowFit]) -> list[Track]:
        """One frame: predict (eqs. 8–9), assign (eq. 14), correct (eqs. 10–12); the tracks
        that are shown: matched this frame, or missed for at most ``max_missed`` frames
        (their prediction). Each matched row gets its track's id; a duplicate of a matched
        row (see the module docstring) is removed from ``rows``."""
        for t in self.tracks:
            self.predict(t)
        matched: dict[int, int] = {}  # track index -> row index
        C = self.costs(rows) if self.tracks and rows else np.zeros((len(self.tracks), 0))
        if C.size:
            ti, ri = linear_sum_assignment(C)
            for i, j in zip(ti.tolist(), ri.tolist()):
                if C[i, j] > self.cfg.max_cost:
                    continue
                t = self.tracks[i]
                self.correct(t, measurement(rows[j]))
                t.state, t.hits, t.missed, t.row = "active", t.hits + 1, 0, rows[j]
                rows[j].id = t.id
                matched[i] = j
        for i, t in enumerate(self.tracks):
            if i not in matched:
                t.missed += 1
                t.state = "inactive"
        self.tracks = [t for t in self.tracks if t.missed <= self.cfg.max_missed]
        taken = set(matched.values())
        new = [j for j in range(len(rows)) if j not in taken]
        if self.cfg.suppress_duplicates:
            new = self.unique(rows, new, [rows[j] for j in taken])
        for j in new:
            t = self._new(rows[j])
            rows[j].id = t.id
            self.tracks.append(t)
        if len(taken) + len(new) < len(rows):
            keep = taken | set(new)
            rows[:] = [r for j, r in enumerate(rows) if j in keep]
        return list(self.tracks)
