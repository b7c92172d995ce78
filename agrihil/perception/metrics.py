"""Row-detection accuracy against ground truth, as the seed papers measured it.

- LiDAR rows, seed 001 Tables 1–2: perpendicular distance of the true plant positions to the
  fitted row line (max, min, mean and SD of the absolute distances in mm — the seed's SD is the
  sample SD of its absolute errors: its paddy values give 19.18 mm that way), the mean angular
  error between the fitted and the true row line (deg), and the lateral error of the fitted
  line against the true centre line where it crosses base_link's y axis (mm; the plant
  distances above also hold the planting scatter, this does not);
- grid-map rows, seed 003 Tables 4.1–4.4: deviation of the guidance (centre) row ``lookahead_m``
  ahead from the truth (SD by eq. 4.1, i.e. over n, and mean, cm), rejected frames per 1000.

Truth is the world's row centre lines (polylines), its crop plants and a pose for each
estimate's stamp (the simulator's ``/truth/pose``, or fusion's pose for a surveyed real field).
Estimates are RowEstimates in base_link; this module is pure (no bag reading).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from agrihil.fusion.buffers import PoseBuffer
from agrihil.messages import Pose, RowEstimate


@dataclass
class RowTruth:
    """Row centre lines (list of (N, 2) world x-y polylines), crop plants (M, 2) and poses."""

    lines: list[np.ndarray]
    plants: np.ndarray
    poses: PoseBuffer
    source: str = "simulator"


def to_base(xy: np.ndarray, pose: Pose) -> np.ndarray:
    """World x-y points into base_link x-y (planar: yaw only)."""
    c, s = math.cos(pose.yaw), math.sin(pose.yaw)
    d = np.asarray(xy, float) - (pose.x, pose.y)
    return np.column_stack([d[:, 0] * c + d[:, 1] * s, -d[:, 0] * s + d[:, 1] * c])


def polyline_at_x(q: np.ndarray, x: float) -> float | None:
    """Lateral of a base_link polyline where it crosses forward distance ``x`` (None if not)."""
    cross = np.flatnonzero((q[:-1, 0] - x) * (q[1:, 0] - x) <= 0)
    if not len(cross):
        return None
    k = int(cross[0])
    dx = q[k + 1, 0] - q[k, 0]
    a = 0.0 if dx == 0 else (x - q[k, 0]) / dx
    return float(q[k, 1] + a * (q[k + 1, 1] - q[k, 1]))


@dataclass
class TrueRow:
    index: int
    y0: float  # lateral where it crosses base_link's y axis
    slope: float  # over [x0, x1]
    y_ahead: float | None


def truth_rows(truth: RowTruth, pose: Pose, lookahead_m: float, span: tuple[float, float]
               ) -> list[TrueRow]:
    """The true rows in base_link at ``pose``: offset at x = 0, slope over ``span``."""
    out = []
    for i, line in enumerate(truth.lines):
        q = to_base(line, pose)
        y0 = polyline_at_x(q, 0.0)
        ya, yb = polyline_at_x(q, span[0]), polyline_at_x(q, span[1])
        if y0 is None or ya is None or yb is None:
            continue
        out.append(TrueRow(i, y0, (yb - ya) / (span[1] - span[0]), polyline_at_x(q, lookahead_m)))
    return out


@dataclass
class Errors:
    """Per-method error samples, collected estimate by estimate."""

    plant_mm: list[float] = field(default_factory=list)
    angle_deg: list[float] = field(default_factory=list)
    lateral_mm: list[float] = field(default_factory=list)
    ahead_cm: list[float] = field(default_factory=list)
    frames: int = 0
    valid: int = 0
    no_pose: int = 0
    cost_ms: list[float] = field(default_factory=list)


def _line_of(point: tuple[float, float, float], direction: tuple[float, float, float]
             ) -> tuple[float, float]:
    """(lateral at x = 0, slope) of a RowLine in base_link."""
    if abs(direction[0]) < 1e-9:
        return math.nan, math.inf
    slope = direction[1] / direction[0]
    return point[1] - point[0] * slope, slope


def _scored_pose(err: Errors, est: RowEstimate, truth: RowTruth) -> Pose | None:
    """The true pose at the estimate's time, counting the frame (and why it is not scored)."""
    err.frames += 1
    if not est.valid:
        return None
    pose = truth.poses.pose_at(est.stamp_ns)
    if pose is None:
        err.no_pose += 1
        return None
    err.valid += 1
    return pose


def add_lidar(err: Errors, est: RowEstimate, truth: RowTruth, *, plant_span: tuple[float, float]
              = (-1.0, 1.5), max_match_m: float = 0.1) -> None:
    """Seed 001 Tables 1–2 samples of one estimate: every detected row against its true row."""
    pose = _scored_pose(err, est, truth)
    if pose is None:
        return
    rows = truth_rows(truth, pose, 0.0, plant_span)
    plants = to_base(truth.plants, pose) if len(truth.plants) else np.zeros((0, 2))
    plants = plants[(plants[:, 0] >= plant_span[0]) & (plants[:, 0] <= plant_span[1])]
    for r in est.rows:
        y0, slope = _line_of(r.point, r.direction)
        if not math.isfinite(slope) or not rows:
            continue
        t = min(rows, key=lambda tr: abs(tr.y0 - y0))
        if abs(t.y0 - y0) > max_match_m:
            continue  # not a row the truth knows (a false detection): not an accuracy sample
        err.lateral_mm.append((y0 - t.y0) * 1000)
        err.angle_deg.append(abs(math.degrees(math.atan(slope) - math.atan(t.slope))))
        # the plants of that true row: nearer to it than to the fitted line's neighbours
        near = plants[np.abs(plants[:, 1] - (t.y0 + t.slope * plants[:, 0])) < max_match_m]
        d = np.abs(near[:, 1] - (y0 + slope * near[:, 0])) / math.hypot(1.0, slope)
        err.plant_mm.extend((d * 1000).tolist())


def add_gridmap(err: Errors, est: RowEstimate, truth: RowTruth, lookahead_m: float = 2.0,
                cost_ms: float | None = None) -> None:
    """Seed 003 Table 4.3 sample: the guidance row ``lookahead_m`` ahead against the truth."""
    if cost_ms is not None:
        err.cost_ms.append(cost_ms)
    pose = _scored_pose(err, est, truth)
    if pose is None:
        return
    rows = [r for r in truth_rows(truth, pose, lookahead_m, (0.0, lookahead_m))
            if r.y_ahead is not None]
    if not rows:
        return
    centre = min(rows, key=lambda r: abs(r.y0))  # the row the robot straddles
    y_det = est.lateral_offset_m + lookahead_m * math.tan(est.heading_error_rad)
    assert centre.y_ahead is not None
    err.ahead_cm.append((y_det - centre.y_ahead) * 100)
    err.lateral_mm.append((est.lateral_offset_m - centre.y0) * 1000)


def _sd(v: list[float], ddof: int) -> float:
    return float(np.std(v, ddof=ddof)) if len(v) > ddof else math.nan


def lidar_figures(err: Errors) -> dict[str, float]:
    p = err.plant_mm
    return {
        "plant_error_max_mm": float(np.max(p)) if p else math.nan,
        "plant_error_min_mm": float(np.min(p)) if p else math.nan,
        "plant_error_mean_mm": float(np.mean(p)) if p else math.nan,
        "plant_error_sd_mm": _sd(p, 1),
        "mean_angle_error_deg": float(np.mean(err.angle_deg)) if err.angle_deg else math.nan,
        "lateral_error_sd_mm": _sd(err.lateral_mm, 1),
        "lateral_error_mean_mm": float(np.mean(err.lateral_mm)) if err.lateral_mm else math.nan,
        "valid_pct": 100.0 * err.valid / err.frames if err.frames else math.nan,
        "frames_count": err.frames,
        "rows_matched_count": len(err.angle_deg),
    }


def gridmap_figures(err: Errors) -> dict[str, float]:
    a = err.ahead_cm
    rejected = err.frames - err.valid
    return {
        "centre_deviation_sd_cm": _sd(a, 0),  # seed 003, eq. 4.1 (over n)
        "centre_deviation_mean_cm": float(np.mean(a)) if a else math.nan,
        "centre_deviation_p95_cm": float(np.percentile(np.abs(a), 95)) if a else math.nan,
        "lateral_error_sd_mm": _sd(err.lateral_mm, 0),
        "rejected_frames_per_1000_count": 1000.0 * rejected / err.frames if err.frames else math.nan,
        "frames_count": err.frames,
    }
