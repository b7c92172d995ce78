"""The ``learned`` leader detector on a user's own YOLO network (ONNX), run by OpenCV's DNN
module (``cv2.dnn``), so a team holding a trained YOLO of the leader's cab (seed 004's
network, exported to ONNX) drops it in with no new runtime.

Pre-processing as Ultralytics' exporters expect: letterbox to a square ``input_size`` (grey
114 padding), RGB, 0..1, NCHW. Output layouts, told apart by shape (or named in ``layout``):

- YOLOv5: (1, N, 5 + classes) rows of cx, cy, w, h, objectness, class scores; score =
  objectness × class score;
- YOLOv8 (and v11): (1, 4 + classes, N), columns of cx, cy, w, h, class scores.

Boxes are in input pixels; they are un-letterboxed into the frame's pixels, thresholded on
``score_threshold`` and merged with OpenCV's NMS (``cv2.dnn.NMSBoxes``, ``nms_iou``). Class
``window_class`` becomes a ``cab_window`` detection, ``tractor_class`` (if set) a ``tractor``.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from agrihil.messages import RgbdFrame
from agrihil.perception.leader.detector import CAB_WINDOW, TRACTOR, Detection

LAYOUTS = ("auto", "v5", "v8")


@dataclass
class YoloConfig:
    input_size: int = 640
    layout: str = "auto"
    window_class: int = 0
    tractor_class: int | None = None
    score_threshold: float = 0.25
    nms_iou: float = 0.45


def letterbox(rgb: np.ndarray, size: int) -> tuple[np.ndarray, float, tuple[int, int]]:
    """(size × size image, scale, (pad_x, pad_y)): the image scaled to fit, centred."""
    h, w = rgb.shape[:2]
    s = min(size / w, size / h)
    nw, nh = int(round(w * s)), int(round(h * s))
    px, py = (size - nw) // 2, (size - nh) // 2
    out = np.full((size, size, 3), 114, np.uint8)
    out[py:py + nh, px:px + nw] = cv2.resize(rgb, (nw, nh), interpolation=cv2.INTER_LINEAR)
    return out, s, (px, py)


def decode(out: np.ndarray, layout: str = "auto") -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(boxes cx, cy, w, h (N, 4), scores (N,), classes (N,)) of one YOLO output tensor."""
    a = np.asarray(out, np.float32)
    a = a.reshape(a.shape[-2], a.shape[-1]) if a.ndim == 3 else a
    if layout == "auto":
        layout = "v8" if a.shape[0] < a.shape[1] else "v5"
    if layout == "v8":
        a = a.T
        cls = a[:, 4:]
        scores = cls.max(axis=1) if cls.shape[1] else np.zeros(len(a), np.float32)
    elif layout == "v5":
        cls = a[:, 5:]
        scores = a[:, 4] * (cls.max(axis=1) if cls.shape[1] else 1.0)
    else:
        raise ValueError(f"YOLO layout {layout!r}: expected one of {', '.join(LAYOUTS)}")
    classes = cls.argmax(axis=1) if cls.shape[1] else np.zeros(len(a), np.int64)
    return a[:, :4], scores, classes


class YoloOnnxDetector:
    name = "learned"

    def __init__(self, model: str | Path, config: YoloConfig | None = None) -> None:
        self.cfg = config or YoloConfig()
        if self.cfg.layout not in LAYOUTS:
            raise ValueError(f"YOLO layout {self.cfg.layout!r}: expected one of {', '.join(LAYOUTS)}")
        path = Path(model)
        if not path.is_file():
            raise ValueError(f"leader model {path}: no such file")
        try:
            self.net = cv2.dnn.readNetFromONNX(str(path))
        except cv2.error as exc:
            raise ValueError(f"leader model {path}: OpenCV cannot load it as ONNX "
                             f"({str(exc).strip().splitlines()[-1]})") from exc

    def detect(self, frame: RgbdFrame) -> list[Detection]:
        c = self.cfg
        img, s, (px, py) = letterbox(frame.rgb, c.input_size)
        blob = cv2.dnn.blobFromImage(img, 1 / 255.0, swapRB=False)  # frames are RGB already
        self.net.setInput(blob)
        boxes, scores, classes = decode(self.net.forward(), c.layout)
        wanted = {c.window_class: CAB_WINDOW}
        if c.tractor_class is not None:
            wanted[c.tractor_class] = TRACTOR
        keep = (scores >= c.score_threshold) & np.isin(classes, list(wanted))
        boxes, scores, classes = boxes[keep], scores[keep], classes[keep]
        out: list[Detection] = []
        for cls, label in wanted.items():
            sel = np.flatnonzero(classes == cls)
            if not len(sel):
                continue
            b = boxes[sel]
            xywh = np.column_stack([b[:, 0] - b[:, 2] / 2, b[:, 1] - b[:, 3] / 2, b[:, 2], b[:, 3]])
            idx = np.asarray(cv2.dnn.NMSBoxes(xywh.tolist(), scores[sel].tolist(),
                                              c.score_threshold, c.nms_iou)).reshape(-1)
            for i in idx:
                x, y, w, h = xywh[i]
                out.append(Detection(float((x - px) / s), float((y - py) / s),
                                     float((x + w - px) / s), float((y + h - py) / s),
                                     float(scores[sel][i]), label))
        return sorted(out, key=lambda d: -d.score)
