"""Camera row detector cost (seed 000): the whole pipeline per frame, by stage and input size.

Real images from ``../shared/realdata`` (CRBD 320 × 240, CRDLD 512 × 512) and a rendered
rice-paddy frame (640 × 360, the rice weeder's camera at render scale 0.5), each through
segmentation → lines (fragments, IoU-Plus, filters, dedup, curves) → tracker → ground
projection, as ``CameraRowDetector.detect`` runs it on the stack. Frames wider than the
detector's ``work_width`` (320) are scaled down first; the input size and the working size
are both printed. Goal (issue 16): classical ≥ 30 FPS, deeplab ≥ 10 FPS on this 2-core CPU;
seed 000: 18.7 FPS on an RTX 3090 (DeepLabv3+, Table 3). ``deeplab`` runs the shipped
checkpoint through eager torch, TorchScript (traced, frozen), ONNX Runtime and OpenCV's DNN
module side by side, at each of ``--threads`` (torch's, ONNX Runtime's and OpenCV's thread
count alike), so the faster runtime can be picked (``DeepLabSegmenter``'s default);
``deeplab_onnxruntime_single`` is the network's one view, without the mirrored one the
segmenter averages in by default (what that view costs); ``--checkpoint`` times
another checkpoint (a training candidate: its input size and strides) instead of the shipped
one.
``classical_control`` and ``deeplab_control`` are the vehicle's pipeline
(``CameraRowsConfig.for_control`` with the vehicle config's region of interest: the ground
within ``roi_far_m`` ahead and ``roi_half_width_m`` either side), on the rendered frame only: it needs the camera mount.

Medians over ``--repeats`` of wall clock and of process CPU time (the machine is shared:
under load the CPU time is the figure that says what one free core would do).

    OMP_NUM_THREADS=1 python benchmarks/bench_rows_camera.py [--repeats 30] [--threads 1,2]
        [--checkpoint CKPT] [--json]
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))  # this checkout's agrihil

from agrihil.figures import Figures  # noqa: E402
from agrihil.messages import CameraIntrinsics, Pose  # noqa: E402
from agrihil.perception.rows_camera.detector import (  # noqa: E402
    CameraRowDetector, CameraRowsConfig,
)

REAL = ROOT.parent / "shared" / "realdata"


def _images() -> dict[str, np.ndarray]:
    import cv2

    out = {}
    for name, p in (("crbd_320x240", REAL / "CRBD" / "images" / "crop_row_001.JPG"),
                    ("crdld_512x512", REAL / "CRDLDv2_test_subset" / "image" / "0.jpg")):
        bgr = cv2.imread(str(p))
        if bgr is not None:
            out[name] = cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB)
    from agrihil.commands.eval_camera import simulate

    out["sim_640x360"] = simulate("cloudy", 1, 0.5).frames[0].rgb
    return out


def measure(rgb: np.ndarray, repeats: int, det: CameraRowDetector) -> dict[str, float]:
    h, w = rgb.shape[:2]
    intr = CameraIntrinsics(w, h, 0.73 * w, 0.73 * w, (w - 1) / 2, (h - 1) / 2)
    mount = Pose(0.6, 0.0, 1.3, 0.0, 0.698, 0.0)
    det.detect(0, rgb, intr, mount)  # warm-up (imports, first allocation)
    total, cpu, seg, lines, trk = [], [], [], [], []
    for k in range(repeats):
        t0, c0 = time.perf_counter(), time.process_time()
        r = det.detect(k, rgb, intr, mount)
        total.append((time.perf_counter() - t0) * 1e3)
        cpu.append((time.process_time() - c0) * 1e3)
        seg.append(r.segment_ms)
        lines.append(r.lines_ms)
        trk.append(r.track_ms)
    med = statistics.median(total)
    cmed = statistics.median(cpu)
    return {"frame_median_ms": med, "frame_best_ms": min(total), "frame_rate_fps": 1e3 / med,
            "frame_cpu_median_ms": cmed, "frame_rate_cpu_fps": 1e3 / cmed,
            "segment_median_ms": statistics.median(seg),
            "lines_median_ms": statistics.median(lines),
            "track_median_ms": statistics.median(trk),
            "work_width_count": min(w, det.cfg.work_width or w), "rows_count": len(r.rows)}


def _detector(method: str, threads: int, checkpoint: Path | None = None) -> CameraRowDetector:
    """classical, deeplab_<runtime> (torch, torchscript, onnxruntime, opencv; with
    ``_single`` the network's one view, without the mirrored one averaged in),
    classical_control or deeplab_control."""
    if method == "classical":
        return CameraRowDetector()
    if method.endswith("_control"):
        from agrihil.config import RowsCameraConfig

        rc = RowsCameraConfig()
        return CameraRowDetector(CameraRowsConfig.for_control(
            method.removesuffix("_control"), rc.roi_far_m, rc.roi_half_width_m))
    from agrihil.perception.rows_camera.deeplab import DEFAULT_CHECKPOINT, DeepLabSegmenter

    runtime = method.split("_", 1)[1].removesuffix("_single")
    return CameraRowDetector(CameraRowsConfig(segmentation="deeplab"),
                             DeepLabSegmenter(checkpoint or DEFAULT_CHECKPOINT, runtime=runtime,
                                              threads=threads,
                                              flip=not method.endswith("_single")))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=30)
    ap.add_argument("--json", action="store_true")
    ap.add_argument("--methods", default="classical,deeplab_torch,deeplab_torchscript,"
                                         "deeplab_onnxruntime,deeplab_onnxruntime_single,"
                                         "deeplab_opencv,"
                                         "classical_control,deeplab_control")
    ap.add_argument("--threads", default="1,2", help="thread counts, comma-separated")
    ap.add_argument("--checkpoint", type=Path, default=None,
                    help="deeplab checkpoint to time (default: the shipped one)")
    a = ap.parse_args()
    methods = a.methods.split(",")
    counts = [int(t) for t in a.threads.split(",")]
    figs = Figures("bench rows_camera", inputs={"repeats": a.repeats, "methods": methods,
                                                "threads": counts,
                                                "checkpoint": str(a.checkpoint or "")})
    images = _images()
    import cv2
    import torch

    for t in counts:
        torch.set_num_threads(t)
        cv2.setNumThreads(t)
        for m in methods:
            for name, rgb in images.items():
                if m.endswith("_control") and not name.startswith("sim"):
                    continue  # the region of interest needs the camera's mount
                for k, v in measure(rgb, a.repeats, _detector(m, t, a.checkpoint)).items():
                    figs.add(k, v, method=f"{m}_t{t}_{name}")
    figs.add("seed_000_rtx3090_fps", 18.7)
    figs.print(a.json)


if __name__ == "__main__":
    main()
