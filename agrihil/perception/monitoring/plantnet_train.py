"""Training and scoring :class:`~.plantnet.PlantNet` on labelled frames (arrays in memory; the
caller renders and caches them): random crops with colour jitter and flips, Adam with a
cosine schedule, a resumable checkpoint, a progress bar, a seed. Every step draws its crops
from its own generator (seed, step), so a resumed run continues exactly where it stopped."""

from __future__ import annotations

import math
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

import numpy as np
import torch

from agrihil.perception.monitoring.plantnet import (BACKGROUND, DecodeConfig, PlantNet,
                                                    Targets, decode, grow, loss, net_input,
                                                    shrink, targets)


@dataclass
class TrainConfig:
    steps: int = 800
    batch: int = 8
    crop_px: int = 96  # at the network's resolution (half the frame's)
    lr: float = 3e-3
    width: int = 8
    seed: int = 0
    checkpoint_every: int = 50
    max_minutes: float = 25.0


@dataclass
class Sample:
    rgb: np.ndarray  # (H, W, 3) uint8
    targets: Targets


def samples(frames: list[tuple[np.ndarray, np.ndarray, np.ndarray]]) -> list[Sample]:
    """(rgb, labels, instances) at the frame's size → samples at the network's, with targets."""
    out = []
    for rgb, lab, inst in frames:
        small, lab_s, inst_s = shrink(rgb, lab, inst)
        assert lab_s is not None and inst_s is not None
        out.append(Sample(small, targets(lab_s, inst_s)))
    return out


def jitter(rgb: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """Colour jitter (float [0, 1]): brightness, per-channel gain, saturation, gamma — the
    simulated camera's colours may be retuned, so no exact colour may matter."""
    x = rgb.astype(np.float32) / 255.0
    x = x * rng.uniform(0.85, 1.15, 3).astype(np.float32)
    grey = x.mean(axis=2, keepdims=True)
    x = grey + (x - grey) * np.float32(rng.uniform(0.5, 1.4))
    x = np.clip(x * np.float32(rng.uniform(0.6, 1.5)), 0.0, 1.0)
    return x ** np.float32(rng.uniform(0.7, 1.4))


def batch(data: list[Sample], cfg: TrainConfig, rng: np.random.Generator
          ) -> tuple[torch.Tensor, ...]:
    xs, sems, heats, offs, ons = [], [], [], [], []
    for _ in range(cfg.batch):
        s = data[int(rng.integers(len(data)))]
        h, w = s.rgb.shape[:2]
        c = min(cfg.crop_px, h, w) // 8 * 8
        y, x = int(rng.integers(h - c + 1)), int(rng.integers(w - c + 1))
        sl = (slice(y, y + c), slice(x, x + c))
        img = jitter(s.rgb[sl], rng).transpose(2, 0, 1)
        t = s.targets
        sem, heat, off, on = t.semantic[sl], t.heat[sl], t.offset[:, sl[0], sl[1]], t.on_plant[sl]
        if rng.random() < 0.5:  # mirror left-right: the column offset changes sign
            img, sem, heat, on = img[:, :, ::-1], sem[:, ::-1], heat[:, ::-1], on[:, ::-1]
            off = off[:, :, ::-1] * np.array([1, -1], np.float32)[:, None, None]
        xs.append(np.ascontiguousarray(img))
        sems.append(np.ascontiguousarray(sem))
        heats.append(np.ascontiguousarray(heat))
        offs.append(np.ascontiguousarray(off))
        ons.append(np.ascontiguousarray(on))
    return tuple(torch.from_numpy(np.stack(a)) for a in (xs, sems, heats, offs, ons))


def train(data: list[Sample], cfg: TrainConfig, checkpoint: Path,
          progress: Callable[[int, int, float], None] | None = None) -> tuple[PlantNet, dict]:
    """Train (or resume from ``checkpoint``) to ``cfg.steps``; returns the model and a log."""
    torch.manual_seed(cfg.seed)
    model = PlantNet(cfg.width)
    opt = torch.optim.Adam(model.parameters(), lr=cfg.lr)
    sched = torch.optim.lr_scheduler.LambdaLR(
        opt, lambda s: 0.5 * (1 + math.cos(math.pi * min(s, cfg.steps) / cfg.steps)))
    step, losses = 0, []
    if checkpoint.exists():
        ck = torch.load(checkpoint, weights_only=False)
        model.load_state_dict(ck["model"])
        opt.load_state_dict(ck["opt"])
        sched.load_state_dict(ck["sched"])
        step, losses = ck["step"], ck["losses"]
    t0 = time.monotonic()
    model.train()
    stopped_early = False
    while step < cfg.steps:
        if time.monotonic() - t0 > cfg.max_minutes * 60:
            stopped_early = True
            break
        x, sem, heat, off, on = batch(data, cfg, np.random.default_rng([cfg.seed, step]))
        opt.zero_grad()
        value = loss(model(x), sem, heat, off, on)
        value.backward()
        opt.step()
        sched.step()
        step += 1
        losses.append(value.item())
        if progress is not None:
            progress(step, cfg.steps, losses[-1])
        if step % cfg.checkpoint_every == 0 or step == cfg.steps:
            _save(checkpoint, model, opt, sched, step, losses)
    return model, {"steps": step, "losses": losses, "stopped_early": stopped_early}


def _save(path: Path, model: PlantNet, opt: torch.optim.Optimizer, sched: object, step: int,
          losses: list[float]) -> None:
    tmp = path.with_suffix(".tmp")
    torch.save({"model": model.state_dict(), "opt": opt.state_dict(),
                "sched": sched.state_dict(), "step": step, "losses": losses}, tmp)  # type: ignore[attr-defined]
    tmp.replace(path)  # a run killed mid-write keeps the previous checkpoint


@torch.no_grad()
def predict(model: PlantNet, rgb: np.ndarray) -> np.ndarray:
    """(6, H, W) network output for one uint8 RGB image, at the image's size."""
    x, (h, w) = net_input(rgb)
    return grow(model(torch.from_numpy(x))[0, :, :h, :w].numpy(), rgb.shape[:2])


def score(model: PlantNet, frames: list[tuple[np.ndarray, np.ndarray, np.ndarray]]
          ) -> dict[str, float]:
    """Plant-pixel IoU (crop or weed against the rest), crop and weed IoU, and the share of
    true plants (≥ 30 px) whose best predicted instance covers half of them."""
    model.eval()
    inter = np.zeros(3)
    union = np.zeros(3)
    found = total = 0
    for rgb, lab, inst in frames:
        sem, pred = decode(predict(model, rgb), DecodeConfig())
        true = targets(lab, inst).semantic
        for j, (a, b) in enumerate(((sem != BACKGROUND, true != BACKGROUND),
                                    (sem == 1, true == 1), (sem == 2, true == 2))):
            inter[j] += (a & b).sum()
            union[j] += (a | b).sum()
        ids, counts = np.unique(inst[inst > 0], return_counts=True)
        for i in ids[counts >= 30]:
            m = inst == i
            p = pred[m]
            p = p[p > 0]
            total += 1
            if len(p) and np.bincount(p).max() >= 0.5 * m.sum():
                found += 1
    iou = inter / np.maximum(union, 1)
    return {"plant_iou_ratio": round(float(iou[0]), 4), "crop_iou_ratio": round(float(iou[1]), 4),
            "weed_iou_ratio": round(float(iou[2]), 4),
            "instance_recall_ratio": round(found / max(total, 1), 4)}
