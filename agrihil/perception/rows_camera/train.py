"""Training the ``deeplab`` row segmenter on this CPU: data in memory, augmentation, the
loop with resumable checkpoints, held-out scores, the shipped checkpoint and its model card.

Deviations from seed 000 §3.1 (300 epochs of SGD at lr 0.007, batch 4, a classification-
pretrained backbone), because this runs on two shared CPU cores in minutes: Adam with a
cosine schedule, from scratch, a few dozen epochs, a small input and width multiplier.
Augmentation: horizontal flip, a random crop-and-resize (``crop_min``–100 % of each side; a
small crop is a zoom, i.e. larger leaves and wider rows, as near the camera in CRDLD's
sugar beet), colour jitter (brightness, contrast, saturation, hue) — the simulated camera's
colours are not fixed, and the model must not rely on them. ``oversample`` repeats a
dataset's images within each epoch (CRDLD has 77 training images against CRBD's 141).
"""

from __future__ import annotations

import random
import time
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path

import cv2
import numpy as np
import torch

from agrihil.perception.rows_camera.deeplab import (DeepLabConfig, DeepLabV3Plus, load_model,
                                                    normalise, row_loss, save_checkpoint)
from agrihil.perception.rows_camera.rowdata import IGNORE, thicken


@dataclass
class TrainConfig:
    epochs: int = 40
    batch: int = 8
    lr: float = 3e-3
    weight_decay: float = 1e-4
    seed: int = 0
    max_minutes: float = 25.0  # the loop stops (and checkpoints) when this is spent
    model: DeepLabConfig = field(default_factory=DeepLabConfig)
    # a checkpoint whose weights start the run (a warm start: its architecture, any input
    # size, since the network is fully convolutional); None: from scratch
    init: Path | None = None
    # dataset prefix (of the part of Sample.name before "/"; "CRDLD" names both CRDLD sets)
    # -> times each of its images is drawn per epoch; datasets not named are drawn once
    oversample: dict[str, int] = field(default_factory=dict)
    crop_min: float = 0.8  # smallest crop side (fraction) of the crop-and-resize
    label_px: int = 0  # centre lines widened to this many pixels (rowdata.thicken); 0: as drawn
    ce_weight: float = 0.5  # cross-entropy's weight beside dice (seed 000 §3.1: auxiliary)
    pos_weight: float = 1.0  # the centre-line class's weight in the cross-entropy


@dataclass
class Sample:
    name: str  # dataset/stem
    rgb: np.ndarray  # (H, W, 3) uint8 at the network's input size
    label: np.ndarray  # (H, W) uint8: 0, 1, IGNORE


def jitter(rgb: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """Colour jitter: brightness ±30 %, contrast ±30 %, saturation ±40 %, hue ±8°."""
    hsv = cv2.cvtColor(rgb, cv2.COLOR_RGB2HSV).astype(np.float32)
    hsv[..., 0] = (hsv[..., 0] + rng.uniform(-4, 4)) % 180  # OpenCV hue is degrees / 2
    hsv[..., 1] *= rng.uniform(0.6, 1.4)
    out = cv2.cvtColor(np.clip(hsv, 0, 255).astype(np.uint8), cv2.COLOR_HSV2RGB).astype(np.float32)
    mean = out.mean()
    out = (out - mean) * rng.uniform(0.7, 1.3) + mean * rng.uniform(0.7, 1.3)
    return np.clip(out, 0, 255).astype(np.uint8)


def epoch_indices(samples: Sequence[Sample], oversample: dict[str, int]) -> np.ndarray:
    """Each sample's index, repeated as often as ``oversample`` says for its dataset."""
    def times(name: str) -> int:
        ds = name.split("/")[0]
        return max([1] + [k for prefix, k in oversample.items() if ds.startswith(prefix)])

    reps = [times(s.name) for s in samples]
    return np.repeat(np.arange(len(samples)), reps)


def augment(s: Sample, rng: np.random.Generator,
            crop_min: float = 0.8) -> tuple[np.ndarray, np.ndarray]:
    rgb, lab = s.rgb, s.label
    h, w = lab.shape
    if rng.random() < 0.5:
        rgb, lab = rgb[:, ::-1], lab[:, ::-1]
    f = rng.uniform(crop_min, 1.0)
    ch, cw = int(h * f), int(w * f)
    y0, x0 = int(rng.integers(0, h - ch + 1)), int(rng.integers(0, w - cw + 1))
    rgb = cv2.resize(np.ascontiguousarray(rgb[y0:y0 + ch, x0:x0 + cw]), (w, h),
                     interpolation=cv2.INTER_LINEAR)
    lab = cv2.resize(np.ascontiguousarray(lab[y0:y0 + ch, x0:x0 + cw]), (w, h),
                     interpolation=cv2.INTER_NEAREST)
    return jitter(rgb, rng), lab


def scores(model: DeepLabV3Plus, samples: Sequence[Sample]) -> dict[str, float]:
    """Centre-line IoU and dice over the samples (labelled pixels only), and the IoU with a
    2-px tolerance (a predicted pixel within 2 px of a label counts, and vice versa)."""
    model.eval()
    inter = union = tp = fp = fn = 0.0
    tol_hit_p = tol_p = tol_hit_t = tol_t = 0.0
    k = np.ones((5, 5), np.uint8)
    with torch.no_grad():
        for s in samples:
            pred = model(normalise(s.rgb))[0].argmax(0).numpy().astype(np.uint8)
            valid = s.label != IGNORE
            t = (s.label == 1) & valid
            p = (pred == 1) & valid
            inter += float((p & t).sum())
            union += float((p | t).sum())
            tp, fp, fn = tp + float((p & t).sum()), fp + float((p & ~t).sum()), fn + float(
                (~p & t).sum())
            tol_hit_p += float((p & (cv2.dilate(t.astype(np.uint8), k) > 0)).sum())
            tol_p += float(p.sum())
            tol_hit_t += float((t & (cv2.dilate(p.astype(np.uint8), k) > 0)).sum())
            tol_t += float(t.sum())
    prec, rec = tol_hit_p / max(tol_p, 1.0), tol_hit_t / max(tol_t, 1.0)
    return {"iou_ratio": inter / max(union, 1.0), "dice_ratio": 2 * tp / max(2 * tp + fp + fn, 1.0),
            "precision_2px_ratio": prec, "recall_2px_ratio": rec,
            "f1_2px_ratio": 2 * prec * rec / max(prec + rec, 1e-9)}


def _seed_all(seed: int) -> None:
    random.seed(seed)
    np.random.seed(seed)
    torch.manual_seed(seed)


def train(samples: Sequence[Sample], cfg: TrainConfig, work: Path, resume: bool = True,
          progress: Callable[[int, int, float], None] | None = None) -> tuple[DeepLabV3Plus, dict]:
    """Train on ``samples``; ``work/last.pt`` holds the state after every epoch (model,
    optimiser, schedule, generators), so a killed run continues where it stopped. Returns the
    model and a history ({"epochs_done", "loss", "minutes"})."""
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        return _train(samples, cfg, work, resume, progress)
    finally:
        torch.set_num_threads(threads)


def _train(samples: Sequence[Sample], cfg: TrainConfig, work: Path, resume: bool,
           progress: Callable[[int, int, float], None] | None) -> tuple[DeepLabV3Plus, dict]:
    _seed_all(cfg.seed)
    work.mkdir(parents=True, exist_ok=True)
    model = DeepLabV3Plus(cfg.model)
    if cfg.init is not None:
        model.load_state_dict(load_model(cfg.init).state_dict())
    opt = torch.optim.AdamW(model.parameters(), lr=cfg.lr, weight_decay=cfg.weight_decay)
    pool = epoch_indices(samples, cfg.oversample)
    steps = max(1, (len(pool) + cfg.batch - 1) // cfg.batch)
    sched = torch.optim.lr_scheduler.OneCycleLR(opt, cfg.lr, total_steps=cfg.epochs * steps,
                                                pct_start=0.1)
    rng = np.random.default_rng(cfg.seed)
    if cfg.label_px > 1:
        samples = [Sample(s.name, s.rgb, thicken(s.label, cfg.label_px)) for s in samples]
    hist: dict = {"epochs_done": 0, "loss": [], "minutes": 0.0}
    last = work / "last.pt"
    if resume and last.exists():
        ck = torch.load(last, map_location="cpu", weights_only=False)
        model.load_state_dict(ck["model"])
        opt.load_state_dict(ck["opt"])
        sched.load_state_dict(ck["sched"])
        rng.bit_generator.state = ck["rng"]
        torch.set_rng_state(ck["torch_rng"])
        hist = ck["hist"]
    t0 = time.monotonic() - 60.0 * hist["minutes"]
    for epoch in range(hist["epochs_done"], cfg.epochs):
        if (time.monotonic() - t0) / 60.0 > cfg.max_minutes:
            break
        model.train()
        order = pool[rng.permutation(len(pool))]
        total = 0.0
        for b in range(steps):
            batch = [augment(samples[i], rng, cfg.crop_min)
                     for i in order[b * cfg.batch:(b + 1) * cfg.batch]]
            x = normalise(np.stack([r for r, _ in batch]))
            y = torch.from_numpy(np.stack([lab for _, lab in batch]).astype(np.int64))
            loss = row_loss(model(x), y, cfg.ce_weight, pos_weight=cfg.pos_weight)
            opt.zero_grad()
            loss.backward()
            opt.step()
            sched.step()
            total += loss.item() * len(batch)
            if progress:
                progress(epoch * steps + b + 1, cfg.epochs * steps, loss.item())
        hist["loss"].append(total / len(pool))
        hist["epochs_done"] = epoch + 1
        hist["minutes"] = (time.monotonic() - t0) / 60.0
        torch.save({"model": model.state_dict(), "opt": opt.state_dict(),
                    "sched": sched.state_dict(), "rng": rng.bit_generator.state,
                    "torch_rng": torch.get_rng_state(), "hist": hist,
                    "config": {**asdict(cfg), "init": str(cfg.init)}}, last)
    return model.eval(), hist


def ship(model: DeepLabV3Plus, path: Path, card: str, meta: dict) -> None:
    """The fp16 checkpoint and its model card (``path`` with ``.md``)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    save_checkpoint(path, model, meta)
    path.with_suffix(".md").write_text(card)
