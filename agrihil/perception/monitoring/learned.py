"""The learned segmenter behind :class:`~.segmenter.Segmenter`: the shipped
:class:`~.plantnet.PlantNet` (``agrihil/models/plant_seg.pt``, trained by ``agrihil train
plant-seg``), decoded into plant instances with a crop / weed sub-class.

Runtime: OpenCV's DNN module on the network exported to ONNX (in memory, once per input size),
because on this CPU it ran the network 1.5–2× faster than torch on one thread
(``benchmarks/bench_monitoring.py --learned`` measures both); ``runtime="torch"`` keeps torch.
"""

from __future__ import annotations

import io
from pathlib import Path
from typing import Any

import numpy as np

from agrihil.messages import RgbdFrame
from agrihil.perception.monitoring.plantnet import (CLASS_NAMES, WEED, DecodeConfig, PlantNet,
                                                    decode, grow, net_input)
from agrihil.perception.monitoring.segmenter import PLANT, Instance

MODEL = Path(__file__).resolve().parents[2] / "models" / "plant_seg.pt"
RUNTIMES = ("opencv", "torch")


def load_model(path: Path = MODEL) -> PlantNet:
    """The network of a ``train plant-seg`` model file, in float32, ready for inference."""
    import torch

    ck = torch.load(path, map_location="cpu", weights_only=False)
    net = PlantNet(int(ck["width"]))
    net.load_state_dict({k: v.float() if v.is_floating_point() else v
                         for k, v in ck["state"].items()})
    return net.eval()


class LearnedSegmenter:
    """PlantNet + centre-vote decoding (see ``plantnet``); masks under ``min_pixels`` are
    dropped, as the classical segmenter drops them."""

    name = "learned"

    def __init__(self, model: Path = MODEL, runtime: str = "opencv",
                 decode_cfg: DecodeConfig | None = None, min_pixels: int = 30) -> None:
        import torch

        if runtime not in RUNTIMES:
            raise ValueError(f"runtime {runtime!r}: expected one of {', '.join(RUNTIMES)}")
        torch.set_num_threads(1)  # the stack shares two cores with everything else
        self.net = load_model(model)
        self.runtime = runtime
        self.decode_cfg = decode_cfg or DecodeConfig()
        self.min_pixels = min_pixels
        self._cv: dict[tuple[int, ...], Any] = {}

    def forward(self, x: np.ndarray) -> np.ndarray:
        """(1, 3, h8, w8) input → (6, h8, w8) output in the chosen runtime."""
        import torch

        if self.runtime == "torch":
            with torch.no_grad():
                return self.net(torch.from_numpy(x))[0].numpy()
        if x.shape not in self._cv:
            import cv2

            buf = io.BytesIO()
            torch.onnx.export(self.net, (torch.from_numpy(x),), buf, dynamo=False,
                              opset_version=17)
            self._cv[x.shape] = cv2.dnn.readNetFromONNX(np.frombuffer(buf.getvalue(), np.uint8))
        net = self._cv[x.shape]
        net.setInput(x)
        return net.forward()[0]

    def segment(self, frame: RgbdFrame) -> list[Instance]:
        x, (h, w) = net_input(frame.rgb)
        out = grow(self.forward(x)[:, :h, :w], frame.rgb.shape[:2])
        sem, inst = decode(out, self.decode_cfg)
        return instances(sem, inst, self.min_pixels)


def instances(sem: np.ndarray, inst: np.ndarray, min_pixels: int) -> list[Instance]:
    """Instance image + class image → :class:`Instance` list, sub-class by majority."""
    flat, cls = inst.reshape(-1), sem.reshape(-1)
    order = np.argsort(flat, kind="stable")
    ids, starts, counts = np.unique(flat[order], return_index=True, return_counts=True)
    w = inst.shape[1]
    out = []
    for i, s, n in zip(ids, starts, counts):
        if i == 0 or n < min_pixels:
            continue
        pix = np.sort(order[s:s + n]).astype(np.int64)
        weed = np.count_nonzero(cls[pix] == WEED) * 2 > n
        out.append(Instance(pix, w, PLANT, CLASS_NAMES[WEED] if weed else "crop"))
    return out
