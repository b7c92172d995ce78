"""Crop-monitoring cost per frame (seed 002): segmentation, measurement and each tracker.

Reads ``--frames`` RGB-D frames (with their poses) from a recording (``agrihil sim … --fusion``)
and times, per frame: the classical segmenter (ExG, components, split at the stems) with and
without the stem split (the split is what costs beyond OpenCV's components), the measurement
(eq. 5, eq. 9, world position) and one Algorithm 1 update per criterion (IoU, dynamic radius,
each ± reprojection). The learned segmenter
(``agrihil/models/plant_seg.pt``) is timed per runtime — its network alone (``net_*``) and the
whole ``segment`` call with the decoding — in torch and in OpenCV's DNN module on the exported
ONNX graph, the runtime it picks. Seed 002 gives no speed figure; the camera's frame period
(15 fps: 66.7 ms) is the budget a live pipeline must stay under.

Wall-clock medians (the machine is shared: the minimum is printed too).

    python benchmarks/bench_monitoring.py RECORDING [--frames 60] [--no-learned] [--json]
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # this checkout's agrihil

from agrihil.commands.monitor_cmd import _add_pose, _camera_prefix, _mount  # noqa: E402
from agrihil.drivers.camera.recorded_camera import RgbdAssembler  # noqa: E402
from agrihil.figures import Figures  # noqa: E402
from agrihil.fusion.buffers import PoseBuffer  # noqa: E402
from agrihil.logging import bagio, rosmsgs  # noqa: E402
from agrihil.messages import camera_optical_to_base  # noqa: E402
from agrihil.perception.monitoring.component import pose_matrix  # noqa: E402
from agrihil.perception.monitoring.measure import FilterConfig, measure, passes  # noqa: E402
from agrihil.perception.monitoring.segmenter import ClassicalSegmenter  # noqa: E402
from agrihil.perception.monitoring.tracker import CRITERIA, Tracker, TrackerConfig  # noqa: E402


def read_frames(rec: Path, n: int) -> list:
    types = bagio.topic_types(rec)
    prefix = _camera_prefix(types, None)
    mount, _ = _mount(rec, types, prefix.strip("/").split("/")[0])
    roles = {f"{prefix}/color": "color", f"{prefix}/depth": "depth",
             f"{prefix}/camera_info": "info"}
    pose_topic = "/fusion/pose" if "/fusion/pose" in types else "/odom"
    asm, poses, frames = RgbdAssembler("camera", mount), PoseBuffer(1e9, 0.2), []
    for m in bagio.iter_messages(rec, [*roles, pose_topic]):
        if m.topic == pose_topic:
            _add_pose(poses, rosmsgs.decode(m.msgtype, m.msg, m.log_ns))
        else:
            frames += asm.add(roles[m.topic], m.msg, m.log_ns)
        if len(frames) >= n + 60:  # fusion's pose starts a few seconds in
            break
    posed = [(f, pose_matrix(poses, f.stamp_ns)) for f in frames]
    return [(f, p) for f, p in posed if p is not None][:n]


def learned(figs: Figures, frames: list) -> None:
    """The learned segmenter per runtime: network alone, and the whole segment call."""
    from agrihil.perception.monitoring.learned import RUNTIMES, LearnedSegmenter
    from agrihil.perception.monitoring.plantnet import net_input

    for runtime in RUNTIMES:
        seg = LearnedSegmenter(runtime=runtime)
        seg.segment(frames[0])  # the OpenCV runtime exports its graph on the first frame
        t_net, t_all = [], []
        for f in frames:
            x, _ = net_input(f.rgb)
            t0 = time.perf_counter()
            seg.forward(x)
            t_net.append(1e3 * (time.perf_counter() - t0))
            t0 = time.perf_counter()
            seg.segment(f)
            t_all.append(1e3 * (time.perf_counter() - t0))
        figs.add("net_median_ms", float(np.median(t_net)), f"learned_{runtime}")
        figs.add("net_min_ms", float(np.min(t_net)), f"learned_{runtime}")
        figs.add("segment_median_ms", float(np.median(t_all)), f"learned_{runtime}")
        figs.add("segment_min_ms", float(np.min(t_all)), f"learned_{runtime}")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("recording", type=Path)
    ap.add_argument("--frames", type=int, default=60)
    ap.add_argument("--no-learned", action="store_true", help="skip the learned segmenter")
    ap.add_argument("--json", action="store_true")
    a = ap.parse_args()
    frames = read_frames(a.recording, a.frames)
    if not frames:
        sys.exit(f"{a.recording}: no RGB-D frame with a pose")
    seg, filters = ClassicalSegmenter(), FilterConfig()
    k = frames[0][0].intrinsics
    figs = Figures("bench_monitoring", {"recording": str(a.recording), "frames": len(frames),
                                        "resolution": f"{k.width}x{k.height}"})
    for name, split in (("stem_split", True), ("components_only", False)):
        orig = ClassicalSegmenter._split
        if not split:
            ClassicalSegmenter._split = lambda self, sub, ground: [sub]  # type: ignore[method-assign]
        try:
            t = []
            for f, _ in frames:
                t0 = time.perf_counter()
                seg.segment(f)
                t.append(1e3 * (time.perf_counter() - t0))
        finally:
            ClassicalSegmenter._split = orig  # type: ignore[method-assign]
        figs.add("segment_median_ms", float(np.median(t)), name)
        figs.add("segment_min_ms", float(np.min(t)), name)
    if not a.no_learned:
        learned(figs, [f for f, _ in frames])
    e = camera_optical_to_base(frames[0][0].mount)
    per_frame, t_meas = [], []
    for f, pose in frames:
        insts = seg.segment(f)
        t0 = time.perf_counter()
        dets = [d for d in (measure(f, i, pose, e, filters) for i in insts) if d is not None]
        t_meas.append(1e3 * (time.perf_counter() - t0))
        per_frame.append((pose, [d for d in dets if passes(d, filters)]))
    figs.add("measure_median_ms", float(np.median(t_meas)))
    figs.add("instances_per_frame_count", float(np.mean([len(d) for _, d in per_frame])))
    for c in CRITERIA:
        tr = Tracker(TrackerConfig(c), k, e)
        t = []
        for n, (pose, dets) in enumerate(per_frame):
            keep = [d for d in dets if tr.in_fov(d.instance)]
            t0 = time.perf_counter()
            tr.update(n, pose, keep)
            t.append(1e3 * (time.perf_counter() - t0))
        figs.add("track_median_ms", float(np.median(t)), c)
        figs.add("track_max_ms", float(np.max(t)), c)
    figs.print(a.json)


if __name__ == "__main__":
    main()
