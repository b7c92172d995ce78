"""`agrihil train leader-detector`: the ``learned`` leader detector's network, trained on
frames the simulator renders of its leader scenarios (``agrihil.sim.leader_frames``) and on
any user images in YOLO txt format, then written with its model card.

OUT holds the render cache (``data/``), the resumable checkpoint (``checkpoint.pt``: rerun the
same command to continue an interrupted run) and the result, ``leader_window.pt`` and
``leader_window.md``; copy both into ``agrihil/models/`` to ship them.
"""

from __future__ import annotations

import json
import shlex
import sys
import time
from pathlib import Path

import typer

from agrihil.errors import UserError

MODEL_NAME = "leader_window"


def leader_detector(
    out: Path = typer.Option(Path("runs/train-leader"), "--out", help="Output directory: render "
                             "cache, checkpoint, model and model card"),
    images: list[Path] = typer.Option([], "--images", help="A folder of user images with YOLO "
                                      "txt labels (images/ + labels/, or side by side; class 0 "
                                      "cab window, 1 tractor); repeatable"),
    frames: int = typer.Option(30, "--frames-per-variant", min=0, help="Rendered frames per "
                               "simulated variant (27 variants: 3 lights × 3 paths × 3 follower "
                               "poses); 0: user images only"),
    epochs: int = typer.Option(20, "--epochs", min=1, help="Training epochs"),
    batch: int = typer.Option(16, "--batch", min=1, help="Batch size"),
    lr: float = typer.Option(4e-3, "--lr", help="Peak learning rate (one-cycle)"),
    seed: int = typer.Option(0, "--seed", help="Seed of the shuffling and augmentation"),
) -> None:
    """Render the leader training set (2–25 m, straight and S-curve paths, offsets and turns,
    sunny/cloudy/overcast; cached under OUT/data), add --images, train the window/tractor
    network on one CPU thread (resumable), and write OUT/leader_window.pt with its model card."""
    import torch
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn

    from agrihil.perception.leader import train_window as tw
    from agrihil.perception.leader.window_net import WindowNet, save
    from agrihil.sim import leader_frames

    torch.set_num_threads(1)
    torch.manual_seed(seed)
    t0 = time.monotonic()
    out.mkdir(parents=True, exist_ok=True)
    for d in images:
        if not d.is_dir():
            raise UserError(f"--images {d}: not a folder (hint: images/ and labels/ in YOLO txt)")
    cols = (TextColumn("{task.description}"), BarColumn(), MofNCompleteColumn(), TimeElapsedColumn())
    with Progress(*cols) as bar:
        if frames:
            task = bar.add_task("render", total=leader_frames.frame_count(frames))
            for _ in leader_frames.render(out / "data", (tw.INPUT_W, tw.INPUT_H), frames,
                                          on_frame=lambda: bar.advance(task)):
                pass
        data = (tw.read_folder(out / "data") if frames else [])
        for d in images:
            data += tw.read_folder(d)
        if len(data) < 2:
            raise UserError("leader-detector: fewer than 2 labelled images (hint: "
                            "--frames-per-variant > 0 or --images DIR with labels/)")
        train, val = tw.split(data)
        cfg = tw.TrainConfig(epochs=epochs, batch=min(batch, len(train)), lr=lr, seed=seed)
        net = WindowNet()
        steps = max(1, len(train) // cfg.batch)
        task = bar.add_task("train", total=epochs * steps)
        hist = tw.train(net, train, cfg, out / "checkpoint.pt",
                        on_step=lambda e, s, loss: bar.update(task, completed=e * steps + s + 1,
                                                              description=f"train loss {loss:.3f}"))
    ap = {name: tw.average_precision(net, val, c) for c, name in enumerate(("window", "tractor"))}
    meta = {"seed": seed, "epochs": epochs, "train_frames": len(train), "val_frames": len(val),
            "user_images": [str(d) for d in images], "ap50": ap, "loss": hist.losses,
            "wall_s": round(time.monotonic() - t0, 1)}
    save(net, str(out / f"{MODEL_NAME}.pt"), meta)
    cmd = "agrihil train leader-detector " + " ".join(shlex.quote(a) for a in sys.argv[3:])
    (out / f"{MODEL_NAME}.md").write_text(model_card(meta, cmd, frames))
    print(json.dumps({"command": "train leader-detector", "inputs": {"seed": seed, "epochs": epochs},
                      "figures": {"window_ap50_ratio": round(ap["window"], 4),
                                  "tractor_ap50_ratio": round(ap["tractor"], 4),
                                  "train_frames_count": len(train), "wall_time_s": meta["wall_s"]}}))


def model_card(meta: dict, cmd: str, frames: int) -> str:
    from agrihil.perception.leader.window_net import GEOMETRY, INPUT_H, INPUT_W, WIDTHS

    return f"""# {MODEL_NAME} — the `learned` leader detector (seed 004)

- Network: `agrihil.perception.leader.window_net.WindowNet`, anchor-free centre/size head
  (CenterNet-style) on strided conv+BN blocks {WIDTHS}, output stride 8, classes cab window
  (0) and tractor (1); geometry {GEOMETRY} (each cell centred on the pixels it decodes to).
  Input {INPUT_W}×{INPUT_H} RGB (640×400 frames × 0.4). fp16 weights.
- Data: {meta['train_frames']} training / {meta['val_frames']} held-out frames (every 10th);
  simulated: {frames} frames × 27 variants of `leader-straight` (sunny/cloudy/overcast ×
  straight, S-curve 2 m/30 m, S-curve 3 m/20 m on rough ground × follower centred, 1.2 m
  left turned 6°, 1.2 m right turned −6°; leader 2–25 m away); user images:
  {', '.join(meta['user_images']) or 'none'}.
- Augmentation: scale 0.8–1.25 and shift ±15 %, horizontal flip, an occluder over part of a
  box (30 %), saturation, per-channel gain, brightness, contrast, noise.
- Training: {meta['epochs']} epochs, AdamW one-cycle, batch 16, seed {meta['seed']}, one CPU
  thread, {meta['wall_s']} s wall. Loss per epoch: {', '.join(f'{v:.3f}' for v in meta['loss'])}.
- Held-out AP at IoU 0.5: window {meta['ap50']['window']:.3f}, tractor {meta['ap50']['tractor']:.3f}.
- Rebuilt by: `{cmd}` (then copy `{MODEL_NAME}.pt` and `.md` into `agrihil/models/`).
"""
