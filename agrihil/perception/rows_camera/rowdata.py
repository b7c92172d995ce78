"""The labelled row images for training and evaluation: which files, which split, and each
one's centre-line mask.

- CRBD (``realdata/CRBD``, 320 × 240): the ``.crp`` comb x_k(y) = 160 + c(y) + k·d(y) (its
  README), drawn as centre lines; image rows where neighbouring rows are closer than
  ``MIN_SPACING_PX`` (the far field, where the comb collapses) are left unlabelled, i.e.
  ignored by the loss;
- CRDLD v2 / v1 (``label/<n>.jpg``, white centre lines on black, JPEG: threshold at 127).

The split is fixed and deterministic: per dataset, images sorted (CRBD by name, CRDLD by
number), position i (0-based) with ``i % HOLDOUT_EVERY == HOLDOUT_EVERY - 1`` is **held out**
(never trained on; the evaluation's images), the rest is the training split.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

HOLDOUT_EVERY = 4
CRDLD = ("CRDLDv2_test_subset", "CRDLDv1_rgbd_test_subset")
MIN_SPACING_PX = 6.0  # CRBD comb spacing (px at 320 wide) below which rows are not labelled
LINE_PX = 4  # centre-line width drawn at 320 wide (CRDLD's are ~6 px at 512)
IGNORE = 255  # label value the loss skips


@dataclass(frozen=True)
class LabelledImage:
    dataset: str  # "CRBD" | one of CRDLD
    image: Path
    label: Path  # .crp for CRBD, the mask image for CRDLD
    heldout: bool


def _split(paths: list[Path], dataset: str, labels: list[Path]) -> list[LabelledImage]:
    return [LabelledImage(dataset, p, lab, i % HOLDOUT_EVERY == HOLDOUT_EVERY - 1)
            for i, (p, lab) in enumerate(zip(paths, labels))]


def crbd_images(data: Path) -> list[LabelledImage]:
    root = data / "CRBD"
    imgs = sorted((p for p in (root / "images").iterdir()
                   if (root / "gt" / f"{p.stem}.crp").exists()), key=lambda p: p.stem)
    return _split(imgs, "CRBD", [root / "gt" / f"{p.stem}.crp" for p in imgs])


def crdld_images(data: Path) -> list[LabelledImage]:
    out = []
    for ds in CRDLD:
        imgs = sorted((data / ds / "image").glob("*.jpg"), key=lambda q: int(q.stem))
        out += _split(imgs, ds, [data / ds / "label" / p.name for p in imgs])
    return out


def all_images(data: Path) -> list[LabelledImage]:
    return crbd_images(data) + crdld_images(data)


def crbd_mask(gt: np.ndarray, width: int = 320, height: int = 240) -> np.ndarray:
    """CRBD's comb as a 0/1 centre-line mask (``IGNORE`` above the labelled image rows and
    where the comb is too dense to tell rows apart)."""
    n = len(gt)
    ys = np.arange(height - n, height)
    c, d = gt[:, 0], gt[:, 1]
    out = np.zeros((height, width), np.uint8)
    ok = d >= MIN_SPACING_PX
    out[: height - n] = IGNORE
    out[ys[~ok]] = IGNORE
    kmax = int(np.ceil(width / max(float(d[ok].min()) if ok.any() else 1.0, 1.0))) + 1
    for k in range(-kmax, kmax + 1):
        x = 160.0 + c + k * d
        pts = np.stack([x, ys], 1)[ok & (x > -LINE_PX) & (x < width + LINE_PX)]
        if len(pts) > 1:
            cv2.polylines(out, [np.round(pts).astype(np.int32)], False, 1, LINE_PX)
    return out


def label_mask(item: LabelledImage, width: int, height: int) -> np.ndarray:
    """The item's label as (height, width) uint8: 0 background, 1 centre line, ``IGNORE``."""
    if item.dataset == "CRBD":
        m = crbd_mask(np.loadtxt(item.label))
        return cv2.resize(m, (width, height), interpolation=cv2.INTER_NEAREST)
    lab = cv2.imread(str(item.label), cv2.IMREAD_GRAYSCALE)
    if lab is None:
        raise ValueError(f"{item.label}: unreadable label")
    # ~6 px lines at 512: area-resize keeps a thin line's coverage, a low threshold its width
    f = cv2.resize((lab > 127).astype(np.float32), (width, height), interpolation=cv2.INTER_AREA)
    return (f > 0.2).astype(np.uint8)


def thicken(label: np.ndarray, px: int) -> np.ndarray:
    """``label`` with its centre lines widened to about ``px`` pixels along each image row
    (a 1 × ``px`` dilation of the line class; ``IGNORE`` stays ignored). ``px`` ≤ 1:
    unchanged. A wider target is easier for a stride-4 decoder to hit; the line stage takes
    one mean x per image row and fragment, so a band widened along the image row fits the
    same line as its centre while neighbouring rows stay apart. The 160 × 128 training
    labels through the line stage (all CRDLD images): 98.3 % as drawn, 98.1 % at 3 px,
    95.0 % at 5 px; a ``px`` × ``px`` dilation instead: 93.6 % at 3, 80.8 % at 5 (it also
    lengthens the lines and thickens near-horizontal ones across the image rows)."""
    if px <= 1:
        return label
    line = cv2.dilate((label == 1).astype(np.uint8), np.ones((1, px), np.uint8)) > 0
    out = label.copy()
    out[line & (label != IGNORE)] = 1
    return out


def read_rgb(path: Path) -> np.ndarray | None:
    bgr = cv2.imread(str(path), cv2.IMREAD_COLOR)
    return None if bgr is None else cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB)


def line_mask(rows: list[tuple[tuple[float, float], tuple[float, float]]], width: int,
              height: int, top_frac: float = 0.2) -> np.ndarray:
    """A mask of straight image rows (bottom point, unit direction towards the top), as the
    simulator's ``/truth/<camera>/rows`` gives them; the top ``top_frac`` of the image (where
    rows run together toward the vanishing point) is ``IGNORE``."""
    s = 320.0 / width
    out = np.zeros((height, width), np.uint8)
    for (u, v), (du, dv) in rows:
        if dv >= -1e-6:
            continue
        t = (v - top_frac * height) / -dv
        cv2.line(out, (int(round(u)), int(round(v))),
                 (int(round(u + t * du)), int(round(top_frac * height))), 1,
                 max(1, int(round(LINE_PX / s))))
    out[: int(top_frac * height)] = IGNORE
    return out
