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
from agrihil.perception.rows_camera.ground import (
    GroundLine, ground_lines, ground_to_pixels, heading, near_top_row, pixels_to_ground,
    row_polylines,
)
from agrihil.perception.rows_camera.lines import LineConfig, RowFit, fit_rows
from agrihil.perception.rows_camera.segment import Segmenter, segmenter
from agrihil.perception.rows_camera.tracker import RowTracker, TrackerConfig


MIN_ROI_ROWS = 16  # a region of interest keeps at least this many image rows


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
    # only the image rows whose ground lies within this many metres ahead of base_link are
    # searched (the mount and ground plane say which); None: the whole image
    roi_far_m: float | None = None
    # and only the ground within this many metres either side of base_link's x axis: the
    # mask is cleared outside it (None: the image's whole width)
    roi_half_width_m: float | None = None

    @classmethod
    def for_control(cls, segmentation: str, roi_far_m: float | None,
                    roi_half_width_m: float | None) -> CameraRowsConfig:
        """The vehicle's pipeline: the rows near the vehicle, found cheaply. Near the vehicle
        rows stand apart in the image, so two line bands keep them apart where the whole
        image needs eight (rows converge far ahead); a mask cut to the region of interest
        then breaks into 40 % of the fragments (the paddy at 320 × 180: 35 of 84), and the
        merge rescans the others after every merge. The still-image path (``rows images``, ``eval camera-rows``) keeps the
        defaults: the whole image, eight bands."""
        return cls(segmentation=segmentation, roi_far_m=roi_far_m,
                   roi_half_width_m=roi_half_width_m,
                   lines=LineConfig(bands=2) if roi_far_m is not None else LineConfig())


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
    ends = row_polylines(rows, 2)  # all rows' two ends at once: (x, y) top, bottom
    bottom, d = ends[:, 1], ends[:, 0] - ends[:, 1]
    n = np.hypot(d[:, 0], d[:, 1])
    n[n == 0] = 1.0
    u = d / n[:, None]
    out = tuple(RowLine(int(r.id), (float(x0), float(y0), 0.0), (float(ux), float(uy), 0.0),
                        min(1.0, (r.y_bottom - r.y_top) / max(height, 1)))
                for r, (x0, y0), (ux, uy) in zip(rows, bottom.tolist(), u.tolist()))
    return RowEstimate(stamp_ns, "camera", out, bool(out), frame_id=frame_id)


def median(v: list[float]) -> float:
    """``np.median`` of a few floats (the same value: the middle one, or the mean of the two
    middle ones), without its array round trip."""
    s = sorted(v)
    n = len(s)
    return s[n // 2] if n % 2 else (s[n // 2 - 1] + s[n // 2]) / 2


class CameraRowDetector:
    def __init__(self, config: CameraRowsConfig | None = None,
                 segment: Segmenter | None = None) -> None:
        """``segment`` overrides ``config.segmentation`` (a benchmark's runtime variant)."""
        self.cfg = config or CameraRowsConfig()
        self.segment = segment or segmenter(self.cfg.segmentation)
        self.tracker: RowTracker | None = None

    def warm_up(self) -> None:
        """Run the whole pipeline twice on a made-up field and forget it: the one-off costs
        (scipy.signal's import on the first peak search, OpenCV's and TorchScript's first
        calls) are paid here, when the pipeline is built, not on the first frame a
        controller waits for. The tracker starts afresh."""
        h, w = 180, 320
        rgb = np.full((h, w, 3), (110, 90, 70), np.uint8)  # soil
        for x in range(40, w, 60):  # rows of plants, a gap in each
            rgb[: h // 3, x:x + 8] = rgb[h // 2:, x:x + 8] = (60, 140, 50)
        intr = CameraIntrinsics(w, h, 0.73 * w, 0.73 * w, (w - 1) / 2, (h - 1) / 2)
        for k in range(2):
            self.detect(k, rgb, intr, Pose(0.6, 0.0, 1.3, 0.0, 0.7, 0.0))
        self.tracker = None

    def rows(self, rgb: np.ndarray, corridor: np.ndarray | None = None
             ) -> tuple[list[RowFit], float, float]:
        """The rows of one image in its own pixels, (rows, segment ms, lines ms); with
        ``corridor`` (a convex polygon in those pixels), only the mask inside it."""
        h, w = rgb.shape[:2]
        s = 1.0
        if self.cfg.work_width and w > self.cfg.work_width:
            s = w / self.cfg.work_width
            rgb = cv2.resize(rgb, (self.cfg.work_width, int(round(h / s))),
                             interpolation=cv2.INTER_AREA)
        t0 = time.perf_counter()  # cost figures only
        mask = self.segment(rgb)
        if corridor is not None:
            keep = np.zeros_like(mask)
            corners = np.clip(np.rint(corridor / s), -1e6, 1e6)  # int32 for OpenCV
            cv2.fillConvexPoly(keep, corners.astype(np.int32), 255)
            mask = cv2.bitwise_and(mask, keep)
        t1 = time.perf_counter()
        rows = fit_rows(mask, self.cfg.lines)
        if s != 1.0:
            rows = [r.scaled(s) for r in rows]
        return rows, (t1 - t0) * 1e3, (time.perf_counter() - t1) * 1e3

    def track(self, rows: list[RowFit], width: int) -> None:
        if self.tracker is None or self.tracker.width != width:
            self.tracker = RowTracker(width, self.cfg.tracker)
        self.tracker.update(rows)

    def roi_top(self, height: int, intr: CameraIntrinsics, mount: Pose,
                plane: tuple[float, float, float]) -> int:
        """The first image row (of an image ``height`` tall) the search starts at."""
        if self.cfg.roi_far_m is None:
            return 0
        top = near_top_row(intr, mount, plane, self.cfg.roi_far_m) * height // intr.height
        return min(top, max(0, height - MIN_ROI_ROWS))

    def corridor(self, top: int, intr: CameraIntrinsics, mount: Pose,
                 plane: tuple[float, float, float]) -> np.ndarray | None:
        """The image polygon (intrinsics' pixels, y from ``top``) of the ground within
        ``roi_half_width_m`` of base_link's x axis, between image row ``top`` and the
        bottom. An image row sees a straight line on the ground plane; the points of the
        top and bottom rows' lines at lateral ±half width, back in the image, are the
        polygon's corners. None where that cannot be had (a row sees no ground, or runs
        along the axis)."""
        half = self.cfg.roi_half_width_m
        if half is None:
            return None
        v = np.array([top, top, intr.height - 1.0, intr.height - 1.0])
        g = pixels_to_ground(np.column_stack([[0.0, intr.width - 1.0] * 2, v]), intr, mount,
                             plane, max_range_m=np.inf)
        g0, dg = g[0::2], g[1::2] - g[0::2]
        if not np.isfinite(g).all() or (np.abs(dg[:, 1]) < 1e-9).any():
            return None
        lam = (np.array([[-half, half]]) - g0[:, 1:2]) / dg[:, 1:2]  # (2 rows, 2 sides)
        corners = g0[:, None, :] + lam[..., None] * dg[:, None, :]
        uv = ground_to_pixels(corners.reshape(-1, 3), intr, mount)
        if not np.isfinite(uv).all():
            return None
        return (uv - [0.0, top])[[0, 1, 3, 2]]  # top left, top right, bottom right, bottom left

    def detect(self, stamp_ns: int, rgb: np.ndarray, intr: CameraIntrinsics, mount: Pose,
               plane: tuple[float, float, float] = (0.0, 0.0, 0.0)) -> CameraFrameResult:
        # the intrinsics may belong to another size of rgb
        sx = intr.width / rgb.shape[1]
        top = self.roi_top(rgb.shape[0], intr, mount, plane)
        band = self.corridor(int(round(top * sx)), intr, mount, plane)
        rows, seg_ms, lines_ms = self.rows(rgb[top:], None if band is None else band / sx)
        if top:
            rows = [r.shifted(top) for r in rows]
        t0 = time.perf_counter()
        if self.cfg.track:
            self.track(rows, rgb.shape[1])
        else:
            for i, r in enumerate(rows):
                r.id = i
        track_ms = (time.perf_counter() - t0) * 1e3
        lines = ground_lines(row_polylines(rows, 16) * sx, intr, mount, plane)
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
        along = median([heading(g) for g in ground.values()]) if ground else 0.0
        near = [g for g in ground.values() if abs(g.y0) <= self.cfg.max_offset_m
                and g.x_near <= closest + self.cfg.near_band_m
                and abs(heading(g) - along) <= self.cfg.parallel_tol_rad]
        if not near:
            return RowEstimate(stamp_ns, "camera", lines, False)
        g = min(near, key=lambda g: abs(g.y0))
        steer = min(max(g.at(self.cfg.lookahead_m) / self.cfg.steering_range_m, -1.0), 1.0)
        return RowEstimate(stamp_ns, "camera", lines, True, lateral_offset_m=g.y0,
                           heading_error_rad=heading(g), steering_command=steer)
