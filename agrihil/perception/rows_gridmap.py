"""Crop rows from the stereo cloud on a binary grid map (seed 003 §3.1–3.2): ``/rows/gridmap``.

Input: fusion's ``/fusion/ground_cloud`` (base_link, ground plane at z = 0). Per frame:

1. **segmentation** (§3.1.1, §3.1.3): pass-through ROI (3 m ahead, ±2 m, below 3 m), voxel
   grid with centroids (fusion's ``Roi`` and ``voxel_downsample``, not a second copy), height
   threshold — fixed (the seed's choice: the mounds have a constant height) or dynamic from
   the cloud's z-range — and the vegetation points into a binary grid map in x-y;
2. **pre-processing** (§3.2.1): dilation then erosion with a square kernel;
3. **clustering** (§3.2.2): ``contour`` — connected components (OpenCV, the seed used
   scikit-image: same labelling, one dependency fewer) with a minimum size, minimum-area
   rectangles, width and angle limits, deviation from the mean slope ≤ 20°, clusters whose
   lateral offsets differ by < 25 cm merged; or ``window`` — horizontal strips, one search
   window per row that follows it up the map;
4. **line** (§3.2.3): ``hough`` (probabilistic Hough on the cluster's mid-line, average
   line), ``ransac`` (the seed's
   name for ``cv2.fitLine`` with DIST_HUBER), ``l2`` (``cv2.fitLine`` DIST_L2), ``lsq`` (least
   squares lateral = a + b·forward) or ``rect`` (centre line of the minimum-area rectangle);
5. **row definition** (§3.2.4): the centre row; the mean of the two outer rows when the centre
   fails; when all three are found and disagree by more than ``max_disagreement_m`` 2 m ahead
   the frame is rejected; an offset beyond ``max_offset_m`` (30 cm) is rejected too. Failures
   are counted, and ``stop_after_failures`` consecutive ones publish a stop request
   (``SafetyState`` "stopping" on ``/rows/gridmap/stop``) for the safety supervisor;
6. **steering** (§3.2.5): the centre row's lateral offset 2 m ahead mapped to [−1, 1]
   (±1 m and beyond saturate), beside the metric offset and heading error at base_link.

Seed 003's axes: its x is lateral and y the direction of travel; here x is forward and y left
(base_link). The map image has rows along base_link x (v = (x − x_min)/res) and columns along
y (u = (y_max − y)/res). Lines are returned as lateral = y0 + slope·x in base_link.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field

import cv2
import numpy as np

from agrihil.fusion.depth_cloud import Roi, voxel_downsample
from agrihil.messages import DiagnosticLevel, PointCloud, RowEstimate, RowLine, SafetyLevel, SafetyState
from agrihil.runtime import Component

GROUND_CLOUD_TOPIC = "/fusion/ground_cloud"
ROWS_GRIDMAP_TOPIC = "/rows/gridmap"
STOP_TOPIC = "/rows/gridmap/stop"
CLUSTERINGS = ("contour", "window")
LINES = ("hough", "ransac", "l2", "lsq", "rect")
HUBER_C = 1.345  # OpenCV's DIST_HUBER constant (param 0), the seed's


@dataclass
class GridMapConfig:
    """Seed 003's parameters (§3.1–3.2); distances in metres, angles in degrees."""

    roi: Roi = field(default_factory=Roi)
    leaf_m: float | None = 0.02  # voxel grid leaf; None skips it
    height_mode: str = "fixed"  # fixed | dynamic
    height_m: float = 0.10  # fixed: vegetation above this (mounds 20 cm)
    dynamic_ratio: float = 0.5  # dynamic: z_lo + ratio·(z_hi − z_lo) of the cloud's z-range
    resolution_m: float = 0.02
    map_x_m: tuple[float, float] = (0.0, 3.0)
    map_y_m: tuple[float, float] = (-2.0, 2.0)
    kernel_px: int = 5  # dilation then erosion
    row_spacing_m: float = 1.0
    # contour clustering
    min_cluster_px: int = 200  # 0.08 m² at 2 cm: smaller clusters are weeds or noise
    max_row_width_m: float = 0.7
    max_angle_deg: float = 40.0  # row direction within this of base_link x
    max_slope_deviation_deg: float = 20.0
    merge_m: float = 0.25
    centre_max_offset_m: float = 0.25
    # window clustering
    strips: int = 6
    window_width_m: float = 0.4  # about a row wide: weeds beside it stay outside
    min_window_px: int = 5
    # line methods
    hough_threshold: int = 10
    hough_min_length_m: float = 0.2
    hough_max_gap_m: float = 0.3
    # row definition and steering
    lookahead_m: float = 2.0
    steering_range_m: float = 1.0
    max_disagreement_m: float = 0.10
    max_offset_m: float = 0.30
    stop_after_failures: int = 10
    clustering: str = "window"
    line: str = "ransac"


@dataclass(frozen=True, slots=True)
class Line2:
    """A row in base_link: lateral y = y0 + slope·x."""

    y0: float
    slope: float

    def at(self, x: float) -> float:
        return self.y0 + self.slope * x


def _mean_line(lines: list[Line2]) -> Line2:
    return Line2(float(np.mean([l.y0 for l in lines])), float(np.mean([l.slope for l in lines])))


# --------------------------------------------------------------------------- segmentation


def vegetation(points: np.ndarray, cfg: GridMapConfig) -> np.ndarray:
    """Seed 003 §3.1.1 and §3.1.3: ROI, voxel grid, height threshold → vegetation points."""
    pts = np.asarray(points, np.float64)
    pts = pts[cfg.roi.mask(pts)] if len(pts) else pts
    if cfg.leaf_m is not None and len(pts):
        pts = voxel_downsample(pts, cfg.leaf_m)[0]
    if len(pts) == 0:
        return pts
    z = pts[:, 2]
    if cfg.height_mode == "dynamic":
        lo, hi = np.percentile(z, [2, 98])  # the z-range, without single outliers
        thr = lo + cfg.dynamic_ratio * (hi - lo)
    else:
        thr = cfg.height_m
    return pts[z > thr]


def grid_map(veg: np.ndarray, cfg: GridMapConfig) -> np.ndarray:
    """Seed 003 §3.1.3: the binary grid map (uint8 0/255), then §3.2.1 dilation and erosion."""
    h, w = _shape(cfg)
    img = np.zeros((h, w), np.uint8)
    if len(veg):
        v = np.floor((veg[:, 0] - cfg.map_x_m[0]) / cfg.resolution_m).astype(int)
        u = np.floor((cfg.map_y_m[1] - veg[:, 1]) / cfg.resolution_m).astype(int)
        ok = (v >= 0) & (v < h) & (u >= 0) & (u < w)
        img[v[ok], u[ok]] = 255
    return close(img, cfg.kernel_px)


def close(img: np.ndarray, kernel_px: int) -> np.ndarray:
    if kernel_px <= 1:
        return img
    k = np.ones((kernel_px, kernel_px), np.uint8)
    return cv2.erode(cv2.dilate(img, k), k)


def _shape(cfg: GridMapConfig) -> tuple[int, int]:
    return (int(round((cfg.map_x_m[1] - cfg.map_x_m[0]) / cfg.resolution_m)),
            int(round((cfg.map_y_m[1] - cfg.map_y_m[0]) / cfg.resolution_m)))


def pixels_to_base(vu: np.ndarray, cfg: GridMapConfig) -> np.ndarray:
    """(v, u) pixel indices (N, 2) → (x, y) base_link at pixel centres."""
    x = cfg.map_x_m[0] + (vu[:, 0] + 0.5) * cfg.resolution_m
    y = cfg.map_y_m[1] - (vu[:, 1] + 0.5) * cfg.resolution_m
    return np.column_stack([x, y])


# --------------------------------------------------------------------------- clustering


@dataclass
class Cluster:
    """The pixels (v, u) of one row candidate and its lateral offset at base_link x = 0."""

    vu: np.ndarray
    offset_m: float
    angle_deg: float = 0.0
    width_m: float = 0.0
    xy: np.ndarray | None = None  # pixels_to_base(vu), when clustering already made it

    def base_xy(self, cfg: GridMapConfig) -> np.ndarray:
        return pixels_to_base(self.vu, cfg) if self.xy is None else self.xy


def _rect(xy: np.ndarray) -> tuple[Line2, float, float]:
    """Minimum-area rectangle of points in base_link: (centre line, width m, angle deg from x)."""
    (cx, cy), (a, b), ang = cv2.minAreaRect(xy.astype(np.float32))
    # direction of the longer side
    t = math.radians(ang)
    d = np.array([math.cos(t), math.sin(t)]) if a >= b else np.array([-math.sin(t), math.cos(t)])
    if d[0] < 0:
        d = -d
    width = min(a, b)
    if abs(d[0]) < 1e-9:
        return Line2(cy, math.inf), width, 90.0
    slope = d[1] / d[0]
    return Line2(cy - slope * cx, slope), width, math.degrees(math.atan(slope))


def contour_clusters(img: np.ndarray, cfg: GridMapConfig) -> list[Cluster]:
    """Seed 003 §3.2.2 "contour clustering"."""
    n, labels, stats, _ = cv2.connectedComponentsWithStats(img, connectivity=4)
    found: list[Cluster] = []
    for k in range(1, n):
        if stats[k, cv2.CC_STAT_AREA] < cfg.min_cluster_px:
            continue  # noise
        vu = np.argwhere(labels == k)
        line, width, ang = _rect(pixels_to_base(vu, cfg))
        if abs(ang) > cfg.max_angle_deg:
            continue
        found.append(Cluster(vu, line.y0, ang, width))
    # deviation of each slope from the mean slope of the others
    keep = []
    for i, c in enumerate(found):
        others = [o.angle_deg for j, o in enumerate(found) if j != i]
        if not others or abs(c.angle_deg - float(np.mean(others))) <= cfg.max_slope_deviation_deg:
            keep.append(c)
    # merge clusters of one row (a gap splits it): lateral offsets closer than merge_m
    keep.sort(key=lambda c: c.offset_m)
    merged: list[Cluster] = []
    for c in keep:
        if merged and abs(c.offset_m - merged[-1].offset_m) < cfg.merge_m:
            m = merged[-1]
            vu = np.vstack([m.vu, c.vu])
            line, width, ang = _rect(pixels_to_base(vu, cfg))
            merged[-1] = Cluster(vu, line.y0, ang, width)
        else:
            merged.append(c)
    return [c for c in merged if c.width_m <= cfg.max_row_width_m]


def window_clusters(img: np.ndarray, cfg: GridMapConfig) -> list[Cluster]:
    """Seed 003 §3.2.2 "window clustering": per row (centre, left, right) one window per
    horizontal strip, starting at the row's expected place and following it up the map.

    The map's pixels are listed once (row-major); a window's pixel count and mean column come
    from per-strip cumulative column histograms (two look-ups each), and a row's pixels are
    picked from the list by their strip's window — the order, and so every sum over them, of
    stacking the windows' pixels strip by strip."""
    h, w = img.shape
    strip = max(1, h // cfg.strips)
    half_w = max(1, int(round(cfg.window_width_m / 2 / cfg.resolution_m)))
    idx = np.flatnonzero(img > 0)
    v_px = idx // w
    u_px = idx - v_px * w
    strip_of = np.minimum(v_px // strip, cfg.strips - 1)
    cols = np.bincount(strip_of * w + u_px, minlength=cfg.strips * w).reshape(cfg.strips, w)
    count = np.zeros((cfg.strips, w + 1), np.int64)
    np.cumsum(cols, axis=1, out=count[:, 1:])
    usum = np.zeros((cfg.strips, w + 1), np.int64)
    np.cumsum(cols * np.arange(w), axis=1, out=usum[:, 1:])
    count_l, usum_l = count.tolist(), usum.tolist()  # Python ints: cheap scalar look-ups
    out: list[Cluster] = []
    for k in (0, 1, -1):
        u = (cfg.map_y_m[1] - k * cfg.row_spacing_m) / cfg.resolution_m - 0.5
        lo_of, hi_of = [0] * cfg.strips, [0] * cfg.strips  # an empty window where none
        for s in range(cfg.strips):
            if s * strip >= h:
                break  # fewer map rows than strips: no pixels from here on
            lo, hi = int(max(0, round(u) - half_w)), int(min(w, round(u) + half_w + 1))
            if hi <= lo:
                break
            n = count_l[s][hi] - count_l[s][lo]
            if n < cfg.min_window_px:
                continue  # a gap: the next window searches from the same place
            lo_of[s], hi_of[s] = lo, hi
            u = (usum_l[s][hi] - usum_l[s][lo]) / n  # the window's mean column, exactly
        if not any(hi_of):
            continue
        pick = (u_px >= np.take(lo_of, strip_of)) & (u_px < np.take(hi_of, strip_of))
        if int(np.count_nonzero(pick)) >= cfg.min_cluster_px:
            vu = np.column_stack([v_px[pick], u_px[pick]])
            xy = pixels_to_base(vu, cfg)
            out.append(Cluster(vu, float(xy[:, 1].mean()), 0.0, 0.0, xy))
    return out


# --------------------------------------------------------------------------- lines


def huber_line(p: np.ndarray, c: float = HUBER_C,
               iters: int = 30) -> tuple[float, float, float, float]:
    """The Huber M-estimate of a 2D line, as ``cv2.fitLine(DIST_HUBER)`` gives it:
    (vx, vy, x0, y0), by iteratively reweighted orthogonal least squares from the L2 line
    (weight 1 within ``c`` of the line, ``c/r`` beyond) until it moves less than 1e-3 px and
    1e-4 rad. Written out because OpenCV's robust fit restarts many times over a cluster's
    thousands of pixels: 7–60 ms a row on this machine, most of a grid-map frame.

    A row's few hundred pixels make each numpy call cost its overhead, not its arithmetic, so
    an iteration is six calls on buffers made once: the distances, the weights
    ``c / max(r, c)`` (= min(1, c/r)) and all six weighted moments (1, x, y, x², xy, y² about
    the pixels' centroid, so the centred second moments lose nothing to cancellation) in one
    matrix-vector product. The lines agree with the seventeen-call loop this replaced to
    1e-13 px, the same iterations to convergence."""
    n = len(p)
    x0, y0 = float(p[:, 0].mean()), float(p[:, 1].mean())
    x, y = p[:, 0] - x0, p[:, 1] - y0
    q = np.empty((6, n))
    q[0], q[1], q[2] = 1.0, x, y
    np.multiply(x, x, out=q[3])
    np.multiply(x, y, out=q[4])
    np.multiply(y, y, out=q[5])
    m = q.sum(axis=1)  # w = 1: the L2 line
    w, r = np.empty(n), np.empty(n)
    prev = (math.inf, math.inf, math.inf)
    for _ in range(iters):
        sw, sx, sy, sxx, sxy, syy = m.tolist()
        mx, my = sx / sw, sy / sw
        # the principal axis of the weighted scatter about (mx, my): the line
        theta = 0.5 * math.atan2(2 * (sxy - sx * my), (sxx - sx * mx) - (syy - sy * my))
        vx, vy = math.cos(theta), math.sin(theta)
        if abs(theta - prev[0]) < 1e-4 and math.hypot(mx - prev[1], my - prev[2]) < 1e-3:
            break
        prev = (theta, mx, my)
        np.multiply(x, vy, out=r)  # r = |(x − mx)·vy − (y − my)·vx|, the distance to the line
        np.multiply(y, vx, out=w)
        r -= w
        r -= mx * vy - my * vx
        np.abs(r, out=r)
        np.maximum(r, c, out=r)
        np.divide(c, r, out=w)
        m = q @ w
    return vx, vy, mx + x0, my + y0


def fit_line(c: Cluster, method: str, cfg: GridMapConfig) -> Line2 | None:
    """Seed 003 §3.2.3: one cluster's centre line by ``method``."""
    xy = c.base_xy(cfg)
    if len(xy) < 2 or xy[:, 0].max() - xy[:, 0].min() < 2 * cfg.resolution_m:
        return None
    if method == "lsq":
        b, a = np.polyfit(xy[:, 0], xy[:, 1], 1)
        return Line2(float(a), float(b))
    if method in ("ransac", "l2"):
        # in pixel units, so the Huber constant (1.345) is in pixels, as the seed ran it
        px = (xy / cfg.resolution_m).astype(np.float32)
        if method == "ransac":
            vx, vy, x0, y0 = huber_line(px.astype(np.float64))
        else:
            vx, vy, x0, y0 = cv2.fitLine(px, cv2.DIST_L2, 0, 0.01, 0.01).ravel()
        if abs(vx) < 1e-9:
            return None
        slope = float(vy / vx)
        return Line2(float(y0 * cfg.resolution_m - slope * x0 * cfg.resolution_m), slope)
    if method == "rect":
        line = _rect(xy)[0]
        return line if math.isfinite(line.slope) else None
    if method == "hough":
        return _hough(c, cfg)
    raise ValueError(f"line method {method!r}: expected one of {', '.join(LINES)}")


def _hough(c: Cluster, cfg: GridMapConfig) -> Line2 | None:
    """Probabilistic Hough on the cluster's mid-line (per map row, the mean column of its
    pixels); the average of the segments found. On the whole blob of a 30–40 cm wide row the
    segments run along its edges and corners, and their average lands off the centre."""
    v0, u0 = c.vu.min(axis=0)
    v1, u1 = c.vu.max(axis=0)
    mask = np.zeros((v1 - v0 + 1, u1 - u0 + 1), np.uint8)
    rows_v = c.vu[:, 0] - v0
    sums = np.bincount(rows_v, weights=c.vu[:, 1] - u0, minlength=mask.shape[0])
    counts = np.bincount(rows_v, minlength=mask.shape[0])
    vv = np.flatnonzero(counts)
    mask[vv, np.round(sums[vv] / counts[vv]).astype(int)] = 255
    segs = cv2.HoughLinesP(mask, 1, math.pi / 180, cfg.hough_threshold,
                           minLineLength=cfg.hough_min_length_m / cfg.resolution_m,
                           maxLineGap=cfg.hough_max_gap_m / cfg.resolution_m)
    if segs is None:
        return None
    lines = []
    for uu0, vv0, uu1, vv1 in np.asarray(segs).reshape(-1, 4):
        ends = pixels_to_base(np.array([[vv0 + v0, uu0 + u0], [vv1 + v0, uu1 + u0]], float), cfg)
        dx = ends[1, 0] - ends[0, 0]
        if abs(dx) < 1e-9:
            continue
        slope = (ends[1, 1] - ends[0, 1]) / dx
        lines.append(Line2(float(ends[0, 1] - slope * ends[0, 0]), float(slope)))
    return _mean_line(lines) if lines else None


# --------------------------------------------------------------------------- row definition


@dataclass
class FrameResult:
    """One frame: the estimate, what failed, and the cost of each stage (ms, wall clock)."""

    estimate: RowEstimate
    failure: str = ""
    centre: Line2 | None = None
    lines: dict[int, Line2] = field(default_factory=dict)
    segment_ms: float = 0.0
    cluster_ms: float = 0.0
    line_ms: float = 0.0


def assign_rows(clusters: list[Cluster], cfg: GridMapConfig) -> dict[int, Cluster]:
    """Centre (0), left (1) and right (−1) row among the clusters (seed 003 §3.2.2)."""
    out: dict[int, Cluster] = {}
    centre = [c for c in clusters if abs(c.offset_m) <= cfg.centre_max_offset_m]
    if centre:
        out[0] = min(centre, key=lambda c: abs(c.offset_m))
    rest = [c for c in clusters if c is not out.get(0)]
    left = [c for c in rest if c.offset_m > cfg.centre_max_offset_m]
    right = [c for c in rest if c.offset_m < -cfg.centre_max_offset_m]
    if left:
        out[1] = min(left, key=lambda c: c.offset_m)
    if right:
        out[-1] = max(right, key=lambda c: c.offset_m)
    return out


def define_row(lines: dict[int, Line2], cfg: GridMapConfig) -> tuple[Line2 | None, str]:
    """Seed 003 §3.2.4: (guidance line, failure reason or "")."""
    outer = _mean_line([lines[1], lines[-1]]) if 1 in lines and -1 in lines else None
    centre = lines.get(0)
    if centre is None and outer is None:
        return None, "no centre row and not both outer rows"
    if centre is not None and outer is not None:
        d = abs(centre.at(cfg.lookahead_m) - outer.at(cfg.lookahead_m))
        if d > cfg.max_disagreement_m:
            return None, f"centre and outer rows disagree by {d:.3f} m {cfg.lookahead_m:g} m ahead"
    line = centre if centre is not None else outer
    assert line is not None
    if abs(line.y0) > cfg.max_offset_m:
        return None, f"offset {line.y0:+.3f} m beyond {cfg.max_offset_m} m"
    return line, ""


def steering(line: Line2, cfg: GridMapConfig) -> float:
    """Seed 003 §3.2.5: the offset ``lookahead_m`` ahead over ±``steering_range_m``, clipped."""
    return float(np.clip(line.at(cfg.lookahead_m) / cfg.steering_range_m, -1.0, 1.0))


def _row_line(i: int, line: Line2) -> RowLine:
    n = math.hypot(1.0, line.slope)
    return RowLine(i, (0.0, line.y0, 0.0), (1.0 / n, line.slope / n, 0.0))


class GridMapRowDetector:
    """The whole per-frame pipeline; ``clustering``/``line`` override the config's method."""

    def __init__(self, config: GridMapConfig | None = None) -> None:
        self.cfg = config or GridMapConfig()

    def segment(self, points: np.ndarray) -> np.ndarray:
        return grid_map(vegetation(points, self.cfg), self.cfg)

    def cluster(self, img: np.ndarray, clustering: str) -> dict[int, Cluster]:
        if clustering == "contour":
            return assign_rows(contour_clusters(img, self.cfg), self.cfg)
        if clustering == "window":
            return assign_rows(window_clusters(img, self.cfg), self.cfg)
        raise ValueError(f"clustering {clustering!r}: expected one of {', '.join(CLUSTERINGS)}")

    def lines(self, rows: dict[int, Cluster], method: str) -> dict[int, Line2]:
        out = {}
        for i, c in rows.items():
            ln = fit_line(c, method, self.cfg)
            if ln is not None:
                out[i] = ln
        return out

    def finish(self, stamp_ns: int, lines: dict[int, Line2]) -> FrameResult:
        line, why = define_row(lines, self.cfg)
        rows = tuple(_row_line(i, ln) for i, ln in sorted(lines.items()))
        if line is None:
            return FrameResult(RowEstimate(stamp_ns, "gridmap", rows, False), why, None, lines)
        est = RowEstimate(stamp_ns, "gridmap", rows, True, lateral_offset_m=line.y0,
                          heading_error_rad=math.atan(line.slope),
                          steering_command=steering(line, self.cfg))
        return FrameResult(est, "", line, lines)

    def detect(self, stamp_ns: int, points: np.ndarray, clustering: str | None = None,
               line: str | None = None) -> FrameResult:
        t0 = time.perf_counter()  # cost figures only; never used for ordering
        img = self.segment(points)
        t1 = time.perf_counter()
        rows = self.cluster(img, clustering or self.cfg.clustering)
        t2 = time.perf_counter()
        lines = self.lines(rows, line or self.cfg.line)
        t3 = time.perf_counter()
        r = self.finish(stamp_ns, lines)
        r.segment_ms, r.cluster_ms, r.line_ms = (t1 - t0) * 1e3, (t2 - t1) * 1e3, (t3 - t2) * 1e3
        return r


class GridMapRowsComponent(Component):
    """``/fusion/ground_cloud`` → ``/rows/gridmap``; a stop request after N failures in a row."""

    def __init__(self, config: GridMapConfig | None = None, *, name: str = "rows_gridmap",
                 cloud_topic: str = GROUND_CLOUD_TOPIC, out_topic: str = ROWS_GRIDMAP_TOPIC,
                 stop_topic: str = STOP_TOPIC) -> None:
        super().__init__(name)
        self.detector = GridMapRowDetector(config)
        self.cloud_topic, self.out_topic, self.stop_topic = cloud_topic, out_topic, stop_topic
        self.failures = 0
        self.consecutive = 0
        self.frames = 0

    def on_start(self) -> None:
        self.subscribe(self.cloud_topic, self.on_cloud)

    def on_cloud(self, cloud: PointCloud) -> None:
        self.frames += 1
        r = self.detector.detect(cloud.stamp_ns, cloud.points)
        self.publish(self.out_topic, r.estimate)
        if r.estimate.valid:
            self.consecutive = 0
            return
        self.failures += 1
        self.consecutive += 1
        self.report(DiagnosticLevel.WARN, f"frame rejected: {r.failure}",
                    failed_count=self.failures, consecutive_count=self.consecutive,
                    frames_count=self.frames)
        if self.consecutive == self.detector.cfg.stop_after_failures:
            why = f"{self.name}: {self.consecutive} consecutive frames without a row ({r.failure})"
            self.publish(self.stop_topic, SafetyState(cloud.stamp_ns, SafetyLevel.STOPPING, why))
            self.report(DiagnosticLevel.ERROR, "stop requested: " + why,
                        consecutive_count=self.consecutive)
