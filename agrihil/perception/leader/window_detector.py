"""The ``learned`` leader detector on the project's own window network (``window_net``): the
shipped ``agrihil/models/leader_window.pt`` unless the config names another checkpoint.

Runtime: ``torch`` (eager, one thread) or ``opencv`` (the checkpoint exported to ONNX in
memory and run by ``cv2.dnn``); ``benchmarks/bench_leader.py`` measures both, and the
default is the faster one there: opencv, 18.0 ms CPU per 640×400 frame on one thread against
torch's 21.3 ms (both passes and the edge refinement; one cv2.dnn pass alone 12.8 ms).

Each frame also runs mirrored and the two output maps are averaged (``mirror_average``): the
trained network's own left/right bias (its window boxes sat a steady 4–5.5 px left of the
truth at 640 px, and as far left on mirrored frames) cancels, for a second forward pass.
The window box's left and right edges are then refined to a fraction of a pixel on the
full-resolution frame (``window_edges``): the network's stride-8 box scatters 2–3 px.
"""

from __future__ import annotations

import io
from importlib import resources
from pathlib import Path

import numpy as np

from agrihil.messages import RgbdFrame
from agrihil.perception.leader.detector import CAB_WINDOW, TRACTOR, Detection
from agrihil.perception.leader.window_edges import refine_columns
from agrihil.perception.leader.window_net import (INPUT_H, INPUT_W, decode, load, mirror_average,
                                                  to_input)

RUNTIMES = ("torch", "opencv")
LABELS = (CAB_WINDOW, TRACTOR)


def shipped_model() -> Path:
    return Path(str(resources.files("agrihil") / "models" / "leader_window.pt"))


class WindowDetector:
    name = "learned"

    def __init__(self, model: str | Path | None = None, score_threshold: float = 0.3,
                 runtime: str = "opencv", mirror: bool = True, refine: bool = True) -> None:
        import torch

        if runtime not in RUNTIMES:
            raise ValueError(f"leader runtime {runtime!r}: expected one of {', '.join(RUNTIMES)}")
        path = Path(model) if model is not None else shipped_model()
        if not path.is_file():
            raise ValueError(f"leader model {path}: no such file")
        self.net, self.meta = load(str(path))
        self.classes = self.net.classes
        self.threshold = score_threshold
        self.runtime = runtime
        self.mirror = mirror
        self.refine = refine
        self._cv = None
        if runtime == "opencv":
            import cv2

            buf = io.BytesIO()
            torch.onnx.export(self.net, torch.zeros(1, 3, INPUT_H, INPUT_W), buf, dynamo=False)
            self._cv = cv2.dnn.readNetFromONNX(np.frombuffer(buf.getvalue(), np.uint8))

    def forward(self, x: np.ndarray) -> np.ndarray:
        """The raw output map (5·C, h, w) of one input tensor."""
        if self._cv is not None:
            self._cv.setInput(x)
            return np.asarray(self._cv.forward())[0]
        import torch

        with torch.inference_mode():
            return self.net(torch.from_numpy(x))[0].numpy()

    def detect(self, frame: RgbdFrame) -> list[Detection]:
        h, w = frame.rgb.shape[:2]
        x = to_input(frame.rgb)
        out = self.forward(x)
        if self.mirror:
            out = mirror_average(out, self.forward(np.ascontiguousarray(x[..., ::-1])), self.classes)
        boxes = decode(out, self.classes, self.threshold, w / INPUT_W, h / INPUT_H)
        dets = []
        for b in boxes:
            if b.cls >= len(LABELS):
                continue
            u0, u1 = max(b.u0, 0.0), min(b.u1, float(w))
            v0, v1 = max(b.v0, 0.0), min(b.v1, float(h))
            if self.refine and LABELS[b.cls] == CAB_WINDOW:
                u0, u1 = refine_columns(frame.rgb, u0, v0, u1, v1)
            dets.append(Detection(u0, v0, u1, v1, b.score, LABELS[b.cls]))
        return dets
