"""The learned segmenter behind :class:`~.segmenter.Segmenter`: the shipped
:class:`~.plantnet.PlantNet` (``agrihil/models/plant_seg.pt``, trained by ``agrihil train
plant-seg``), decoded into plant instances with a crop / weed sub-class.

Runs in torch on one thread: on this CPU the exported ONNX graph in ONNX Runtime was not
faster (``benchmarks/bench_monitoring.py`` measures both), so torch saves a dependency.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from agrihil.messages import RgbdFrame
from agrihil.perception.monitoring.plantnet import CLASS_NAMES, WEED, DecodeConfig, PlantNet, decode
from agrihil.perception.monitoring.segmenter import PLANT, Instance

MODEL = Path(__file__).resolve().parents[2] / "models" / "plant_seg.pt"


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

    def __init__(self, model: Path = MODEL, decode_cfg: DecodeConfig | None = None,
                 min_pixels: int = 30) -> None:
        import torch

        torch.set_num_threads(1)  # the stack shares two cores with everything else
        self.net = load_model(model)
        self.decode_cfg = decode_cfg or DecodeConfig()
        self.min_pixels = min_pixels

    def segment(self, frame: RgbdFrame) -> list[Instance]:
        from agrihil.perception.monitoring.plantnet_train import predict

        sem, inst = decode(predict(self.net, frame.rgb), self.decode_cfg)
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
