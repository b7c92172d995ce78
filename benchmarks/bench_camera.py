"""Depth to cloud + pass-through ROI + voxel grid (seed 003 §3.1.1), ours vs open3d.

For a 640×400 (OAK stereo native) and a 1280×720 (colour-aligned) depth frame of the seed 003
rig — camera 0.95 m up, 30° down, ground with 0.25 m-high crop mounds every 1.0 m, 3 mm depth
noise, 5 % invalid pixels — it times, per frame:

- ours:   agrihil.fusion.depth_cloud (cached rays, numpy transform, ROI mask, voxel centroids)
- open3d: RGBDImage.create_from_color_and_depth + PointCloud.create_from_rgbd_image (with the
          mount as extrinsic) + crop to the same ROI box + voxel_down_sample

and checks both give the same voxels (our grid anchored like open3d's for the comparison).
Also the one-off cost of undistorting the ray grid for a lens with distortion.

    python benchmarks/bench_camera.py [--repeats 15] [--leaf 0.05] [--json]
"""

from __future__ import annotations

import argparse
import math
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # this checkout's agrihil

from agrihil.drivers.camera.frames import base_to_optical, optical_to_base
from agrihil.figures import Figures
from agrihil.fusion.depth_cloud import (CloudSettings, Roi, base_rays, depth_to_base,
                                        depth_to_base_xyz, pixel_rays, rgbd_to_cloud,
                                        voxel_downsample)
from agrihil.messages import CameraIntrinsics, Pose, RgbdFrame

MOUNT = Pose(0.0, 0.0, 0.95, 0.0, math.radians(30.0), 0.0)  # seed 003 rig


def scene(intr: CameraIntrinsics, rng: np.random.Generator) -> RgbdFrame:
    """Ground with crop mounds (raised cosine rows along x, 1 m apart), ray-marched."""
    rx, ry = pixel_rays(intr)
    t = optical_to_base(MOUNT)
    d = np.stack([rx, ry, np.ones_like(rx)], -1).astype(np.float64) @ t[:3, :3].T
    o = t[:3, 3]

    def height(x, y):
        return 0.125 * (1 + np.cos(2 * np.pi * y / 1.0))

    # fixed-point iteration: depth where the ray meets z = h(x, y)
    with np.errstate(divide="ignore", invalid="ignore"):
        s = np.where(d[..., 2] < 0, -o[2] / d[..., 2], np.nan)
        for _ in range(30):
            x, y = o[0] + s * d[..., 0], o[1] + s * d[..., 1]
            s = np.where(d[..., 2] < 0, (height(x, y) - o[2]) / d[..., 2], np.nan)
    depth = (s + rng.normal(0, 0.003, s.shape)).astype(np.float32)
    depth[rng.random(s.shape) < 0.05] = np.nan
    depth[depth > 20] = np.nan
    rgb = rng.integers(0, 255, (intr.height, intr.width, 3), dtype=np.uint8)
    return RgbdFrame(0, 0, "camera_optical_frame", rgb, depth, intr, MOUNT)


def time_ours(frame: RgbdFrame, settings: CloudSettings, repeats: int) -> dict[str, float]:
    """The stages of rgbd_to_cloud, timed one by one (same calls, same order)."""
    base_rays(frame.intrinsics, frame.mount)  # cached per camera and mount: not per-frame work
    stages: dict[str, list[float]] = {"backproject_ms": [], "roi_ms": [], "voxel_ms": [],
                                      "total_ms": []}
    for _ in range(repeats):
        t0 = time.perf_counter()
        x, y, z, idx = depth_to_base_xyz(frame.depth, frame.intrinsics, frame.mount,
                                         min_depth_m=settings.min_depth_m,
                                         max_depth_m=settings.max_depth_m)
        t1 = time.perf_counter()
        keep = settings.roi.mask_xyz(x, y, z)
        x, y, z, idx = x[keep], y[keep], z[keep], idx[keep]
        t2 = time.perf_counter()
        pts = np.stack([x, y, z], axis=1)
        cent, _, _ = voxel_downsample(pts, settings.leaf_m, frame.rgb.reshape(-1, 3)[idx])
        t3 = time.perf_counter()
        for k, v in zip(stages, (t1 - t0, t2 - t1, t3 - t2, t3 - t0)):
            stages[k].append(v * 1e3)
    out = {k: float(np.median(v)) for k, v in stages.items()}
    out["points_in_roi_count"] = int(len(pts))
    out["voxels_count"] = int(len(cent))
    out["frame_rate_fps"] = 1e3 / out["total_ms"]
    # the whole-frame function the stack calls
    t0 = time.perf_counter()
    for _ in range(repeats):
        rgbd_to_cloud(frame, settings)
    out["rgbd_to_cloud_ms"] = (time.perf_counter() - t0) / repeats * 1e3
    return out


def time_open3d(frame: RgbdFrame, settings: CloudSettings, repeats: int):
    import open3d as o3d

    i = frame.intrinsics
    intr = o3d.camera.PinholeCameraIntrinsic(i.width, i.height, i.fx, i.fy, i.cx, i.cy)
    extrinsic = base_to_optical(frame.mount)  # open3d wants world (base_link) → camera
    r = settings.roi
    box = o3d.geometry.AxisAlignedBoundingBox(
        np.array([r.x_min, r.y_min, max(r.z_min, -1e3)]), np.array([r.x_max, r.y_max, r.z_max]))
    stages = {"backproject_ms": [], "roi_ms": [], "voxel_ms": [], "total_ms": []}
    for _ in range(repeats):
        t0 = time.perf_counter()
        depth = np.nan_to_num(frame.depth, nan=0.0)  # open3d's invalid depth is 0
        depth[depth < settings.min_depth_m] = 0.0
        rgbd = o3d.geometry.RGBDImage.create_from_color_and_depth(
            o3d.geometry.Image(frame.rgb), o3d.geometry.Image(depth), depth_scale=1.0,
            depth_trunc=settings.max_depth_m, convert_rgb_to_intensity=False)
        pc = o3d.geometry.PointCloud.create_from_rgbd_image(rgbd, intr, extrinsic)
        t1 = time.perf_counter()
        pc = pc.crop(box)
        t2 = time.perf_counter()
        down = pc.voxel_down_sample(settings.leaf_m)
        t3 = time.perf_counter()
        for k, v in zip(stages, (t1 - t0, t2 - t1, t3 - t2, t3 - t0)):
            stages[k].append(v * 1e3)
    out = {k: float(np.median(v)) for k, v in stages.items()}
    out["points_in_roi_count"] = len(pc.points)
    out["voxels_count"] = len(down.points)
    out["frame_rate_fps"] = 1e3 / out["total_ms"]
    return out, np.asarray(pc.points), np.asarray(down.points)


def agreement_mm(frame: RgbdFrame, settings: CloudSettings, o3d_roi: np.ndarray,
                 o3d_down: np.ndarray) -> tuple[float, int]:
    """Max distance from each open3d centroid to ours, with our grid anchored like open3d's
    (its cloud's minimum minus half a leaf), and the difference in voxel count."""
    from scipy.spatial import cKDTree

    pts, _ = depth_to_base(frame.depth, frame.intrinsics, frame.mount,
                           min_depth_m=settings.min_depth_m, max_depth_m=settings.max_depth_m)
    pts = pts[settings.roi.mask(pts)]
    leaf = settings.leaf_m
    ours, _, _ = voxel_downsample(pts, leaf, origin=o3d_roi.min(axis=0) - leaf / 2)
    dist, _ = cKDTree(ours).query(o3d_down)
    return float(dist.max() * 1e3), int(len(ours) - len(o3d_down))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--repeats", type=int, default=15)
    ap.add_argument("--leaf", type=float, default=0.05, help="voxel leaf size, m")
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args()
    rng = np.random.default_rng(0)
    settings = CloudSettings(roi=Roi(), leaf_m=args.leaf, min_depth_m=0.2, max_depth_m=20.0)
    fig = Figures("bench camera", inputs={"repeats": args.repeats, "leaf_m": args.leaf,
                                          "roi": "x 0..3 m, y -2..2 m, z <= 3 m (seed 003)",
                                          "mount": "z 0.95 m, pitch 30 deg"})
    for w, h, f in ((640, 400, 400.0), (1280, 720, 800.0)):
        frame = scene(CameraIntrinsics(w, h, f, f, (w - 1) / 2, (h - 1) / 2), rng)
        tag = f"{w}x{h}"
        ours = time_ours(frame, settings, args.repeats)
        o3d_fig, o3d_roi, o3d_down = time_open3d(frame, settings, args.repeats)
        for k, v in ours.items():
            fig.add(k, v, method=f"ours_{tag}")
        for k, v in o3d_fig.items():
            fig.add(k, v, method=f"open3d_{tag}")
        diff_mm, diff_n = agreement_mm(frame, settings, o3d_roi, o3d_down)
        fig.add(f"centroid_max_diff_{tag}_mm", diff_mm)
        fig.add(f"voxel_count_diff_{tag}_count", diff_n)
        fig.add(f"speedup_{tag}_x", o3d_fig["total_ms"] / ours["total_ms"])
    # one-off: undistorting the ray grid of a 1280x720 lens with distortion
    lens = CameraIntrinsics(1280, 720, 800.0, 800.0, 639.5, 359.5, "rational_polynomial",
                            (2.1, 0.6, 0.0003, -0.0002, 0.01, 2.45, 1.2, 0.08))
    t0 = time.perf_counter()
    pixel_rays(lens)
    fig.add("ray_grid_undistort_1280x720_ms", (time.perf_counter() - t0) * 1e3)
    fig.print(as_json=args.json)


if __name__ == "__main__":
    main()
