"""The grid-map row chain's CPU per camera frame, stage by stage (issue 19: p99 ≤ 20 ms).

Input: the strawberry robot's camera stream as ``bench_control_latency.py`` drives it
(lockstep closed loop on grid-map rows, render scale 0.1, 5 fps), recorded once; then every
frame goes ``--repeats`` times through fusion's ground plane (depth → base_link cloud, plane
update, ground-aligned cloud) and seed 003's grid-map detector (vegetation, grid map, window
clusters, lines, row definition). Per stage: thread CPU time per frame, the median and the
p99 over frames of each frame's best pass (the machine is shared). The peers below are timed
in process CPU time, every thread's: open3d spreads its work over OpenMP threads.

Side by side, on the same frames:

- the lines: ``huber_line`` (ours) against ``cv2.fitLine(DIST_HUBER)``, the library fit it
  stands in for (same pixels, same Huber constant);
- the camera cloud's voxel grid: fusion's numpy grid against open3d's ``voxel_down_sample``;
- the ground plane's RANSAC: ours (seeded, repeatable) against open3d's ``segment_plane``
  (same threshold and iterations), on each frame's plane inliers (~1,300 points).

    PYTHONPATH=. python benchmarks/bench_gridmap_chain.py [--seconds 10] [--repeats 5] [--json]
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from collections import defaultdict
from pathlib import Path
from typing import Any, Callable

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))  # this checkout's agrihil

from agrihil.commands.sim_cmd import run_recorded  # noqa: E402
from agrihil.config import load_vehicle  # noqa: E402
from agrihil.figures import Figures  # noqa: E402
from agrihil.fusion import depth_cloud  # noqa: E402
from agrihil.fusion.components import rgbd_to_base_points  # noqa: E402
from agrihil.fusion.ground_plane import GroundPlaneEstimator, ransac_plane  # noqa: E402
from agrihil.messages import PointCloud, RgbdFrame  # noqa: E402
from agrihil.perception import rows_gridmap as rg  # noqa: E402


def record(seconds: float) -> list[RgbdFrame]:
    """The camera frames of the latency benchmark's strawberry run."""
    frames: list[RgbdFrame] = []

    def setup(sim: Any) -> None:
        sim.rt.bus.subscribe("/camera/rgbd", frames.append)

    with tempfile.TemporaryDirectory() as tmp:
        run_recorded("strawberry", None, seconds, Path(tmp) / "run", motion="motors", seed=None,
                     render_scale=0.1, command="bench", rrd=False, view=False, progress=False,
                     control=True, vehicle_cfg=load_vehicle(ROOT / "configs" /
                                                            "strawberry_robot.yaml"),
                     setup=setup, camera_fps=5.0)
    return frames


class Stages:
    """Thread CPU per stage and frame: the best of the passes, frame by frame."""

    def __init__(self) -> None:
        self.best: dict[str, dict[int, float]] = defaultdict(dict)

    def run(self, stage: str, frame: int, fn: Callable[..., Any], *args: Any) -> Any:
        t0 = time.thread_time()
        out = fn(*args)
        dt = time.thread_time() - t0
        self.best[stage][frame] = min(self.best[stage].get(frame, dt), dt)
        return out

    def add_to(self, figs: Figures) -> None:
        for stage, per_frame in self.best.items():
            ms = np.asarray(list(per_frame.values())) * 1e3
            figs.add(f"{stage}_p50_ms", round(float(np.percentile(ms, 50)), 3))
            figs.add(f"{stage}_p99_ms", round(float(np.percentile(ms, 99)), 3))


def chain(frames: list[RgbdFrame], repeats: int, figs: Figures) -> list[dict[str, Any]]:
    """Every frame through the chain ``repeats`` times; the last pass's inputs to the peers."""
    st = Stages()
    kept: list[dict[str, Any]] = []
    for _ in range(repeats):
        est = GroundPlaneEstimator()
        det = rg.GridMapRowDetector()
        cfg = det.cfg
        kept = []
        for k, fr in enumerate(frames):
            t0 = time.thread_time()
            pts = st.run("ground_cloud_from_depth", k, rgbd_to_base_points, fr)
            cloud = PointCloud(fr.stamp_ns, "base_link", pts.astype(np.float32))
            st.run("ground_plane_update", k, est.update, cloud.points, cloud.stamp_ns)
            ground = st.run("ground_aligned_cloud", k, est.ground_cloud, cloud)
            t1 = time.thread_time()
            veg = st.run("gridmap_vegetation", k, rg.vegetation, ground.points, cfg)
            img = st.run("gridmap_map", k, rg.grid_map, veg, cfg)
            rows = st.run("gridmap_clusters", k, det.cluster, img, cfg.clustering)
            lines = st.run("gridmap_lines", k, det.lines, rows, cfg.line)
            st.run("gridmap_row_definition", k, det.finish, fr.stamp_ns, lines)
            t2 = time.thread_time()
            for stage, dt in (("ground_plane", t1 - t0), ("gridmap_detector", t2 - t1),
                              ("chain", t2 - t0)):
                st.best[stage][k] = min(st.best[stage].get(k, dt), dt)
            kept.append({"pts": np.asarray(cloud.points, np.float64), "rows": rows,
                         "inliers": est.last_inliers})
    st.add_to(figs)
    return kept


def _per_call_ms(fn: Callable[[Any], Any], items: list[Any], repeats: int) -> float:
    """Median over items of the best CPU time of a call, all threads (open3d uses OpenMP)."""
    best = []
    for it in items:
        ts = []
        for _ in range(repeats):
            t0 = time.process_time()
            fn(it)
            ts.append(time.process_time() - t0)
        best.append(min(ts))
    return float(np.median(best)) * 1e3


def peers(frames: list[RgbdFrame], kept: list[dict[str, Any]], repeats: int,
          figs: Figures) -> None:
    import cv2
    import open3d as o3d

    cfg = rg.GridMapConfig()
    px = [(rg.pixels_to_base(c.vu, cfg) / cfg.resolution_m).astype(np.float32)
          for f in kept for c in f["rows"].values()]
    figs.add("line_ms", round(_per_call_ms(lambda p: rg.huber_line(p.astype(np.float64)), px,
                                           repeats), 3), method="ours")
    figs.add("line_ms", round(_per_call_ms(
        lambda p: cv2.fitLine(p, cv2.DIST_HUBER, 0, 0.01, 0.01), px, repeats), 3),
        method="opencv")

    settings = depth_cloud.CloudSettings(leaf_m=None, colors=False)
    roi_pts = [np.asarray(depth_cloud.rgbd_to_cloud(fr, settings).points, np.float64)
               for fr in frames]
    leaf = depth_cloud.CloudSettings().leaf_m
    assert leaf is not None
    figs.add("voxel_ms", round(_per_call_ms(lambda p: depth_cloud.voxel_downsample(p, leaf),
                                            roi_pts, repeats), 3), method="ours")
    figs.add("voxel_ms", round(_per_call_ms(
        lambda p: o3d.geometry.PointCloud(o3d.utility.Vector3dVector(p)).voxel_down_sample(leaf),
        roi_pts, repeats), 3), method="open3d")

    gp = GroundPlaneEstimator().cfg
    ground = [f["inliers"] for f in kept if f["inliers"] is not None]
    figs.add("ransac_ms", round(_per_call_ms(
        lambda p: ransac_plane(p, gp.distance_threshold_m, gp.iterations,
                               np.random.default_rng(0)), ground, repeats), 3), method="ours")
    o3d.utility.random.seed(0)
    figs.add("ransac_ms", round(_per_call_ms(
        lambda p: o3d.geometry.PointCloud(o3d.utility.Vector3dVector(p)).segment_plane(
            gp.distance_threshold_m, 3, gp.iterations), ground, repeats), 3), method="open3d")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=10.0)
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--json", action="store_true")
    a = ap.parse_args()
    frames = record(a.seconds)
    figs = Figures("bench gridmap chain", inputs={"scenario": "strawberry", "seconds": a.seconds,
                                                  "repeats": a.repeats, "render_scale": 0.1})
    figs.add("frames_count", len(frames))
    kept = chain(frames, a.repeats, figs)
    peers(frames, kept, a.repeats, figs)
    figs.print(a.json)


if __name__ == "__main__":
    main()
