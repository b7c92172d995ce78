"""Row-detector cost: seed 001's LiDAR rows per URG-04LX scan, seed 003's grid map per frame.

- ``lidar``: one URG-04LX scan (682 steps) of a paddy with two rice rows → fusion's world
  cloud (eqs. 1–4, deskew, Pauta) → the row detector (variable threshold, centre points,
  classification, robust line over the last 2 m). Side by side: the robust line by
  ``cv2.fitLine`` (Welsch, ours) against ``scipy.optimize.least_squares`` with a soft-L1 loss
  (the straightforward robust regression). Seed 001: 50.67 ms per iteration (i5-7200U).
- ``gridmap``: one 640×400 depth frame's worth of ground-aligned cloud (256 000 points of a
  strawberry field) → ROI + voxel grid (fusion's numpy voxel grid, ours, against open3d's
  ``voxel_down_sample``) → height threshold → grid map → each clustering × line method.
  Seed 003: clustering 7.1 ms contour / 40.5 ms window, lines 4.5 (Hough) / 27.2 (RANSAC) /
  0.63 (least squares) / 0.88 ms (rectangle).

Wall-clock medians over ``--repeats`` (the machine is shared: the minimum is printed too).

    python benchmarks/bench_rows.py [--repeats 30] [--json]
"""

from __future__ import annotations

import argparse
import math
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # this checkout's agrihil

from agrihil.figures import Figures  # noqa: E402
from agrihil.fusion.buffers import PoseBuffer  # noqa: E402
from agrihil.fusion.depth_cloud import voxel_downsample  # noqa: E402
from agrihil.fusion.lidar_cloud import LidarCloudBuilder  # noqa: E402
from agrihil.messages import LaserScan, Pose  # noqa: E402
from agrihil.perception.rows_gridmap import (  # noqa: E402
    CLUSTERINGS,
    LINES,
    GridMapConfig,
    GridMapRowDetector,
    grid_map,
)
from agrihil.perception.rows_lidar import LidarRowDetector, Mount, robust_line  # noqa: E402

SEED001_MS = 50.67
SEED003_CLUSTER_MS = {"contour": 7.1, "window": 40.5}
SEED003_LINE_MS = {"hough": 4.5, "ransac": 27.2, "lsq": 0.63, "rect": 0.88}
LIDAR_MOUNT = Pose(0.45, 0.0, 1.22, math.radians(1.744), math.radians(54.5), 0.0)
STEP = 2 * math.pi / 1024


def _timed(fn, repeats: int) -> tuple[float, float]:
    t = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        t.append((time.perf_counter() - t0) * 1e3)
    return float(np.median(t)), float(np.min(t))


def _scan(k: int, rng: np.random.Generator) -> LaserScan:
    """A URG-04LX scan over flat ground with rice rows at ±0.15 m (ray-cast by hand)."""
    idx = np.arange(44, 726)
    th = (idx - 384) * STEP
    m = LIDAR_MOUNT
    d = np.column_stack([np.cos(th), np.sin(th), np.zeros(len(th))]) @ m.rotation().T
    t = np.where(d[:, 2] < -1e-6, -m.z / np.minimum(d[:, 2], -1e-6), np.inf)
    hit = d * t[:, None] + (m.x, m.y, m.z)
    plant = (np.abs(np.abs(hit[:, 1]) - 0.15) < 0.04) & ((k * 0.03 % 0.14) < 0.08)
    t = np.where(plant, t - 0.15 / np.maximum(-d[:, 2], 1e-6), t)  # a 15 cm tall plant
    r = np.where(t < 4.0, t + rng.normal(0, 0.005, len(t)), np.nan)
    return LaserScan(stamp_ns=k * 100_000_000, recv_ns=k * 100_000_000, frame_id="front_lidar",
                     angle_min=float(th[0]), angle_increment=STEP,
                     time_increment_s=0.1 / 1024, scan_time_s=0.1, range_min=0.02,
                     range_max=4.0, ranges=r.astype(np.float32))


def bench_lidar(figs: Figures, repeats: int) -> None:
    rng = np.random.default_rng(0)
    poses = PoseBuffer(max_age_s=1e9)
    for i in range(0, 400):
        poses.add_pose(i * 50_000_000, Pose(0.015 * i, 0.0, 0.0))
    builder = LidarCloudBuilder(LIDAR_MOUNT)
    det = LidarRowDetector(Mount.from_pose(LIDAR_MOUNT))
    scans = [_scan(k, rng) for k in range(150)]
    clouds = [builder.to_world(s, poses) for s in scans]
    for k, c in enumerate(clouds[:100]):  # a full 2 m window of centre points
        det.add_scan(c.stamp_ns, c.points, poses.pose_at(c.stamp_ns))
    state = {"k": 100}

    def detect_one() -> None:
        k = state["k"] = 100 + (state["k"] - 99) % 50
        c = clouds[k]
        det.add_scan(c.stamp_ns, c.points, poses.pose_at(c.stamp_ns))

    def cloud_and_detect() -> None:
        k = state["k"] = 100 + (state["k"] - 99) % 50
        c = builder.to_world(scans[k], poses)
        det.add_scan(c.stamp_ns, c.points, poses.pose_at(c.stamp_ns))

    for name, fn in (("detector", detect_one), ("cloud_and_detector", cloud_and_detect)):
        med, best = _timed(fn, repeats)
        figs.add("per_scan_ms", round(med, 3), method=f"lidar_{name}")
        figs.add("per_scan_min_ms", round(best, 3), method=f"lidar_{name}")
        figs.add("seed_per_iteration_ms", SEED001_MS, method=f"lidar_{name}")
    xy = np.column_stack([np.linspace(0, 2, 66), 0.15 + rng.normal(0, 0.01, 66)])
    xy[::9, 1] += 0.08  # weeds
    from scipy.optimize import least_squares

    def scipy_line() -> None:
        least_squares(lambda p: xy[:, 1] - (p[0] + p[1] * xy[:, 0]), [0.0, 0.0], loss="soft_l1",
                      f_scale=0.03)

    for name, fn in (("cv2_welsch", lambda: robust_line(xy, 0.01)), ("scipy_soft_l1", scipy_line)):
        med, best = _timed(fn, repeats * 10)
        figs.add("per_line_ms", round(med, 4), method=f"robust_line_{name}")


def _strawberry_cloud(n: int, rng: np.random.Generator) -> np.ndarray:
    """A ground-aligned cloud like a 640×400 depth frame's: rows (mounds 20 cm + plants) 1 m
    apart in a 3 m × 4 m view, ground at z = 0, 5 mm noise, a few weeds."""
    x = rng.uniform(0.6, 3.5, n)
    y = rng.uniform(-2.2, 2.2, n) * (x / 3.5)
    near = np.abs(y - np.round(y)) < 0.2
    z = np.where(near, 0.2 + rng.uniform(0, 0.15, n), 0.0) + rng.normal(0, 0.005, n)
    weeds = rng.random(n) < 0.002
    z[weeds] = 0.12
    return np.column_stack([x, y, z])


def bench_gridmap(figs: Figures, repeats: int) -> None:
    import open3d as o3d

    rng = np.random.default_rng(1)
    pts = _strawberry_cloud(640 * 400, rng)
    cfg = GridMapConfig()
    det = GridMapRowDetector(cfg)

    def ours_voxel() -> None:
        p = pts[cfg.roi.mask(pts)]
        voxel_downsample(p, cfg.leaf_m)

    def open3d_voxel() -> None:
        p = pts[cfg.roi.mask(pts)]
        pc = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(p))
        np.asarray(pc.voxel_down_sample(cfg.leaf_m).points)

    for name, fn in (("numpy", ours_voxel), ("open3d", open3d_voxel)):
        med, best = _timed(fn, repeats)
        figs.add("roi_voxel_ms", round(med, 3), method=f"voxel_{name}")
        figs.add("roi_voxel_min_ms", round(best, 3), method=f"voxel_{name}")
    seg, _ = _timed(lambda: det.segment(pts), repeats)
    img = det.segment(pts)
    for c in CLUSTERINGS:
        cl, _ = _timed(lambda: det.cluster(img, c), repeats)
        rows = det.cluster(img, c)
        for ln in LINES:
            li, _ = _timed(lambda: det.finish(0, det.lines(rows, ln)), repeats)
            m = f"{c}_{ln}"
            figs.add("segment_ms", round(seg, 3), method=m)
            figs.add("cluster_ms", round(cl, 3), method=m)
            figs.add("line_ms", round(li, 3), method=m)
            figs.add("total_ms", round(seg + cl + li, 3), method=m)
            figs.add("seed_cluster_ms", SEED003_CLUSTER_MS[c], method=m)
            if ln in SEED003_LINE_MS:
                figs.add("seed_line_ms", SEED003_LINE_MS[ln], method=m)
    figs.add("map_px_count", int(grid_map(np.zeros((0, 3)), cfg).size))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=30)
    ap.add_argument("--json", action="store_true")
    a = ap.parse_args()
    figs = Figures("bench rows", inputs={"repeats": a.repeats, "gridmap_points": 640 * 400,
                                         "lidar_steps": 682})
    bench_lidar(figs, a.repeats)
    bench_gridmap(figs, a.repeats)
    figs.print(a.json)


if __name__ == "__main__":
    main()
