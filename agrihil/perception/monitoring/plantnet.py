"""The learned plant segmenter's network, its training targets, loss and decoding.

A small U-Net in plain torch (torchvision is not installed, see train_skeleton) with three
heads at full resolution, in the bottom-up style of Panoptic-DeepLab (Cheng et al. 2020):

- **semantic**: background (soil, mulch, water, sky, leader) / crop / weed;
- **centre heat map**: a Gaussian of ``CENTRE_SIGMA_PX`` at each plant's image centre of mass;
- **centre offset**: per plant pixel, the (dv, du) to its plant's centre, in units of
  ``OFFSET_SCALE`` px.

Decoding: centres are the heat map's local maxima above ``centre_threshold``; every plant
pixel votes for pixel + offset and joins the nearest centre, so touching plants whose leaves
cross split where their pixels point, not where the colour breaks. Fruit is not a class: the
simulator renders none, so there is nothing to learn it from.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

BACKGROUND, CROP, WEED = 0, 1, 2
CLASS_NAMES = ("background", "crop", "weed")
CENTRE_SIGMA_PX = 2.5  # at the network's resolution
OFFSET_SCALE = 16.0
INPUT_SCALE = 0.5  # the network sees frames at half size: 8× less work, 2 CPU cores shared
SIM_CROP, SIM_WEED = 3, 4  # sim.segmentation label values (perception may not import sim)


def _block(cin: int, cout: int, stride: int = 1) -> nn.Sequential:
    return nn.Sequential(
        nn.Conv2d(cin, cout, 3, stride, 1, bias=False), nn.BatchNorm2d(cout), nn.ReLU(True),
        nn.Conv2d(cout, cout, 3, 1, 1, bias=False), nn.BatchNorm2d(cout), nn.ReLU(True))


class PlantNet(nn.Module):
    """U-Net, 4 scales (1, ½, ¼, ⅛ of its input), ``width`` channels at the first."""

    def __init__(self, width: int = 8) -> None:
        super().__init__()
        w = [width, 2 * width, 4 * width, 6 * width]
        self.width = width
        self.enc = nn.ModuleList([_block(3, w[0]), _block(w[0], w[1], 2), _block(w[1], w[2], 2),
                                  _block(w[2], w[3], 2)])
        self.dec = nn.ModuleList([_block(w[3] + w[2], w[2]), _block(w[2] + w[1], w[1]),
                                  _block(w[1] + w[0], w[0])])
        self.head = nn.Conv2d(w[0], len(CLASS_NAMES) + 1 + 2, 1)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """(B, 3, H, W) RGB in [0, 1], H and W multiples of 8 → (B, 6, H, W): 3 class logits,
        centre heat logit, 2 offsets."""
        skips = []
        for i, enc in enumerate(self.enc):
            x = enc(x)
            if i < len(self.enc) - 1:
                skips.append(x)
        for dec, skip in zip(self.dec, reversed(skips)):
            x = F.interpolate(x, size=skip.shape[-2:], mode="bilinear", align_corners=False)
            x = dec(torch.cat([x, skip], 1))
        return self.head(x)


@dataclass
class Targets:
    semantic: np.ndarray  # (H, W) int64 class
    heat: np.ndarray  # (H, W) float32 in [0, 1]
    offset: np.ndarray  # (2, H, W) float32, (dv, du) / OFFSET_SCALE
    on_plant: np.ndarray  # (H, W) bool: pixels whose offset is learned


def targets(labels: np.ndarray, instances: np.ndarray) -> Targets:
    """Training targets from the simulator's truth (labels mono8, instances int32)."""
    from scipy import ndimage

    sem = np.zeros(labels.shape, np.int64)
    sem[labels == SIM_CROP] = CROP
    sem[labels == SIM_WEED] = WEED
    h, w = labels.shape
    heat = np.zeros((h, w), np.float32)
    offset = np.zeros((2, h, w), np.float32)
    on = instances > 0
    ids = np.unique(instances[on])
    if len(ids):
        cy, cx = (np.asarray(c) for c in zip(*ndimage.center_of_mass(on, instances, ids)))
        lut_y = np.zeros(int(ids.max()) + 1, np.float32)
        lut_x = np.zeros_like(lut_y)
        lut_y[ids], lut_x[ids] = cy, cx
        vv, uu = np.nonzero(on)
        iid = instances[vv, uu]
        offset[0, vv, uu] = (lut_y[iid] - vv) / OFFSET_SCALE
        offset[1, vv, uu] = (lut_x[iid] - uu) / OFFSET_SCALE
        r = int(3 * CENTRE_SIGMA_PX)
        for y, x in zip(cy, cx):
            y0, y1 = max(int(y) - r, 0), min(int(y) + r + 1, h)
            x0, x1 = max(int(x) - r, 0), min(int(x) + r + 1, w)
            if y0 >= y1 or x0 >= x1:
                continue
            gy, gx = np.mgrid[y0:y1, x0:x1]
            g = np.exp(-((gy - y) ** 2 + (gx - x) ** 2) / (2 * CENTRE_SIGMA_PX ** 2))
            heat[y0:y1, x0:x1] = np.maximum(heat[y0:y1, x0:x1], g)
    return Targets(sem, heat, offset, on)


def loss(out: torch.Tensor, sem: torch.Tensor, heat: torch.Tensor, offset: torch.Tensor,
         on_plant: torch.Tensor) -> torch.Tensor:
    """Cross-entropy (classes weighted against the soil's majority) + heat-map MSE (centres
    weighted up, as Panoptic-DeepLab) + offset L1 on plant pixels."""
    weight = torch.tensor([1.0, 3.0, 3.0], device=out.device)
    l_sem = F.cross_entropy(out[:, :3], sem, weight=weight)
    h = torch.sigmoid(out[:, 3])
    l_heat = ((h - heat) ** 2 * (1 + 20 * heat)).mean()
    m = on_plant.unsqueeze(1).float()
    l_off = (torch.abs(out[:, 4:6] - offset) * m).sum() / m.sum().clamp(min=1.0)
    return l_sem + 10 * l_heat + l_off


def shrink(rgb: np.ndarray, labels: np.ndarray | None = None,
           instances: np.ndarray | None = None, scale: float = INPUT_SCALE
           ) -> tuple[np.ndarray, np.ndarray | None, np.ndarray | None]:
    """A frame (and its truth) at the network's input size: colours by area, truth nearest."""
    import cv2

    h, w = rgb.shape[:2]
    size = (max(8, int(round(w * scale))), max(8, int(round(h * scale))))
    small = cv2.resize(rgb, size, interpolation=cv2.INTER_AREA)
    lab = None if labels is None else cv2.resize(labels, size, interpolation=cv2.INTER_NEAREST)
    inst = None if instances is None else cv2.resize(instances, size,
                                                     interpolation=cv2.INTER_NEAREST)
    return small, lab, inst


def grow(out: np.ndarray, shape: tuple[int, int]) -> np.ndarray:
    """(6, h, w) network output → (6, H, W) at the frame's size (offsets in the frame's px)."""
    import cv2

    h, w = shape
    up = np.stack([cv2.resize(c, (w, h), interpolation=cv2.INTER_LINEAR) for c in out])
    up[4] *= h / out.shape[1]
    up[5] *= w / out.shape[2]
    return up


def net_input(rgb: np.ndarray) -> tuple[np.ndarray, tuple[int, int]]:
    """A uint8 RGB frame → the network's (1, 3, h8, w8) float32 input (shrunk, edge-padded to
    a multiple of 8) and the (h, w) of the shrunk frame inside it."""
    small = shrink(rgb)[0]
    h, w = small.shape[:2]
    x = np.pad(small, ((0, (-h) % 8), (0, (-w) % 8), (0, 0)), mode="edge")
    return np.ascontiguousarray(x.transpose(2, 0, 1)[None], np.float32) / 255.0, (h, w)


@dataclass
class DecodeConfig:
    centre_threshold: float = 0.5  # 0.3 split strawberry plants (1.7 masks per plant)
    nms_px: int = 15  # centres closer than this are one (full-frame px)
    max_vote_px: float = 48.0  # a pixel voting farther from every centre makes its own group
    # (centres and votes in the frame's px; the heat map is grown to it before decoding)


def decode(out: np.ndarray, cfg: DecodeConfig) -> tuple[np.ndarray, np.ndarray]:
    """(6, H, W) network output → (class image (H, W) uint8, instance image (H, W) int32, 0 =
    none)."""
    import cv2

    sem = out[:3].argmax(0).astype(np.uint8)
    heat = 1.0 / (1.0 + np.exp(-out[3]))
    k = np.ones((cfg.nms_px, cfg.nms_px), np.uint8)
    peaks = (heat >= cv2.dilate(heat, k)) & (heat > cfg.centre_threshold)
    cy, cx = np.nonzero(peaks)
    inst = np.zeros(sem.shape, np.int32)
    vv, uu = np.nonzero(sem != BACKGROUND)
    if len(vv) == 0:
        return sem, inst
    if len(cy) == 0:
        n, comp = cv2.connectedComponents((sem != BACKGROUND).astype(np.uint8), connectivity=8)
        return sem, comp.astype(np.int32)
    ty = vv + out[4, vv, uu] * OFFSET_SCALE
    tx = uu + out[5, vv, uu] * OFFSET_SCALE
    from scipy.spatial import cKDTree

    dist, idx = cKDTree(np.c_[cy, cx]).query(np.c_[ty, tx])
    inst[vv, uu] = np.where(dist <= cfg.max_vote_px, idx + 1, 0)
    stray = (sem != BACKGROUND) & (inst == 0)
    if stray.any():  # pixels pointing nowhere: their own connected groups
        n, comp = cv2.connectedComponents(stray.astype(np.uint8), connectivity=8)
        inst[stray] = comp[stray] + len(cy)
    return sem, inst
