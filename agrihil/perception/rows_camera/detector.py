"""The camera row detector, one frame at a time: segmentation → lines → tracker → ground.

Frames wider than ``work_width`` are scaled down for segmentation and line fitting (the
rows are metres long; a 320-px image holds them) and the rows scaled back to the frame's own
pixels. The guidance row is the one nearest base_link's x axis among the rows that start
near the vehicle (within ``near_band_m`` of the nearest one seen) and run parallel to the
others (within ``parallel_tol_rad`` of the median heading of all the rows found); its lateral
offset at x = 0, heading error and seed 003's steering value (the offset ``lookahead_m``
ahead over ``steering_range_m``, clipped to [−1, 1], as ``rows_gridmap``) fill the
RowEstimate.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field

import cv2
import numpy as np

from agrihil.messages import CameraIntrinsics, Pose, RowEstimate, RowLine
from agrihil.perception.rows_camera.ground import GroundLine, ground_lines, heading
from agrihil.perception.rows_camera.lines import LineConfig, RowFit, fit_rows
from agrihil.perception.rows_camera.segment import Segmenter, segmenter
from agrihil.perception.rows_camera.tracker import RowTracker, TrackerConfig


@dataclass
class CameraRowsConfig:
    segmentation: str = "classical"  # a name in segment.SEGMENTERS
    work_width: int | None = 320
    lines: LineConfig = field(default_factory=LineConfig)
    track: bool = True
    tracker: TrackerConfig = field(default_factory=TrackerConfig)
    lookahead_m: float = 2.0
    steering_range_m: float = 1.0
    max_offset_m: float = 1.0  # a guidance row farther off than this is not the one straddled
    near_band_m: float = 0.5  # guidance rows start within this of the nearest row seen
    parallel_tol_rad: float = 0.15  # a guidance row's heading this far off the rows' median: none


@dataclass
class CameraFrameResult:
    """One frame: rows in the frame's pixels (ids from the tracker), on the ground, the
    estimate, and the cost of each stage (ms, wall clock)."""

    rows: list[RowFit]
    ground: dict[int, GroundLine]
    estimate: RowEstimate
    segment_ms: float = 0.0
    lines_ms: float = 0.0
    track_ms: float = 0.0


def image_rows(rows: list[RowFit], stamp_ns: int, frame_id: str, height: int) -> RowEstimate:
    """Rows as image lines, like the simulator's ``/truth/<camera>/rows``: point = the row's
    bottom (nearest) pixel, direction = unit vector towards its top (farthest), confidence =
    the fraction of the image height the row spans."""
    out = []
    for r in rows:
        (x0, y0), (x1, y1) = r.polyline(2)[::-1]
        d = np.array([x1 - x0, y1 - y0])
        n = float(np.hypot(*d)) or 1.0
        out.append(RowLine(int(r.id), (float(x0), float(y0), 0.0),
                           (float(d[0] / n), float(d[1] / n), 0.0),
                           min(1.0, (r.y_bottom - r.y_top) / max(height, 1))))
    return RowEstimate(stamp_ns, "camera", tuple(out), bool(out), frame_id=frame_id)


class CameraRowDetector:
    def __init__(self, config: CameraRowsConfig | None = None,
                 segment: Segmenter | None = None) -> None:
        """``segment`` overrides ``config.segmentation`` (a benchmark's runtime variant)."""
        self.cfg = config or CameraRowsConfig()
        self.segment = segment or segmenter(self.cfg.segmentation)
        self.tracker: RowTracker | None = None

    def rows(self, rgb: np.ndarray) -> tuple[list[RowFit], float, float]:
        """The rows of one image in its own pixels, (rows, segment ms, lines ms)."""
        h, w = rgb.shape[:2]
        s = 1.0
        if self.cfg.work_width and w > self.cfg.work_width:
            s = w / self.cfg.work_width
            rgb = cv2.resize(rgb, (self.cfg.work_width, int(round(h / s))),
                             interpolation=cv2.INTER_AREA)
        t0 = time.perf_counter()  # cost figures only
        mask = self.segment(rgb)
        t1 = time.perf_counter()
        rows = fit_rows(mask, self.cfg.lines)
        if s != 1.0:
            rows = [r.scaled(s) for r in rows]
        return rows, (t1 - t0) * 1e3, (time.perf_counter() - t1) * 1e3

    def track(self, rows: list[RowFit], width: int) -> None:
        if self.tracker is None or self.tracker.width != width:
            self.tracker = RowTracker(width, self.cfg.tracker)
        self.tracker.update(rows)

    def detect(self, stamp_ns: int, rgb: np.ndarray, intr: CameraIntrinsics, mount: Pose,
               plane: tuple[float, float, float] = (0.0, 0.0, 0.0)) -> CameraFrameResult:
        rows, seg_ms, lines_ms = self.rows(rgb)
        t0 = time.perf_counter()
        if self.cfg.track:
            self.track(rows, rgb.shape[1])
        else:
            for i, r in enumerate(rows):
                r.id = i
        track_ms = (time.perf_counter() - t0) * 1e3
        # the rows were fitted on rgb; the intrinsics may belong to another size of it
        sx = intr.width / rgb.shape[1]
        lines = ground_lines([r.polyline(16) * sx for r in rows], intr, mount, plane)
        ground = {r.id: g for r, g in zip(rows, lines) if g is not None}
        return CameraFrameResult(rows, ground, self.estimate(stamp_ns, ground), seg_ms,
                                 lines_ms, track_ms)

    def estimate(self, stamp_ns: int, ground: dict[int, GroundLine]) -> RowEstimate:
        lines = tuple(RowLine(i, (0.0, g.y0, 0.0),
                              (1 / math.hypot(1, g.slope), g.slope / math.hypot(1, g.slope), 0.0))
                      for i, g in sorted(ground.items()))
        # guidance comes from rows seen near the vehicle: a line found only far ahead (a
        # fragment where rows converge, a patch of weeds) extrapolates badly to x = 0
        closest = min((g.x_near for g in ground.values()), default=math.inf)
        # rows are parallel on the ground: a line across them (plants of neighbouring rows
        # joined, weeds) crosses x = 0 anywhere, and straddled, it turns the vehicle 20–30°
        along = float(np.median([heading(g) for g in ground.values()])) if ground else 0.0
        near = [g for g in ground.values() if abs(g.y0) <= self.cfg.max_offset_m
                and g.x_near <= closest + self.cfg.near_band_m
                and abs(heading(g) - along) <= self.cfg.parallel_tol_rad]
        if not near:
            return RowEstimate(stamp_ns, "camera", lines, False)
        g = min(near, key=lambda g: abs(g.y0))
        steer = float(np.clip(g.at(self.cfg.lookahead_m) / self.cfg.steering_range_m, -1, 1))
        return RowEstimate(stamp_ns, "camera", lines, True, lateral_offset_m=g.y0,
                           heading_error_rad=heading(g), steering_command=steer)
