"""The project's own ``learned`` leader detector: a small anchor-free centre/size network
(CenterNet-style: a class heat map, box size and centre offset per output cell) in plain torch,
and its decoding.

Seed 004 uses a pruned YOLOv4; on this 2-core CPU that is far from 30 fps, so the network
here is a few strided conv blocks with one upsampling merge (stride 8 output), input
``INPUT_W × INPUT_H`` = 256 × 160 (640 × 400 frames scaled by 0.4, same aspect). Outputs per
cell of the 32 × 20 grid, for each class (0 cab window, 1 tractor): heat-map logit, log box
width and height in cells, centre offset within the cell. Decoding keeps local maxima of the
heat map (3 × 3 max-pool, as CenterNet does instead of NMS).

Every conv is followed by BatchNorm, so seed 004 §2.2.3's channel pruning by BN γ applies.

Geometry: decoding puts output cell (x, y) at input pixels ((x + ½)·8, (y + ½)·8) (pixel-edge
coordinates, as the labels are), so every layer keeps its output centred on its input cell: the
strided convs have an even 4 × 4 kernel with padding 1 (a 3 × 3 kernel, padding 1, stride 2
centres output i on input pixel 2i, half a pixel left of the 2 × 2 cell it stands for), and the
stride-16 branch comes back by bilinear resizing with half-pixel centres (nearest-neighbour
repeats cell m at 2m and 2m + 1, i.e. a cell to the left for odd columns). The first network
(``GEOMETRY`` 1) had both: its cells looked 6–8 input pixels left of where they were decoded,
and its window boxes sat 4–5.5 px left of the truth at 640 px.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch
from torch import nn
from torch.nn import functional as F

INPUT_W, INPUT_H = 256, 160
STRIDE = 8
CLASSES = ("cab_window", "tractor")
# channels of the blocks: stem s2, s2, s1, s2, s1, s2 (deep), s1 (deep)
WIDTHS = (8, 16, 16, 32, 32, 64, 64)
GEOMETRY = 2  # checkpoints of another geometry are refused by ``load``


def conv_bn(cin: int, cout: int, stride: int = 1) -> nn.Sequential:
    k = 4 if stride == 2 else 3  # centred on its input cell either way (module docstring)
    return nn.Sequential(nn.Conv2d(cin, cout, k, stride, 1, bias=False), nn.BatchNorm2d(cout),
                         nn.ReLU(inplace=True))


class WindowNet(nn.Module):
    """(N, 3, H, W) RGB in 0..1 → (N, 5·C, H/8, W/8): C heat logits, 2C log sizes, 2C offsets."""

    def __init__(self, widths: tuple[int, ...] = WIDTHS, classes: int = len(CLASSES)) -> None:
        super().__init__()
        w = widths
        self.widths = tuple(widths)
        self.classes = classes
        self.s8 = nn.Sequential(conv_bn(3, w[0], 2), conv_bn(w[0], w[1], 2), conv_bn(w[1], w[2]),
                                conv_bn(w[2], w[3], 2), conv_bn(w[3], w[4]))
        self.s16 = nn.Sequential(conv_bn(w[4], w[5], 2), conv_bn(w[5], w[6]))
        self.lateral = nn.Sequential(nn.Conv2d(w[6], w[4], 1, bias=False), nn.BatchNorm2d(w[4]))
        self.neck = conv_bn(w[4], w[4])
        self.head = nn.Conv2d(w[4], 5 * classes, 1)
        nn.init.constant_(self.head.bias[:classes], -4.0)  # CenterNet: start with a rare object

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        a = self.s8(x)
        b = self.s16(a)
        a = a + F.interpolate(self.lateral(b), size=a.shape[-2:], mode="bilinear",
                              align_corners=False)
        return self.head(self.neck(a))


@dataclass(frozen=True, slots=True)
class Box:
    cls: int
    u0: float
    v0: float
    u1: float
    v1: float
    score: float


def decode(out: np.ndarray, classes: int, threshold: float, scale_u: float = 1.0,
           scale_v: float = 1.0, top_k: int = 5) -> list[Box]:
    """Boxes of one output map (5·C, h, w) in input pixels × (scale_u, scale_v), best first:
    per class the local maxima of the heat map above ``threshold`` (at most ``top_k``)."""
    C = classes
    heat = 1.0 / (1.0 + np.exp(-out[:C].astype(np.float64)))
    h, w = heat.shape[-2:]
    pad = np.pad(heat, ((0, 0), (1, 1), (1, 1)), constant_values=-1.0)
    win = np.lib.stride_tricks.sliding_window_view(pad, (3, 3), axis=(1, 2))
    peak = (heat >= win.max(axis=(-1, -2))) & (heat >= threshold)
    boxes: list[Box] = []
    for c in range(C):
        ys, xs = np.nonzero(peak[c])
        order = np.argsort(-heat[c, ys, xs])[:top_k]
        for y, x in zip(ys[order], xs[order]):
            bw = np.exp(out[C + 2 * c, y, x]) * STRIDE
            bh = np.exp(out[C + 2 * c + 1, y, x]) * STRIDE
            cx = (x + 0.5 + out[3 * C + 2 * c, y, x]) * STRIDE
            cy = (y + 0.5 + out[3 * C + 2 * c + 1, y, x]) * STRIDE
            boxes.append(Box(c, float((cx - bw / 2) * scale_u), float((cy - bh / 2) * scale_v),
                             float((cx + bw / 2) * scale_u), float((cy + bh / 2) * scale_v),
                             float(heat[c, y, x])))
    return sorted(boxes, key=lambda b: -b.score)


def mirror_average(out: np.ndarray, mirrored: np.ndarray, classes: int) -> np.ndarray:
    """The mean of an output map and the map of the horizontally mirrored input, the latter
    flipped back: heat, sizes and vertical offsets mirror, horizontal offsets change sign. A
    left/right bias the trained network carries in its own frame (it shows with the same sign
    on mirrored frames) cancels. Exact only because cell x mirrors onto cell w − 1 − x, which
    holds for this geometry (module docstring)."""
    back = mirrored[:, :, ::-1].copy()
    back[3 * classes::2] *= -1.0  # the horizontal offset of every class
    return (out + back) / 2


def to_input(rgb: np.ndarray) -> np.ndarray:
    """(1, 3, INPUT_H, INPUT_W) float32 in 0..1 of an RGB frame of any size."""
    import cv2

    img = cv2.resize(rgb, (INPUT_W, INPUT_H), interpolation=cv2.INTER_AREA)
    return np.ascontiguousarray(img.transpose(2, 0, 1)[None], np.float32) / 255.0


def save(net: WindowNet, path: str, meta: dict) -> None:
    """A shipped checkpoint: fp16 weights, the block widths (pruned nets differ) and meta."""
    state = {k: (v.half() if v.is_floating_point() else v) for k, v in net.state_dict().items()}
    torch.save({"widths": net.widths, "classes": net.classes, "geometry": GEOMETRY,
                "state": state, "meta": meta}, path)


def load(path: str) -> tuple[WindowNet, dict]:
    ck = torch.load(path, map_location="cpu", weights_only=True)
    if ck.get("geometry", 1) != GEOMETRY:
        raise ValueError(f"leader model {path}: built for window_net geometry {ck.get('geometry', 1)}"
                         f" (off-centre cells), this one is {GEOMETRY}: retrain it with "
                         "agrihil train leader-detector")
    net = WindowNet(tuple(ck["widths"]), int(ck["classes"]))
    net.load_state_dict({k: v.float() if v.is_floating_point() else v for k, v in ck["state"].items()})
    return net.eval(), dict(ck.get("meta", {}))
