"""`agrihil train row-seg`: the ``deeplab`` crop-row segmenter (seed 000 §2.3) from the
training split of ``../shared/realdata`` (CRBD, CRDLD v2/v1; ``rowdata`` defines the split)
plus simulated rice-paddy frames (centre lines from ``/truth/camera/rows``), scored on the
held-out split, shipped as an fp16 checkpoint with its model card."""

from __future__ import annotations

import shlex
import sys
from pathlib import Path

import typer

from agrihil.errors import UserError

ROOT = Path(__file__).resolve().parents[2]
DEFAULT_OUT = ROOT / "agrihil" / "models" / "rowseg_deeplab.pt"
SKIES = ("sunny", "cloudy", "overcast")


def _real(data: Path, size: tuple[int, int], heldout: bool, limit: int | None,
          datasets: list[str] | None = None) -> list:
    import cv2

    from agrihil.perception.rows_camera.rowdata import all_images, label_mask, read_rgb
    from agrihil.perception.rows_camera.train import Sample

    out = []
    for it in all_images(data):
        if it.heldout != heldout or (datasets and not any(it.dataset.startswith(d)
                                                           for d in datasets)):
            continue
        rgb = read_rgb(it.image)
        if rgb is None:
            print(f"row-seg: {it.image}: unreadable, skipped", file=sys.stderr)
            continue
        out.append(Sample(f"{it.dataset}/{it.image.stem}",
                          cv2.resize(rgb, size, interpolation=cv2.INTER_AREA),
                          label_mask(it, *size)))
        if limit and len(out) >= limit:
            break
    return out


def _simulated(frames: int, size: tuple[int, int]) -> list:
    """Rice-paddy frames 30 s into the run (the tracking evaluation uses its first seconds)."""
    import cv2

    from agrihil.commands.eval_camera import simulate
    from agrihil.perception.rows_camera.rowdata import line_mask
    from agrihil.perception.rows_camera.train import Sample

    out = []
    per = max(1, frames // len(SKIES))
    for sky in SKIES:
        seq = simulate(sky, per, 0.25, fps=1.0, start_s=30.0)
        for k, (f, tr) in enumerate(zip(seq.frames, seq.truth)):
            h, w = f.rgb.shape[:2]
            rows = [((r.point[0], r.point[1]), (r.direction[0], r.direction[1])) for r in tr.rows]
            lab = line_mask(rows, w, h)
            out.append(Sample(f"sim/{sky}_{k}", cv2.resize(f.rgb, size, interpolation=cv2.INTER_AREA),
                              cv2.resize(lab, size, interpolation=cv2.INTER_NEAREST)))
    return out


def rebuild_chain(init_meta: dict | None, cmd: str) -> list[str]:
    """The commands that rebuild a checkpoint, first to last: those that built ``--init``
    (its meta's ``rebuild``; checkpoints older than that field name only their own command
    and their init's), then ``cmd``."""
    if init_meta is None:
        return [cmd]
    chain = init_meta.get("rebuild") or [c for c in (init_meta.get("init_command"),
                                                     init_meta.get("command")) if c]
    return [*chain, cmd]


def _card(chain: list[str], n_train: dict, n_held: dict, cfg, hist: dict, held: dict,
          runtime_note: str) -> str:
    rebuild = [f"    {chain[0]}"]
    for c in chain[1:]:  # warm starts: each run's --init is the --out of the one before
        rebuild += ["", "then, with its --out as --init:", "", f"    {c}"]
    lines = [
        "# rowseg_deeplab — crop-row centre-line segmenter (seed 000 §2.3)",
        "",
        "DeepLabv3+ with a MobileNetV2 backbone (plain torch, `agrihil/perception/rows_camera/"
        "deeplab.py`), two classes (background, row centre line), trained on this CPU, "
        + (f"from scratch, then warm-started {len(chain) - 1} time(s), each run from the one "
           "before (Rebuild)" if len(chain) > 1 else "from scratch") +
        ". Used by `method: deeplab` / `--method deeplab`.",
        "",
        "## Rebuild",
        "",
        *rebuild,
        "",
        "## Data",
        "",
        "Split (`rowdata.py`): per dataset, images sorted (CRBD by name, CRDLD by number); "
        "position i (0-based) with i % 4 == 3 is held out, never trained on, and is what "
        "`agrihil eval camera-rows` scores.",
        "",
        "| dataset | training images | held-out images |",
        "|---|---|---|",
    ]
    for k in sorted(set(n_train) | set(n_held)):
        lines.append(f"| {k} | {n_train.get(k, 0)} | {n_held.get(k, 0)} |")
    m = cfg.model
    lines += [
        "",
        "CRBD labels: the `.crp` comb drawn as 4-px centre lines at 320 × 240, image rows where "
        "the comb spacing is < 6 px (far field) ignored. CRDLD: the label masks (> 127). "
        "Simulated: rice-paddy frames from 30 s on at 1 fps (the tracking evaluation uses the "
        "first seconds), lines from `/truth/camera/rows`, top 20 % of the image ignored.",
        "",
        "## Training",
        "",
        f"- input {m.input_w} × {m.input_h} (RGB, ImageNet mean/std), width multiplier "
        f"{m.width}, ASPP {m.aspp_channels} ch rates {list(m.aspp_rates)}, output stride "
        f"{m.output_stride}, decoder skip from stride {m.skip_stride}",
        f"- epochs {hist['epochs_done']} of {cfg.epochs} ({hist['minutes']:.1f} min, 1 thread), "
        f"batch {cfg.batch}, AdamW lr {cfg.lr} one-cycle, weight decay {cfg.weight_decay}, "
        f"seed {cfg.seed}",
        f"- loss: dice (centre line) + {cfg.ce_weight} × cross-entropy (seed 000 §3.1), "
        f"centre-line class weight {cfg.pos_weight} in the cross-entropy",
        "- target: centre lines as drawn (Data)" if cfg.label_px <= 1 else
        f"- target: centre lines widened to {cfg.label_px} px at the input size "
        "(`rowdata.thicken`)",
        f"- augmentations: horizontal flip, random crop-and-resize {cfg.crop_min:.0%}–100 %, "
        "colour jitter (brightness ±30 %, contrast ±30 %, saturation ±40 %, hue ±8°)",
        "- oversampled per epoch: " + (", ".join(f"{k} ×{v}" for k, v in cfg.oversample.items())
                                       or "none"),
        f"- loss per epoch: first {hist['loss'][0]:.3f}, last {hist['loss'][-1]:.3f}"
        if hist["loss"] else "- no epoch ran",
        "",
        "## Scores on the held-out images (pixels at the input size)",
        "",
        "| set | IoU | dice | F1 within 2 px |",
        "|---|---|---|---|",
    ]
    for k, s in held.items():
        lines.append(f"| {k} | {s['iou_ratio']:.3f} | {s['dice_ratio']:.3f} | "
                     f"{s['f1_2px_ratio']:.3f} |")
    lines += ["", "Row-level figures (CRDA, line accuracy, tracking): `agrihil eval camera-rows "
              "--method deeplab`; see the issue's closing note.", "", runtime_note, ""]
    return "\n".join(lines)


def row_seg(
    data: Path = typer.Option(ROOT.parent / "shared" / "realdata", "--data",
                              help="The real-data folder (CRBD, CRDLD)"),
    out: Path = typer.Option(DEFAULT_OUT, "--out", help="Checkpoint to write (.pt; the model "
                             "card goes beside it as .md)"),
    work: Path = typer.Option(Path.home() / ".cache" / "agrihil" / "train-row-seg", "--work",
                              help="Resumable state (last.pt) lives here"),
    epochs: int = typer.Option(40, "--epochs"),
    batch: int = typer.Option(8, "--batch"),
    lr: float = typer.Option(3e-3, "--lr"),
    seed: int = typer.Option(0, "--seed"),
    max_minutes: float = typer.Option(25.0, "--max-minutes", help="Stop (resumably) after this"),
    width: float = typer.Option(0.35, "--width", help="MobileNetV2 width multiplier"),
    input_size: str = typer.Option("256x192", "--input", help="Network input WxH (multiples "
                                   "of 16)"),
    output_stride: int = typer.Option(16, "--output-stride", help="Deep features' stride: "
                                      "16 (seed 000) or 8"),
    skip_stride: int = typer.Option(4, "--skip-stride", help="Decoder's shallow features' "
                                    "stride: 4 (seed 000) or 2"),
    sim_frames: int = typer.Option(30, "--sim-frames", help="Simulated rice-paddy frames"),
    dataset: list[str] = typer.Option([], "--dataset", help="Train on this real dataset only "
                                      "(a name prefix: CRBD, CRDLD, ...; repeatable; e.g. an "
                                      "over-fit test); all by default"),
    limit: int | None = typer.Option(None, "--limit", help="At most this many real images "
                                     "per split (smoke runs)"),
    resume: bool = typer.Option(True, "--resume/--fresh", help="Continue from WORK/last.pt"),
    init: Path | None = typer.Option(None, "--init", help="Start from this checkpoint's "
                                     "weights (same width and ASPP; any input size and "
                                     "strides)"),
    oversample: list[str] = typer.Option([], "--oversample", help="DATASET=K: draw that "
                                         "dataset's images K times an epoch (CRDLD=3 names "
                                         "both CRDLD sets); repeatable"),
    crop_min: float = typer.Option(0.8, "--crop-min", help="Smallest crop side of the "
                                   "crop-and-resize augmentation (a zoom), 0-1"),
    aspp_channels: int = typer.Option(64, "--aspp-channels", help="ASPP (and its projection's) "
                                      "channels"),
    label_px: int = typer.Option(0, "--label-px", help="Train on centre lines widened to this "
                                 "many pixels at the input size (0: as drawn, ~2-3 px at 160 "
                                 "wide)"),
    ce_weight: float = typer.Option(0.5, "--ce-weight", help="Cross-entropy's weight beside "
                                    "the dice loss"),
    pos_weight: float = typer.Option(1.0, "--pos-weight", help="Centre-line class weight in "
                                     "the cross-entropy"),
) -> None:
    """Train the deeplab row segmenter; progress bar, resumable, seeded; writes OUT + card."""
    from collections import Counter

    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn

    from agrihil.perception.rows_camera.deeplab import DeepLabConfig
    from agrihil.perception.rows_camera.train import TrainConfig, scores, ship, train

    try:
        w, h = (int(v) for v in input_size.lower().split("x"))
    except ValueError:
        raise UserError(f"--input {input_size}: expected WxH, e.g. 256x192") from None
    if w % 16 or h % 16 or w <= 0 or h <= 0:
        raise UserError(f"--input {input_size}: both sides must be positive multiples of 16")
    if not (data / "CRBD").is_dir():
        raise UserError(f"real data: not found at {data} (CRBD, CRDLD); pass --data DIR")
    if epochs < 1 or batch < 1:
        raise UserError("--epochs and --batch must be >= 1")
    if init is not None and not init.is_file():
        raise UserError(f"--init {init}: no such checkpoint")
    over = {}
    for o in oversample:
        name, _, k = o.partition("=")
        if not name or not k.isdigit() or int(k) < 1:
            raise UserError(f"--oversample {o}: expected DATASET=K with K >= 1, e.g. CRDLD=3")
        over[name] = int(k)
    if output_stride not in (8, 16) or skip_stride not in (2, 4):
        raise UserError(f"--output-stride {output_stride} --skip-stride {skip_stride}: "
                        "expected 16 or 8, and 4 or 2")
    if not 0.1 <= crop_min <= 1.0:
        raise UserError(f"--crop-min {crop_min}: expected a fraction in 0.1-1")
    if aspp_channels < 8 or not 0 <= label_px <= 15 or ce_weight < 0 or pos_weight <= 0:
        raise UserError(f"--aspp-channels {aspp_channels} --label-px {label_px} --ce-weight "
                        f"{ce_weight} --pos-weight {pos_weight}: expected >= 8, 0-15, >= 0, > 0")
    cfg = TrainConfig(epochs=epochs, batch=batch, lr=lr, seed=seed, max_minutes=max_minutes,
                      model=DeepLabConfig(width=width, input_w=w, input_h=h,
                                        aspp_channels=aspp_channels,
                                        output_stride=output_stride, skip_stride=skip_stride),
                      init=init, oversample=over, crop_min=crop_min, label_px=label_px,
                      ce_weight=ce_weight, pos_weight=pos_weight)
    samples = _real(data, (w, h), False, limit, dataset) + (_simulated(sim_frames, (w, h))
                                                    if sim_frames > 0 else [])
    held = _real(data, (w, h), True, limit)
    with Progress(TextColumn("row-seg"), BarColumn(), MofNCompleteColumn(),
                  TextColumn("loss {task.fields[loss]:.3f}")) as bar:
        task = bar.add_task("train", total=1, loss=float("nan"))
        model, hist = train(samples, cfg, work, resume,
                            lambda i, n, loss: bar.update(task, completed=i, total=n, loss=loss))
    by = {}
    for ds in sorted({s.name.split("/")[0] for s in held}):
        by[ds] = scores(model, [s for s in held if s.name.startswith(ds + "/")])
    by["all"] = scores(model, held)
    n_train = Counter(s.name.split("/")[0] for s in samples)
    n_held = Counter(s.name.split("/")[0] for s in held)
    cmd = "nice -n 10 python -m agrihil train row-seg " + " ".join(shlex.quote(a)
                                                                   for a in sys.argv[3:])
    note = ("Runtime: ONNX Runtime on the CPU (the network exported to ONNX when the segmenter "
            "is built), TorchScript where onnxruntime is missing; eager torch, TorchScript, "
            "ONNX Runtime and OpenCV DNN are timed by `benchmarks/bench_rows_camera.py`.")
    init_meta = None
    if init is not None:
        import torch

        init_meta = dict(torch.load(init, map_location="cpu", weights_only=True)["meta"])
    chain = rebuild_chain(init_meta, cmd)
    meta = {"epochs_done": hist["epochs_done"], "heldout": by, "command": cmd,
            "init_command": chain[-2] if len(chain) > 1 else None, "rebuild": chain}
    ship(model, out, _card(chain, dict(n_train), dict(n_held), cfg, hist, by, note), meta)
    for k, s in by.items():
        print(f"held-out {k}: IoU {s['iou_ratio']:.3f}  dice {s['dice_ratio']:.3f}  "
              f"F1@2px {s['f1_2px_ratio']:.3f}")
    print(f"wrote {out} and {out.with_suffix('.md')}")
