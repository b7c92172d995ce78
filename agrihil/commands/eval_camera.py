"""`agrihil eval camera-rows`: the camera row detector (seed 000) against human labels and
simulated truth.

- **CRBD** (``realdata/CRBD``): CRBD's own CRDA per image (``scoring.crda``), mean over the
  development split, overall and for straight (set 1) and curved (set 2) rows, beside the
  authors' TMGEM results scored the same way on the same images;
- **CRDLD** (``CRDLDv2_test_subset``, ``CRDLDv1_rgbd_test_subset``): seed 000 Table 1's
  line-fitting accuracy (MPE < 14 px at 512 × 512 and |Δθ| < 3°) and angle errors, and
  Table 2's AvgLines / FP / FAF / Frag; ``--ablation`` runs Table 2's configurations A–D;
- **tracking** on simulated rice-paddy sequences (gaps, irregular planting) under sunny,
  cloudy and overcast light: seed 000 Table 3 — MOTA, MOTP, IDF1, FAF, MT, ID switches,
  Frag, FPS — from py-motmetrics with a line-to-line distance (mean |Δx| over the lower 40 %
  of the image, matches beyond ``MAX_MATCH_FRAC`` of the width not allowed; MOTP is reported
  in px and as 100·(1 − d/d_max)).

``--oracle`` feeds each image's *label* mask (CRBD's comb as ``rowdata.crbd_mask`` draws
it, CRDLD's label) through the same line stage and scoring in place of the segmenter: what
the post-processing and the measures lose with a perfect mask, apart from the network.
``--checkpoint PATH`` (``--method deeplab``) scores a trained candidate in place of the
shipped checkpoint, so a new one is judged before it replaces the old; ``--no-flip`` scores
the network's single view of each image, without the mirrored one the segmenter averages in
by default.

Real data is looked for at ``<repo>/../shared/realdata`` (``--data`` elsewhere); without it
the real-data parts are skipped with one line.
"""

from __future__ import annotations

import math
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import typer

from agrihil.errors import UserError

ROOT = Path(__file__).resolve().parents[2]
REALDATA = ROOT.parent / "shared" / "realdata"
SKIES = ("sunny", "cloudy", "overcast")
MAX_MATCH_FRAC = 0.03  # a tracked line farther than 3 % of the width from a true row: no match
ZONE = (0.6, 1.0)  # image rows (of H) the line distance is taken over
PARTS = ("crbd", "crdld", "tracking")
SPLITS = ("heldout", "train", "all")


def _rgb(path: Path) -> np.ndarray | None:
    import cv2

    bgr = cv2.imread(str(path), cv2.IMREAD_COLOR)
    return None if bgr is None else cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB)


# --------------------------------------------------------------------------- CRBD


def _in_split(item: Any, split: str) -> bool:
    return split == "all" or item.heldout == (split == "heldout")


def _oracle(det: Any, label: np.ndarray) -> Any:
    """``det``'s configuration with a segmenter that returns ``label`` (0/1, any size) at
    the size it is asked for: the line stage on a perfect mask."""
    import cv2

    from agrihil.perception.rows_camera.detector import CameraRowDetector

    def segment(rgb: np.ndarray) -> np.ndarray:
        f = cv2.resize(label.astype(np.float32), (rgb.shape[1], rgb.shape[0]),
                       interpolation=cv2.INTER_AREA)
        return (f >= 0.5).astype(np.uint8) * 255

    return CameraRowDetector(det.cfg, segment)


def crbd(data: Path, det: Any, worst: list, split: str = "all",
         oracle: bool = False) -> dict[str, float]:
    from agrihil.perception.rows_camera.formats import crbd_matrix, read_tmg
    from agrihil.perception.rows_camera.rowdata import crbd_images, crbd_mask
    from agrihil.perception.rows_camera.scoring import crda

    root = data / "CRBD"
    sets = {}
    for line in (root / "imageClassification.txt").read_text().splitlines():
        if line.strip():
            name, s = line.split()
            sets[name.rsplit(".", 1)[0]] = int(s)
    ours: dict[int, list[float]] = {1: [], 2: []}
    tmgem: dict[int, list[float]] = {1: [], 2: []}
    for item in crbd_images(data):
        p = item.image
        rgb = _rgb(p) if _in_split(item, split) else None
        if rgb is None or p.stem not in sets:
            continue
        gt = np.loadtxt(item.label)
        rows = (_oracle(det, crbd_mask(gt) == 1) if oracle else det).rows(rgb)[0]
        score = crda(crbd_matrix(rows, rgb.shape[1], rgb.shape[0]), gt)
        ours[sets[p.stem]].append(score)
        tmgem[sets[p.stem]].append(crda(read_tmg(root / "tmgem_results" / f"{p.stem}.tmg"), gt))
        worst.append((score, "crbd", p, rows, ("crbd", gt)))
    every = ours[1] + ours[2]
    if not every:
        raise UserError(f"CRBD: no readable image of the {split} split under {root}; hint: "
                        "--split all scores every image (a trained model then sees its own "
                        "training images)")
    return {
        "crbd_crda_mean_ratio": float(np.mean(every)),
        "crbd_crda_straight_mean_ratio": float(np.mean(ours[1])),
        "crbd_crda_curved_mean_ratio": float(np.mean(ours[2])),
        "crbd_crda_ge_0_8_pct": 100.0 * float(np.mean(np.asarray(every) >= 0.8)),
        "crbd_tmgem_crda_mean_ratio": float(np.mean(tmgem[1] + tmgem[2])),
        "crbd_tmgem_crda_straight_mean_ratio": float(np.mean(tmgem[1])),
        "crbd_tmgem_crda_curved_mean_ratio": float(np.mean(tmgem[2])),
        "crbd_images_count": len(every),
    }


# --------------------------------------------------------------------------- CRDLD


def crdld(data: Path, det: Any, worst: list | None, split: str = "all",
          oracle: bool = False) -> dict[str, float]:
    import cv2

    from agrihil.perception.rows_camera.rowdata import crdld_images
    from agrihil.perception.rows_camera.scoring import LineScores, label_rows

    scores = LineScores()
    for item in crdld_images(data):
        if not _in_split(item, split):
            continue
        ds, p, lp = item.dataset, item.image, item.label
        rgb = _rgb(p)
        lab = cv2.imread(str(lp), cv2.IMREAD_GRAYSCALE)
        if rgb is None or lab is None:
            continue
        if lab.shape != rgb.shape[:2]:  # v1 labels are 256 × 256
            lab = cv2.resize(lab, (rgb.shape[1], rgb.shape[0]), interpolation=cv2.INTER_NEAREST)
        rows = (_oracle(det, lab > 127) if oracle else det).rows(rgb)[0]
        labels = label_rows(lab)
        scores.add(f"{ds}/{p.name}", rows, labels, 512.0 / rgb.shape[1])
        if worst is not None:
            worst.append((scores.per_image[-1][1], "crdld", p, rows, ("crdld", labels)))
    if not scores.images:
        raise UserError(f"CRDLD: no readable image and label of the {split} split under {data}; "
                        "hint: --split all scores every image")
    return {f"crdld_{k}": v for k, v in scores.figures().items()}


# --------------------------------------------------------------------------- tracking


@dataclass
class Sequence:
    sky: str
    frames: list[Any]  # RgbdFrame
    truth: list[Any]  # RowEstimate in pixels (/truth/camera/rows)


def simulate(sky: str, frames: int, render_scale: float, fps: float = 10.0,
             start_s: float = 1.0) -> Sequence:
    """Rice-paddy frames from the rice weeder's camera (sunny | cloudy | overcast), from
    ``start_s`` into the run (the tracking evaluation's start at 1 s; training's later)."""
    from agrihil.config import load_vehicle
    from agrihil.sim.scenario import load_scenario
    from agrihil.sim.sensors import build_sources
    from agrihil.sim.vehicle import ScriptedVehicle
    from agrihil.sim.world import World

    sc = load_scenario("rice-paddy")
    cam = sc.sensors.camera.model_copy(update={"render_scale": render_scale})
    sc = sc.model_copy(update={"illumination": sky,
                               "sensors": sc.sensors.model_copy(update={"camera": cam})})
    veh = load_vehicle(ROOT / "configs" / "rice_weeder.yaml")
    w = World(sc)
    v = ScriptedVehicle(w, veh, sc)
    src = build_sources(veh, w, v, sc)["camera"]
    got: dict[str, Any] = {}
    src.truth = lambda topic, m: got.__setitem__(topic, m)
    seq = Sequence(sky, [], [])
    for k in range(frames):
        seq.frames.append(src.sample(int(round((start_s + k / fps) * 1e9))))
        seq.truth.append(got["/truth/camera/rows"])
    return seq


def _true_x(row: Any, ys: np.ndarray) -> np.ndarray:
    (u0, v0, _), (du, dv, _) = row.point, row.direction
    return u0 + du / dv * (ys - v0) if abs(dv) > 1e-9 else np.full_like(ys, np.nan)


def track(seq: Sequence, det: Any) -> dict[str, float]:
    """Seed 000 Table 3 on one sequence (py-motmetrics)."""
    import motmetrics as mm

    acc = mm.MOTAccumulator(auto_id=True)
    t_run = 0.0
    w = h = 0
    for f, tr in zip(seq.frames, seq.truth):
        h, w = f.rgb.shape[:2]
        ys = np.linspace(ZONE[0] * h, ZONE[1] * h - 1, 8)
        t0 = time.perf_counter()  # the detector's speed, wall clock
        res = det.detect(f.stamp_ns, f.rgb, f.intrinsics, f.mount)
        t_run += time.perf_counter() - t0
        gts = [(r.id, _true_x(r, ys)) for r in tr.rows]
        gts = [(i, x) for i, x in gts if 0 <= x[-1] < w]  # rows that reach the lower image
        hyps = [(r.id, r.x_at(ys)) for r in res.rows if r.y_bottom >= ZONE[0] * h + 0.3 * h
                * (ZONE[1] - ZONE[0]) and 0 <= float(r.x_at(ys[-1])) < w]
        d = np.array([[float(np.mean(np.abs(hx - gx))) for _, hx in hyps] for _, gx in gts])
        d = d.reshape(len(gts), len(hyps))
        d[d > MAX_MATCH_FRAC * w] = np.nan
        acc.update([i for i, _ in gts], [i for i, _ in hyps], d)
    mh = mm.metrics.create()
    s = mh.compute(acc, metrics=["mota", "motp", "idf1", "num_false_positives", "num_frames",
                                 "mostly_tracked", "num_unique_objects", "num_switches",
                                 "num_fragmentations"], name="seq")
    r = {k: float(s[k].iloc[0]) for k in s.columns}
    dmax = MAX_MATCH_FRAC * w
    return {
        "mota_pct": 100.0 * r["mota"],
        "motp_px": r["motp"],
        "motp_pct": 100.0 * (1.0 - r["motp"] / dmax) if math.isfinite(r["motp"]) else math.nan,
        "idf1_pct": 100.0 * r["idf1"],
        "faf_pct": 100.0 * r["num_false_positives"] / max(r["num_frames"], 1.0),
        "mt_pct": 100.0 * r["mostly_tracked"] / max(r["num_unique_objects"], 1.0),
        "id_switches_count": int(r["num_switches"]),
        "frag_count": int(r["num_fragmentations"]),
        "fps": len(seq.frames) / t_run if t_run > 0 else math.nan,
        "frames_count": len(seq.frames),
        "image_width_count": w,
    }


# --------------------------------------------------------------------------- overlays


def write_overlays(folder: Path, worst: list, n: int) -> list[Path]:
    """PNGs of the ``n`` worst images per dataset: detections magenta, labels green."""
    import cv2

    folder.mkdir(parents=True, exist_ok=True)
    written = []
    for kind in ("crbd", "crdld"):
        items = sorted((w for w in worst if w[1] == kind), key=lambda w: w[0])[:n]
        for score, _, path, rows, (gk, gt) in items:
            img = cv2.imread(str(path))
            if gk == "crbd":
                ys = np.arange(240 - len(gt), 240)
                for k in range(-6, 7):
                    xs = 160 + gt[:, 0] + k * gt[:, 1]
                    ok = (xs >= 0) & (xs < img.shape[1])
                    img[ys[ok], xs[ok].astype(int)] = (0, 255, 0)
            else:
                for lab in gt:
                    cv2.polylines(img, [lab.points.astype(np.int32)], False, (0, 255, 0), 1)
            for r in rows:
                cv2.polylines(img, [r.polyline(24).astype(np.int32)], False, (255, 0, 255), 2)
            cv2.putText(img, f"{score:.2f}", (5, 18), cv2.FONT_HERSHEY_SIMPLEX, 0.6,
                        (255, 255, 255), 2)
            out = folder / f"{kind}_{score:.3f}_{path.parent.parent.name}_{path.stem}.png"
            cv2.imwrite(str(out), img)
            written.append(out)
    return written


# --------------------------------------------------------------------------- command


def camera_rows(
    method: str = typer.Option("classical", "--method", help="Segmentation: classical or "
                                "deeplab"),
    data: Path = typer.Option(REALDATA, "--data", help="The real-data folder (CRBD, CRDLD)"),
    only: str | None = typer.Option(None, "--only", help="crbd, crdld or tracking"),
    ablation: bool = typer.Option(False, "--ablation", help="Seed 000 Table 2 (A–D) on CRDLD"),
    sim_frames: int = typer.Option(40, "--sim-frames", help="Frames per simulated sequence"),
    render_scale: float = typer.Option(0.25, "--render-scale", help="Simulated camera "
                                       "resolution (of 1280 × 720)"),
    as_json: bool = typer.Option(False, "--json", help="Print one JSON object."),
    overlays: Path | None = typer.Option(None, "--overlays", help="Write PNG overlays of the "
                                         "worst images here"),
    worst_n: int = typer.Option(5, "--worst", help="Overlays per dataset"),
    split: str = typer.Option("heldout", "--split", help="Real images scored: heldout (never "
                              "trained on, see rowdata.py), train, or all"),
    oracle: bool = typer.Option(False, "--oracle", help="Score the label masks through the "
                                "line stage instead of the segmenter (real data only)"),
    checkpoint: Path | None = typer.Option(None, "--checkpoint", help="With --method deeplab: "
                                           "score this checkpoint, not the shipped one"),
    flip: bool = typer.Option(True, "--flip/--no-flip", help="With --method deeplab: average "
                              "the network's view of the image and of its mirror (the "
                              "default), or score one view"),
) -> None:
    """Seed 000 Tables 1–3 and CRBD's CRDA for the camera row detector."""
    from dataclasses import replace

    from agrihil.figures import Figures
    from agrihil.perception.rows_camera.detector import CameraRowDetector, CameraRowsConfig
    from agrihil.perception.rows_camera.lines import ablation_configs
    from agrihil.perception.rows_camera.segment import SEGMENTERS

    if method not in SEGMENTERS:
        raise UserError(f"--method {method}: expected one of {', '.join(SEGMENTERS)}")
    if only is not None and only not in PARTS:
        raise UserError(f"--only {only}: expected one of {', '.join(PARTS)}")
    if split not in SPLITS:
        raise UserError(f"--split {split}: expected one of {', '.join(SPLITS)}")
    if checkpoint is not None and method != "deeplab":
        raise UserError(f"--checkpoint {checkpoint}: only with --method deeplab")
    if checkpoint is not None and not checkpoint.is_file():
        raise UserError(f"--checkpoint {checkpoint}: no such file; hint: agrihil train "
                        "row-seg --out writes one")
    if sim_frames < 0 or not 0 < render_scale <= 1:
        raise UserError("--sim-frames must be >= 0 and --render-scale in (0, 1]")
    parts = [only] if only else list(PARTS)
    if oracle:
        parts = [p for p in parts if p != "tracking"]  # labels exist for the real images
    real = [p for p in parts if p in ("crbd", "crdld")]
    if real and not (data / "CRBD").is_dir():
        print(f"real data: not found at {data} (CRBD, CRDLD); {', '.join(real)} skipped — "
              "pass --data DIR", file=sys.stderr)
        parts = [p for p in parts if p not in real]
    cfg = CameraRowsConfig(segmentation=method, track=False)
    figs = Figures("eval camera-rows", inputs={"method": method, "data": str(data),
                                               "parts": parts, "split": split,
                                               "sim_frames": sim_frames,
                                               "render_scale": render_scale,
                                               "oracle": oracle,
                                               "checkpoint": str(checkpoint or ""),
                                               "flip": flip})
    worst: list = []
    seg = None  # the method's own segmenter, or the checkpoint's
    if method == "deeplab" and (checkpoint is not None or not flip) and not oracle:
        from agrihil.perception.rows_camera.deeplab import DEFAULT_CHECKPOINT, DeepLabSegmenter

        seg = DeepLabSegmenter(checkpoint or DEFAULT_CHECKPOINT, flip=flip)

    def detector(c: CameraRowsConfig) -> CameraRowDetector:
        """The method's detector; with --oracle no network is built (labels stand in)."""
        return CameraRowDetector(c, (lambda rgb: rgb[..., 0] * 0) if oracle else seg)

    if "crbd" in parts:
        for k, v in crbd(data, detector(cfg), worst, split, oracle).items():
            figs.add(k, v)
    if "crdld" in parts:
        for k, v in crdld(data, detector(cfg), worst, split, oracle).items():
            figs.add(k, v)
        if ablation:
            for name, lc in ablation_configs(cfg.lines).items():
                det = detector(replace(cfg, lines=lc))
                for k, v in crdld(data, det, None, split, oracle).items():
                    figs.add(k, v, method=f"ablation_{name}")
    if "tracking" in parts and sim_frames > 0:
        for sky in SKIES:
            seq = simulate(sky, sim_frames, render_scale)
            det = detector(replace(cfg, track=True))
            for k, v in track(seq, det).items():
                figs.add(f"tracking_{k}", v, method=sky)
    figs.print(as_json)
    if overlays is not None:
        out = write_overlays(overlays, worst, worst_n)
        if not as_json:
            print(f"wrote {len(out)} overlays to {overlays}")
