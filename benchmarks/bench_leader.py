"""Leader-detector cost per camera frame (seed 004: IYO-RGBD ran at 62.5 fps on a Jetson AGX
Xavier; our goal for a learned detector is ≥ 30 fps on this 2-core CPU).

- ``depth``: the depth detector (corridor → bird's-eye components → window band → rear face)
  plus positioning, on a 640×400 depth frame of a tractor's rear 6.5 m from the camera;
- ``marker``: the ArUco board detector + PnP on a 640×400 grey frame with the board at 6 m;
- ``yolo``: a YOLO-shaped network (a strided conv backbone to stride 32 and a v8-style head,
  ~0.4 M parameters, random weights: the cost is the architecture's, not a trained model's)
  at 320×320 and 640×640 input, run side by side by torch (1 thread and 2) and by OpenCV's
  ``cv2.dnn`` on the same network exported to ONNX, plus our letterbox/decode/NMS;
- ``window``: the shipped window network (``agrihil/models/leader_window.pt``, 256×160
  input) through the whole ``learned`` detector on a 640×400 frame (resize, network and the
  mirrored frame's pass, peak decoding, window edge refinement), by torch and by ``cv2.dnn``
  on its ONNX export, 1 thread and 2; ``_single``: cv2.dnn, one pass, no refinement.

Wall-clock medians over ``--repeats`` (the machine is shared: the minimum is printed too).

    python benchmarks/bench_leader.py [--repeats 20] [--only depth,marker,yolo,window] [--json]
"""

from __future__ import annotations

import argparse
import math
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # this checkout's agrihil

from agrihil.figures import Figures  # noqa: E402
from agrihil.fusion.depth_cloud import base_rays  # noqa: E402
from agrihil.messages import CameraIntrinsics, Pose, RgbdFrame  # noqa: E402
from agrihil.perception.leader.depth_detector import DepthDetector  # noqa: E402
from agrihil.perception.leader.positioning import locate  # noqa: E402

INTR = CameraIntrinsics(640, 400, 466.0, 466.0, 319.5, 199.5)
MOUNT = Pose(x=2.9, z=1.6, pitch=math.radians(5.0))


def _timed(fn, repeats: int) -> tuple[float, float]:
    fn()  # warm-up (caches, lazy init)
    t = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        t.append((time.perf_counter() - t0) * 1e3)
    return float(np.median(t)), float(np.min(t))


def _depth_frame() -> RgbdFrame:
    rays, o = base_rays(INTR, MOUNT)
    r = rays.astype(np.float64)
    with np.errstate(divide="ignore", invalid="ignore"):
        t = np.where(-o[2] / r[2] > 0, -o[2] / r[2], np.inf)
        tf = (9.45 - o[0]) / r[0]
    y, z = o[1] + tf * r[1], o[2] + tf * r[2]
    hit = (tf > 0) & (np.abs(y) < 1.15) & (z < 2.75) & (tf < t)
    d = np.where(hit, tf, t).reshape(INTR.height, INTR.width).astype(np.float32)
    rng = np.random.default_rng(0)
    d *= 1 + rng.normal(0, 0.01, d.shape).astype(np.float32)
    return RgbdFrame(0, 0, "camera_optical", np.zeros((400, 640, 3), np.uint8), d, INTR, MOUNT)


def bench_depth(figs: Figures, repeats: int) -> None:
    frame, det = _depth_frame(), DepthDetector()

    def run() -> None:
        boxes = det.detect(frame)
        locate(frame.depth, boxes[0], INTR, MOUNT)

    med, best = _timed(run, repeats)
    figs.add("frame_time_ms", round(med, 2), method="depth_640x400")
    figs.add("frame_time_min_ms", round(best, 2), method="depth_640x400")
    figs.add("rate_fps", round(1e3 / med, 1), method="depth_640x400")


def bench_marker(figs: Figures, repeats: int) -> None:
    import cv2

    from agrihil.perception.leader.marker_detector import MarkerConfig, MarkerDetector, board

    art = board(MarkerConfig()).generateImage((1040, 690), marginSize=20)
    img = np.full((400, 640), 140, np.uint8)
    small = cv2.resize(art, (80, 53), interpolation=cv2.INTER_AREA)  # ~1 m board at 6 m
    img[150:203, 280:360] = small
    frame = RgbdFrame(0, 0, "camera_optical", np.repeat(img[:, :, None], 3, axis=2),
                      np.full((400, 640), np.nan, np.float32), INTR, MOUNT)
    det = MarkerDetector()
    med, best = _timed(lambda: det.detect(frame), repeats)
    figs.add("frame_time_ms", round(med, 2), method="marker_640x400")
    figs.add("frame_time_min_ms", round(best, 2), method="marker_640x400")
    figs.add("rate_fps", round(1e3 / med, 1), method="marker_640x400")


def _yolo_like(torch):  # noqa: ANN001, ANN202
    nn = torch.nn

    def cbl(i: int, o: int, s: int) -> list:
        return [nn.Conv2d(i, o, 3, s, 1, bias=False), nn.BatchNorm2d(o), nn.SiLU()]

    layers = cbl(3, 16, 2) + cbl(16, 32, 2) + cbl(32, 32, 1) + cbl(32, 64, 2) + cbl(64, 64, 1) \
        + cbl(64, 96, 2) + cbl(96, 128, 2) + cbl(128, 128, 1)

    class Net(nn.Module):
        def __init__(self) -> None:
            super().__init__()
            self.body = nn.Sequential(*layers)
            self.head = nn.Conv2d(128, 4 + 2, 1)  # cx cy w h + 2 classes, v8 layout

        def forward(self, x):  # noqa: ANN001, ANN202
            y = self.head(self.body(x))
            return y.flatten(2)  # (1, 6, N)

    return Net().eval()


def bench_yolo(figs: Figures, repeats: int) -> None:
    import cv2
    import torch

    from agrihil.perception.leader.yolo_onnx import YoloConfig, YoloOnnxDetector

    net = _yolo_like(torch)
    params = sum(p.numel() for p in net.parameters())
    figs.inputs["yolo_parameters"] = int(params)
    frame = RgbdFrame(0, 0, "camera_optical", np.zeros((400, 640, 3), np.uint8),
                      np.full((400, 640), np.nan, np.float32), INTR, MOUNT)
    with tempfile.TemporaryDirectory() as tmp:
        for size in (320, 640):
            x = torch.zeros(1, 3, size, size)
            path = Path(tmp) / f"net{size}.onnx"
            torch.onnx.export(net, x, str(path), dynamo=False, opset_version=12)
            for threads in (1, 2):
                torch.set_num_threads(threads)
                cv2.setNumThreads(threads)

                def run_torch() -> None:
                    with torch.inference_mode():
                        net(x)

                med, best = _timed(run_torch, repeats)
                m = f"yolo_torch_{size}_{threads}thr"
                figs.add("frame_time_ms", round(med, 2), method=m)
                figs.add("frame_time_min_ms", round(best, 2), method=m)
                figs.add("rate_fps", round(1e3 / med, 1), method=m)
                det = YoloOnnxDetector(path, YoloConfig(input_size=size))
                med, best = _timed(lambda: det.detect(frame), repeats)
                m = f"yolo_cv2dnn_{size}_{threads}thr"
                figs.add("frame_time_ms", round(med, 2), method=m)
                figs.add("frame_time_min_ms", round(best, 2), method=m)
                figs.add("rate_fps", round(1e3 / med, 1), method=m)


def bench_window(figs: Figures, repeats: int) -> None:
    import cv2
    import torch

    from agrihil.perception.leader.window_detector import WindowDetector

    rng = np.random.default_rng(0)
    frame = RgbdFrame(0, 0, "camera_optical", rng.integers(0, 255, (400, 640, 3), np.uint8),
                      np.full((400, 640), np.nan, np.float32), INTR, MOUNT)
    for runtime, single in (("torch", False), ("opencv", False), ("opencv", True)):
        det = WindowDetector(runtime=runtime, mirror=not single, refine=not single)
        figs.inputs["window_parameters"] = int(sum(p.numel() for p in det.net.parameters()))
        for threads in (1,) if single else (1, 2):
            torch.set_num_threads(threads)
            cv2.setNumThreads(threads)
            c0 = time.process_time()
            med, best = _timed(lambda: det.detect(frame), repeats)
            cpu = (time.process_time() - c0) * 1e3 / (repeats + 1)
            m = f"window_{runtime}_256x160_{threads}thr" + ("_single" if single else "")
            # CPU time per frame: on a loaded machine, what a 1-thread run would take idle
            figs.add("frame_cpu_ms", round(cpu, 2), method=m)
            figs.add("frame_time_ms", round(med, 2), method=m)
            figs.add("frame_time_min_ms", round(best, 2), method=m)
            figs.add("rate_fps", round(1e3 / med, 1), method=m)


BENCHES = {"depth": bench_depth, "marker": bench_marker, "yolo": bench_yolo,
           "window": bench_window}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=20)
    ap.add_argument("--only", default=",".join(BENCHES), help="comma-separated benches")
    ap.add_argument("--json", action="store_true")
    a = ap.parse_args()
    figs = Figures("bench leader", inputs={"repeats": a.repeats, "frame": "640x400"})
    for name in a.only.split(","):
        BENCHES[name](figs, a.repeats)
    figs.print(a.json)


if __name__ == "__main__":
    main()
