"""`agrihil train plant-seg`: the monitoring's learned plant segmenter (seed 002 §4.1) on
simulated renders of maize, rice-paddy and strawberry with the simulator's per-pixel truth.

Frames are rendered once into ``OUT/frames`` (kept, so a rerun or a resumed run renders
nothing), the training checkpoint is ``OUT/checkpoint.pt`` (resumed when present), and the
finished model (fp16 weights) and its model card go to ``--model`` (default: the shipped
``agrihil/models/plant_seg.pt``). Scored on frames of other seeds than the training seeds:
the scenarios' own seeds, which ``agrihil sim`` records by default.
"""

from __future__ import annotations

import json
import shlex
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np
import typer

from agrihil.errors import UserError

MODELS = Path(__file__).resolve().parents[1] / "models"
SCENARIOS = "maize,rice-paddy,strawberry"


def plant_seg(
    out: Path = typer.Option(Path("runs/train-plant-seg"), "--out", help="Work directory: "
                             "rendered frames, the resumable checkpoint"),
    model: Path = typer.Option(MODELS / "plant_seg.pt", "--model", help="Where the trained "
                               "model and its model card (.md beside it) go"),
    scenarios: str = typer.Option(SCENARIOS, "--scenarios", help="Scenarios to render"),
    train_seeds: str = typer.Option("21,22,23", "--train-seeds", help="World seeds to train on"),
    frames: int = typer.Option(16, "--frames", help="Training frames per scenario and seed"),
    eval_frames: int = typer.Option(6, "--eval-frames", help="Scored frames per scenario, on "
                                    "the scenario's own seed"),
    render_scale: float = typer.Option(0.5, "--render-scale", help="Camera render size (the "
                                       "evaluation recordings use 0.5)"),
    steps: int = typer.Option(800, "--steps", help="Optimiser steps"),
    batch: int = typer.Option(8, "--batch", help="Crops per step"),
    crop: int = typer.Option(96, "--crop", help="Crop size at the network's input (half the frame), px"),
    width: int = typer.Option(8, "--width", help="Network channels at full resolution"),
    seed: int = typer.Option(0, "--seed", help="Seed of the weights and the crops"),
    max_minutes: float = typer.Option(25.0, "--max-minutes", help="Stop training after this "
                                      "long (the checkpoint resumes it)"),
    no_progress: bool = typer.Option(False, "--no-progress", help="No progress bar."),
) -> None:
    """Train the learned plant segmenter of `agrihil monitor --segmenter learned`."""
    import torch

    from agrihil.perception.monitoring.plantnet_train import TrainConfig, samples, score, train

    torch.set_num_threads(1)
    names = [s for s in scenarios.split(",") if s]
    try:
        seeds = [int(s) for s in train_seeds.split(",") if s]
    except ValueError:
        raise UserError(f"--train-seeds {train_seeds}: expected integers, e.g. 21,22,23")
    if not names or not seeds or frames < 1 or steps < 1:
        raise UserError("need a scenario, a seed, --frames ≥ 1 and --steps ≥ 1")
    cfg = TrainConfig(steps=steps, batch=batch, crop_px=crop, width=width, seed=seed,
                      max_minutes=max_minutes)
    out.mkdir(parents=True, exist_ok=True)
    t0 = time.monotonic()
    train_set = [f for n in names for s in seeds
                 for f in _frames(out / "frames", n, s, frames, render_scale, not no_progress)]
    eval_set = {n: _frames(out / "frames", n, None, eval_frames, render_scale, not no_progress)
                for n in names}
    render_s = time.monotonic() - t0
    bar = _bar(cfg.steps) if not no_progress else None
    try:
        net, log = train(samples(train_set), cfg, out / "checkpoint.pt",
                         None if bar is None else bar[1])
    finally:
        if bar is not None:
            bar[0].stop()
    scores = {n: score(net, fs) for n, fs in eval_set.items()}
    meta = {"width": width, "scenarios": names, "train_seeds": seeds,
            "frames": len(train_set), "render_scale": render_scale, "steps": log["steps"],
            "planned_steps": steps, "stopped_early": log["stopped_early"],
            "batch": batch, "crop_px": crop, "seed": seed, "scores": scores, "max_minutes": max_minutes,
            "final_loss": round(float(np.mean(log["losses"][-50:])), 4),
            "train_minutes": round((time.monotonic() - t0 - render_s) / 60, 1),
            "command": "agrihil train plant-seg " + " ".join(shlex.quote(a) for a in sys.argv[3:])}
    model.parent.mkdir(parents=True, exist_ok=True)
    torch.save({"width": width, "state": {k: v.half() if v.is_floating_point() else v
                                          for k, v in net.state_dict().items()},
                "meta": meta}, model)
    model.with_suffix(".md").write_text(_card(meta, model))
    print(json.dumps({"command": "train plant-seg", "inputs": {k: meta[k] for k in (
        "scenarios", "train_seeds", "frames", "steps", "seed")}, "figures": {
        "final_loss_ratio": meta["final_loss"], "train_minutes": meta["train_minutes"]},
        "by_method": scores}))
    if log["stopped_early"]:
        print(f"stopped at step {log['steps']} of {steps} after {max_minutes} min; rerun the "
              "same command to resume from the checkpoint")


def _frames(cache: Path, scenario: str, seed: int | None, n: int, render_scale: float,
            progress: bool) -> list[tuple[np.ndarray, np.ndarray, np.ndarray]]:
    """``n`` labelled frames spread along the scenario's path, rendered once and cached
    (``seed`` None: the scenario's own)."""
    from agrihil.sim.labelled_frames import labelled_frames
    from agrihil.sim.scenario import load_scenario

    sc = load_scenario(scenario)
    s = sc.seed if seed is None else seed
    path = cache / f"{scenario}_seed{s}_n{n}_scale{render_scale}.npz"
    if path.exists():
        z = np.load(path)
        return list(zip(z["rgb"], z["labels"], z["instances"]))
    span = min(sc.duration_s, 40.0)
    times = list(np.linspace(1.0, span - 1.0, n))
    if progress:
        print(f"rendering {n} frames of {scenario}, seed {s}", flush=True)
    got = [(f.rgb, f.labels, f.instances) for f in labelled_frames(scenario, s, times,
                                                                   render_scale)]
    cache.mkdir(parents=True, exist_ok=True)
    np.savez_compressed(path, rgb=np.stack([g[0] for g in got]),
                        labels=np.stack([g[1] for g in got]),
                        instances=np.stack([g[2] for g in got]))
    return got


def _bar(total: int) -> tuple[Any, Any]:
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, \
        TimeElapsedColumn, TimeRemainingColumn

    bar = Progress(TextColumn("train plant-seg"), BarColumn(), MofNCompleteColumn(),
                   TextColumn("loss {task.fields[loss]:.3f}"), TimeElapsedColumn(),
                   TimeRemainingColumn())
    task = bar.add_task("steps", total=total, loss=float("nan"))
    bar.start()
    return bar, lambda step, _total, value: bar.update(task, completed=step, loss=value)


def _card(meta: dict[str, Any], model: Path) -> str:
    stop = (f" (stopped by the {meta['max_minutes']:g}-min budget; the same command resumes "
            "from the checkpoint, and on a faster CPU trains further)") \
        if meta.get("stopped_early") else ""
    rows = "\n".join(f"| {n} | {s['plant_iou_ratio']} | {s['crop_iou_ratio']} | "
                     f"{s['weed_iou_ratio']} | {s['instance_recall_ratio']} |"
                     for n, s in meta["scores"].items())
    return f"""# {model.stem}: the crop monitoring's learned plant segmenter

`agrihil monitor --segmenter learned` (or `monitoring: {{segmenter: learned}}` in a vehicle
file). Network: `agrihil/perception/monitoring/plantnet.py` — a U-Net of width {meta['width']}
(4 scales) with a semantic head (background / crop / weed), a centre heat map and centre
offsets (Panoptic-DeepLab-style instances). Fruit is not a class: the simulator renders none.

- **Data:** {meta['frames']} simulated frames, rendered at render scale {meta['render_scale']}
  (640 × 360) along the scripted paths of {', '.join(meta['scenarios'])}, world seeds
  {meta['train_seeds']}, with the simulator's per-pixel labels and instance ids
  (`/truth/<camera>/segmentation`). No real images.
- **Input:** RGB of any size, shrunk to half (the network's input, `plantnet.INPUT_SCALE`),
  edge-padded to a multiple of 8, values in [0, 1]; outputs grown back to the frame.
- **Training:** {meta['steps']} Adam steps of a {meta['planned_steps']}-step cosine schedule{stop},
  {meta['batch']} random {meta['crop_px']} px crops per step (at the network's input), colour jitter (per-channel gain, saturation,
  brightness, gamma) and left-right flips; seed {meta['seed']}; {meta['train_minutes']} min on
  one CPU thread; final loss {meta['final_loss']}.
- **Scores** on frames of the scenarios' own seeds (never trained on):

| scenario | plant-pixel IoU | crop IoU | weed IoU | instance recall (≥ half a plant in one mask) |
|---|---|---|---|---|
{rows}

Rebuild exactly:

```
OMP_NUM_THREADS=1 nice -n 10 {meta['command']}
```
"""
