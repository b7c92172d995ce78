"""Fusion cost: cloud building per URG-04LX scan and per 640×400 depth frame, against seed 001.

Seed 001 reports 50.67 ms per iteration for its *whole* pipeline (cloud building, Pauta,
variable-threshold segmentation, clustering, line fit) on a Core i5-7200U laptop. This
measures what fusion contributes, per input, on this machine:

- ``lidar_scan``: one URG-04LX scan (682 steps, steps 44–725) → world points through seed 001
  eqs. 1–4 with per-step pose interpolation (deskew) and Pauta 3σ; also without deskew, to
  show what per-step timing costs;
- ``depth_frame``: one 640×400 depth frame → base_link points (``rgbd_to_base_points``, i.e.
  ``depth_cloud``), then the
  ground plane (prior gate, open3d RANSAC, least squares, Kalman) and the ground-aligned cloud;
- per-sample costs of clock sync and the pose EKF, which run at sensor rate.

    python benchmarks/bench_fusion.py [--repeats 50] [--json]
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
from agrihil.fusion.clock_sync import XSENS_SAMPLE_TIME_FINE, ClockSync  # noqa: E402
from agrihil.fusion.components import rgbd_to_base_points  # noqa: E402
from agrihil.fusion.ground_plane import GroundPlaneEstimator  # noqa: E402
from agrihil.fusion.lidar_cloud import LidarCloudBuilder  # noqa: E402
from agrihil.fusion.pose import PoseEstimator  # noqa: E402
from agrihil.messages import (  # noqa: E402
    CameraIntrinsics,
    FixQuality,
    ImuSample,
    LaserScan,
    Odometry,
    Pose,
    RgbdFrame,
)

SEED001_MS_PER_ITERATION = 50.67  # seed 001, Table 2: whole pipeline, i5-7200U
LIDAR_MOUNT = Pose(0.45, 0.0, 1.22, math.radians(1.744), math.radians(54.5), 0.0)  # rice_weeder.yaml
CAMERA_MOUNT = Pose(0.6, 0.0, 1.3, 0.0, math.radians(40.0), 0.0)
STEP = 2 * math.pi / 1024


def _timeit(fn, repeats: int) -> float:
    fn()  # warm-up (imports, caches)
    t0 = time.perf_counter()
    for _ in range(repeats):
        fn()
    return (time.perf_counter() - t0) / repeats * 1000.0


def make_scan(rng: np.random.Generator, t0_ns: int) -> LaserScan:
    theta = (np.arange(44, 726) - 384) * STEP
    # flat ground seen through the mount: range where each beam meets z = 0 (NaN if upward)
    d = LIDAR_MOUNT.rotation() @ np.vstack([np.cos(theta), np.sin(theta), np.zeros(682)])
    with np.errstate(divide="ignore", invalid="ignore"):
        s = np.where(d[2] < -0.05, -LIDAR_MOUNT.z / d[2], np.nan)
    s = s + rng.normal(0, 0.01, 682)
    s[s > 4.0] = np.nan
    return LaserScan(t0_ns, t0_ns, "front_lidar", theta[0], STEP, 0.1 / 1024, 0.1, 0.02, 4.0,
                     s.astype(np.float32))


def make_depth(rng: np.random.Generator) -> RgbdFrame:
    intr = CameraIntrinsics(640, 400, 400.0, 400.0, 320.0, 200.0)
    v, u = np.mgrid[0:400, 0:640]
    x, y = (u - intr.cx) / intr.fx, (v - intr.cy) / intr.fy
    rays = np.stack([np.ones_like(x), -x, -y], -1) @ CAMERA_MOUNT.rotation().T  # body rays
    with np.errstate(divide="ignore", invalid="ignore"):
        s = np.where(rays[..., 2] < -0.02, -CAMERA_MOUNT.z / rays[..., 2], np.nan)
    depth = (s + rng.normal(0, 0.005, s.shape)).astype(np.float32)  # optical z = body x depth
    depth[(depth > 8) | (rng.random(s.shape) < 0.05)] = np.nan
    rgb = np.zeros((400, 640, 3), np.uint8)
    return RgbdFrame(0, 0, "camera_optical_frame", rgb, depth, intr, CAMERA_MOUNT)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=50)
    ap.add_argument("--json", action="store_true", help="print one JSON object")
    args = ap.parse_args()
    rng = np.random.default_rng(0)
    fig = Figures("bench fusion", inputs={"repeats": args.repeats, "lidar_steps": 682,
                                          "depth_frame": "640x400"})

    poses = PoseBuffer(max_age_s=60)
    for k in range(1000):  # 10 s of 100 Hz poses, rolling and driving
        t = k * 0.01
        poses.add_pose(int(t * 1e9), Pose(t, 0.1 * t, 0.0, math.radians(5) * math.sin(4 * t),
                                          math.radians(2) * math.sin(3 * t), 0.2))
    scan = make_scan(rng, int(5e9))
    deskew = LidarCloudBuilder(LIDAR_MOUNT, pauta=True)
    naive = LidarCloudBuilder(LIDAR_MOUNT, pauta=True, deskew=False)
    ms_scan = _timeit(lambda: deskew.to_world(scan, poses), args.repeats)
    ms_naive = _timeit(lambda: naive.to_world(scan, poses), args.repeats)
    fig.add("cloud_per_scan_ms", ms_scan, "ours_deskew")
    fig.add("cloud_per_scan_ms", ms_naive, "ours_no_deskew")
    fig.add("points_per_scan_count", len(deskew.to_world(scan, poses).points), "ours_deskew")

    frame = make_depth(rng)
    try:
        from agrihil.fusion import depth_cloud  # noqa: F401
        fig.inputs["depth_to_base"] = "fusion.depth_cloud.rgbd_to_cloud (ROI + voxel grid)"
    except ImportError:
        fig.inputs["depth_to_base"] = "pinhole fallback, stride 4"
    est = GroundPlaneEstimator()
    ms_backproject = _timeit(lambda: rgbd_to_base_points(frame), max(5, args.repeats // 5))
    pts = rgbd_to_base_points(frame)
    t_ns = [0]

    def plane() -> None:
        t_ns[0] += 66_000_000
        est.update(pts, t_ns[0])

    ms_plane = _timeit(plane, max(5, args.repeats // 5))
    from agrihil.messages import PointCloud
    pc = PointCloud(0, "base_link", pts.astype(np.float32))
    ms_align = _timeit(lambda: est.ground_cloud(pc), max(5, args.repeats // 5))
    fig.add("depth_to_base_per_frame_ms", ms_backproject, "ours_deskew")
    fig.add("ground_plane_per_frame_ms", ms_plane, "ours_deskew")
    fig.add("ground_cloud_per_frame_ms", ms_align, "ours_deskew")
    fig.add("depth_frame_total_ms", ms_backproject + ms_plane + ms_align, "ours_deskew")
    fig.add("points_per_depth_frame_count", len(pts), "ours_deskew")

    sync = ClockSync(*XSENS_SAMPLE_TIME_FINE)
    n = 30_000  # 300 s at 100 Hz: the 60 s window is full for most of it
    dev = (np.arange(n) * 100).astype(np.int64)
    recv = (np.arange(n) * 1e7 + rng.exponential(2e6, n)).astype(np.int64)
    t0 = time.perf_counter()
    for d, r in zip(dev, recv):
        sync.update(int(d), int(r))
    fig.add("clock_sync_per_sample_us", (time.perf_counter() - t0) / n * 1e6, "ours_deskew")

    ekf = PoseEstimator(gnss_lever_arm=(0, 0, 1.5))
    ekf.gnss_update(0, (0.0, 0.0, 1.5), FixQuality.RTK_FIXED)
    ekf.heading_update(0, 0.2)
    ekf.gnss_update(1, (0.0, 0.0, 1.5), FixQuality.RTK_FIXED)
    t0 = time.perf_counter()
    for k in range(1, 2001):
        tn = k * 10_000_000
        ekf.imu_update(ImuSample(tn, tn, "ahrs", angular_velocity=(0.0, 0.0, 0.01)))
        if k % 2 == 0:
            ekf.odom_update(Odometry(tn, 0, 0, 0, 1.0, 0.0))
        if k % 10 == 0:
            ekf.gnss_update(tn, (k * 0.01, 0.0, 1.5), FixQuality.RTK_FIXED)
    fig.add("pose_ekf_per_imu_sample_us", (time.perf_counter() - t0) / 2000 * 1e6, "ours_deskew")

    fig.add("whole_pipeline_per_iteration_ms", SEED001_MS_PER_ITERATION, "seed_001")
    fig.add("cloud_share_of_seed_budget_pct", ms_scan / SEED001_MS_PER_ITERATION * 100,
            "ours_deskew")
    fig.print(as_json=args.json)


if __name__ == "__main__":
    main()
