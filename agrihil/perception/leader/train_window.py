"""Training of the leader window network (``window_net``) on YOLO-txt image folders: seeded,
resumable (a checkpoint after every epoch), on one CPU thread, with a progress callback.

Data: folders holding ``images/*.png|jpg`` and ``labels/*.txt`` (YOLO: class cx cy w h,
normalised; 0 cab window, 1 tractor), resized to the network's input. Augmentation (seed 004
trains on field photos; the simulated camera's colours may change, so nothing may hang on
them): scale and shift, horizontal flip, an occluder patch over part of a box (partial
occlusion), and per-batch saturation, per-channel gain, brightness, contrast and noise. Every 10th frame
is held out for validation (AP at IoU 0.5 per class).

Loss (CenterNet): penalty-reduced focal loss on a Gaussian heat map per class, L1 on log box
size (in cells) and on the centre offset at each box's centre cell.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np
import torch
from torch.nn import functional as F

from agrihil.perception.leader.detector import box_iou
from agrihil.perception.leader.window_net import (INPUT_H, INPUT_W, STRIDE, WindowNet, decode,
                                                  save)

IMAGE_EXT = (".png", ".jpg", ".jpeg")


@dataclass
class TrainConfig:
    epochs: int = 30
    batch: int = 16
    lr: float = 2e-3
    seed: int = 0
    l1_gamma: float = 0.0  # seed 004 §2.2.3: L1 sparsity on BN γ (0: plain training)


@dataclass
class Sample:
    rgb: np.ndarray  # INPUT_H × INPUT_W × 3 uint8
    boxes: np.ndarray  # (n, 5): class, u0, v0, u1, v1 in input pixels


@dataclass
class History:
    epoch: int = 0
    losses: list[float] = field(default_factory=list)


def read_folder(root: Path) -> list[Sample]:
    """Every labelled image of a YOLO folder (images/ + labels/, or both side by side)."""
    imgs = sorted(p for p in (root / "images" if (root / "images").is_dir() else root).iterdir()
                  if p.suffix.lower() in IMAGE_EXT)
    out = []
    for p in imgs:
        lab = (root / "labels" / f"{p.stem}.txt") if (root / "labels").is_dir() else p.with_suffix(".txt")
        bgr = cv2.imread(str(p), cv2.IMREAD_COLOR)
        if bgr is None or not lab.exists():
            continue
        rgb = cv2.resize(bgr[:, :, ::-1], (INPUT_W, INPUT_H), interpolation=cv2.INTER_AREA)
        rows = [ln.split() for ln in lab.read_text().splitlines() if ln.strip()]
        b = np.array([[float(v) for v in r[:5]] for r in rows], np.float32).reshape(-1, 5)
        boxes = np.column_stack([b[:, 0], (b[:, 1] - b[:, 3] / 2) * INPUT_W,
                                 (b[:, 2] - b[:, 4] / 2) * INPUT_H, (b[:, 1] + b[:, 3] / 2) * INPUT_W,
                                 (b[:, 2] + b[:, 4] / 2) * INPUT_H]).astype(np.float32)
        out.append(Sample(np.ascontiguousarray(rgb), boxes))
    return out


def augment(s: Sample, rng: np.random.Generator) -> Sample:
    """Geometry and occlusion of one sample (colour is jittered per batch: ``colour_jitter``)."""
    img, boxes = s.rgb, s.boxes.copy()
    # scale about the centre and shift (a nearer/farther, off-centre leader)
    k = rng.uniform(0.8, 1.25)
    tx, ty = rng.uniform(-0.15, 0.15) * INPUT_W, rng.uniform(-0.15, 0.15) * INPUT_H
    M = np.array([[k, 0, (1 - k) * INPUT_W / 2 + tx], [0, k, (1 - k) * INPUT_H / 2 + ty]], np.float32)
    img = cv2.warpAffine(img, M, (INPUT_W, INPUT_H), borderMode=cv2.BORDER_REFLECT)
    boxes[:, 1:] = boxes[:, 1:] * k + np.array([M[0, 2], M[1, 2]] * 2, np.float32)
    boxes[:, [1, 3]] = boxes[:, [1, 3]].clip(0, INPUT_W)
    boxes[:, [2, 4]] = boxes[:, [2, 4]].clip(0, INPUT_H)
    if rng.random() < 0.5:
        img = np.ascontiguousarray(img[:, ::-1])
        boxes[:, [1, 3]] = INPUT_W - boxes[:, [3, 1]]
    if len(boxes) and rng.random() < 0.3:  # an occluder over part of one box
        _, u0, v0, u1, v1 = boxes[rng.integers(len(boxes))]
        w, h = (u1 - u0) * rng.uniform(0.2, 0.5), (v1 - v0) * rng.uniform(0.3, 1.0)
        x = rng.uniform(u0 - w / 2, u1 - w / 2)
        y = rng.uniform(v0, v1 - h / 2)
        img[int(max(y, 0)):int(y + h), int(max(x, 0)):int(x + w)] = rng.integers(0, 256, 3)
    keep = ((boxes[:, 3] - boxes[:, 1]) >= 2) & ((boxes[:, 4] - boxes[:, 2]) >= 2)
    return Sample(img, boxes[keep])


def colour_jitter(x: torch.Tensor, rng: np.random.Generator) -> torch.Tensor:
    """Per image of a (N, 3, H, W) 0..1 batch: saturation, per-channel gain, brightness,
    contrast and sensor noise."""
    n = x.shape[0]

    def r(lo: float, hi: float, *shape: int) -> torch.Tensor:
        return torch.from_numpy(rng.uniform(lo, hi, (n, *shape, 1, 1)).astype(np.float32))

    g = x.mean(dim=1, keepdim=True)
    x = g + (x - g) * r(0.5, 1.5, 1)
    x = x * r(0.75, 1.3, 3) * r(0.6, 1.4, 1)
    m = x.mean(dim=(1, 2, 3), keepdim=True)
    x = m + (x - m) * r(0.7, 1.3, 1)
    noise = torch.from_numpy(rng.standard_normal(x.shape, np.float32))
    return (x + noise * r(0.0, 0.025, 1)).clamp(0, 1)


def targets(boxes: np.ndarray, classes: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(heat (C, h, w), regression (4C, h, w): log w, log h, offsets, mask (C, h, w))."""
    h, w = INPUT_H // STRIDE, INPUT_W // STRIDE
    heat = np.zeros((classes, h, w), np.float32)
    reg = np.zeros((4 * classes, h, w), np.float32)
    mask = np.zeros((classes, h, w), np.float32)
    ys, xs = np.mgrid[0:h, 0:w].astype(np.float32)
    for c, u0, v0, u1, v1 in boxes:
        c = int(c)
        if c >= classes:
            continue
        cx, cy = (u0 + u1) / 2 / STRIDE, (v0 + v1) / 2 / STRIDE
        bw, bh = (u1 - u0) / STRIDE, (v1 - v0) / STRIDE
        ix, iy = min(int(cx), w - 1), min(int(cy), h - 1)
        sigma = max(0.5, 0.15 * float(np.sqrt(bw * bh)))
        g = np.exp(-((xs - ix) ** 2 + (ys - iy) ** 2) / (2 * sigma**2))
        heat[c] = np.maximum(heat[c], g)
        heat[c, iy, ix] = 1.0
        reg[2 * c:2 * c + 2, iy, ix] = np.log(max(bw, 1e-3)), np.log(max(bh, 1e-3))
        reg[2 * classes + 2 * c:2 * classes + 2 * c + 2, iy, ix] = cx - ix - 0.5, cy - iy - 0.5
        mask[c, iy, ix] = 1.0
    return heat, reg, mask


def loss_of(out: torch.Tensor, heat: torch.Tensor, reg: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
    C = heat.shape[1]
    p = torch.sigmoid(out[:, :C]).clamp(1e-4, 1 - 1e-4)
    pos = heat.eq(1).float()
    focal = -(pos * (1 - p) ** 2 * torch.log(p)
              + (1 - pos) * (1 - heat) ** 4 * p**2 * torch.log(1 - p)).sum()
    n = pos.sum().clamp(min=1.0)
    m = mask.repeat_interleave(2, dim=1)
    m = torch.cat([m, m], dim=1)
    l1 = (F.l1_loss(out[:, C:], reg, reduction="none") * m).sum()
    return (focal + l1) / n


def bn_l1(net: WindowNet) -> torch.Tensor:
    """Σ|γ| over every BatchNorm (seed 004 §2.2.3, eq. 1's sparsity term)."""
    return sum((m.weight.abs().sum() for m in net.modules() if isinstance(m, torch.nn.BatchNorm2d)),
               torch.zeros(()))


def batch_tensors(samples: list[Sample], classes: int) -> tuple[torch.Tensor, ...]:
    x = torch.from_numpy(np.stack([s.rgb for s in samples]).transpose(0, 3, 1, 2).copy()).float() / 255
    t = [targets(s.boxes, classes) for s in samples]
    return x, *(torch.from_numpy(np.stack([ti[k] for ti in t])) for k in range(3))


def average_precision(net: WindowNet, samples: list[Sample], cls: int, iou_min: float = 0.5) -> float:
    """VOC-style AP (all-point interpolation) of one class at IoU ``iou_min``."""
    net.eval()
    scored: list[tuple[float, bool]] = []
    n_true = 0
    with torch.no_grad():
        for s in samples:
            x = torch.from_numpy(s.rgb.transpose(2, 0, 1)[None].copy()).float() / 255
            dets = [b for b in decode(net(x)[0].numpy(), net.classes, 0.05) if b.cls == cls]
            truth = [t[1:] for t in s.boxes if int(t[0]) == cls]
            n_true += len(truth)
            used = [False] * len(truth)
            for d in dets:
                best, j = 0.0, -1
                for k, t in enumerate(truth):
                    v = box_iou((d.u0, d.v0, d.u1, d.v1), tuple(t))
                    if v > best and not used[k]:
                        best, j = v, k
                hit = best >= iou_min
                if hit:
                    used[j] = True
                scored.append((d.score, hit))
    if n_true == 0:
        return float("nan")
    scored.sort(key=lambda s: -s[0])
    tp = np.cumsum([h for _, h in scored])
    prec = tp / np.arange(1, len(scored) + 1)
    rec = tp / n_true
    mprec = np.concatenate([[0.0], prec, [0.0]])
    mrec = np.concatenate([[0.0], rec, [rec[-1] if len(rec) else 0.0]])
    for i in range(len(mprec) - 2, -1, -1):
        mprec[i] = max(mprec[i], mprec[i + 1])
    return float(np.sum((mrec[1:] - mrec[:-1]) * mprec[1:]))


def split(samples: list[Sample]) -> tuple[list[Sample], list[Sample]]:
    return [s for i, s in enumerate(samples) if i % 10], [s for i, s in enumerate(samples) if i % 10 == 0]


def train(net: WindowNet, data: list[Sample], cfg: TrainConfig, checkpoint: Path,
          on_step: Callable[[int, int, float], None] = lambda e, s, loss: None,
          teacher: WindowNet | None = None, stop_after: int | None = None) -> History:
    """Train ``net`` in place for ``cfg.epochs`` (resuming ``checkpoint`` if it exists),
    checkpointing after each epoch; ``stop_after``: return after that epoch (a run cut short,
    resumed by the next call). ``teacher``: distillation fine-tuning (seed 004 §2.2.5),
    the student also matching the teacher's heat map."""
    torch.manual_seed(cfg.seed)
    opt = torch.optim.AdamW(net.parameters(), lr=cfg.lr, weight_decay=1e-4)
    steps = max(1, len(data) // cfg.batch)
    sched = torch.optim.lr_scheduler.OneCycleLR(opt, cfg.lr, total_steps=cfg.epochs * steps)
    hist = History()
    if checkpoint.exists():
        ck = torch.load(checkpoint, map_location="cpu", weights_only=False)
        net.load_state_dict(ck["net"])
        opt.load_state_dict(ck["opt"])
        sched.load_state_dict(ck["sched"])
        hist = ck["history"]
    for epoch in range(hist.epoch, min(cfg.epochs, stop_after or cfg.epochs)):
        rng = np.random.default_rng([cfg.seed, epoch])
        order = rng.permutation(len(data))
        net.train()
        total = 0.0
        for s in range(steps):
            batch = [augment(data[i], rng) for i in order[s * cfg.batch:(s + 1) * cfg.batch]]
            x, heat, reg, mask = batch_tensors(batch, net.classes)
            x = colour_jitter(x, rng)
            out = net(x)
            loss = loss_of(out, heat, reg, mask)
            if teacher is not None:
                with torch.no_grad():
                    soft = torch.sigmoid(teacher(x)[:, :net.classes])
                loss = loss + F.binary_cross_entropy_with_logits(out[:, :net.classes], soft) * 10
            if cfg.l1_gamma > 0:
                loss = loss + cfg.l1_gamma * bn_l1(net)
            opt.zero_grad()
            loss.backward()
            opt.step()
            sched.step()
            total += loss.item()
            on_step(epoch, s, total / (s + 1))
        hist.epoch = epoch + 1
        hist.losses.append(total / steps)
        torch.save({"net": net.state_dict(), "opt": opt.state_dict(), "sched": sched.state_dict(),
                    "history": hist}, checkpoint)
    return hist

