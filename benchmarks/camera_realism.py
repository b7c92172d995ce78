"""How close the simulated camera's pictures are to real crop-row photos: colour statistics
and a classical ExG row detector on simulated maize and rice frames next to the real images
in ``../shared/realdata/CRBD`` (maize and other row crops, 320×240) and
``../shared/realdata/CRDLDv2_test_subset`` (sugar beet and maize from a field robot).

Per image set, the figures are the median over images of:

- ``exg_mean_ratio``, ``exg_p90_ratio``: excess green 2g − r − b on chromaticities
  (r = R/(R+G+B), …), mean and 90th percentile;
- ``brightness_mean_ratio`` (grey 0..1) and ``saturation_mean_ratio`` (HSV S, 0..1);
- ``vegetation_pct``: pixels above the Otsu threshold of ExG;
- the ExG row detector (Otsu mask → column profile of the lower half → peaks):
  ``row_contrast_ratio`` = (peak − valley) / mean of the smoothed profile, and
  ``row_peaks_count``; a detector that works on real rows should see the same kind of
  profile on simulated ones.

It writes ``out/camera_realism/camera_realism.png``: sample images of every set side by side
(simulated and real), their ExG, brightness and saturation histograms, and each sample's
detector profile.

    python benchmarks/camera_realism.py [--frames 6] [--real 40] [--json]
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # this checkout's agrihil

from agrihil.config import load_vehicle  # noqa: E402
from agrihil.figures import Figures  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
REAL = ROOT.parent / "shared" / "realdata"
OUT = ROOT / "out" / "camera_realism"


def simulated(scenario: str, n: int) -> list[np.ndarray]:
    """``n`` RGB frames of a built-in scenario at the perception resolution, 2 s apart."""
    from agrihil.sim.run import build_simulation
    from agrihil.sim.scenario import load_scenario
    from agrihil.sim.sensors import CameraSource

    sc = load_scenario(scenario)
    cfg = load_vehicle(ROOT / "configs" / f"{sc.vehicle}.yaml")
    sim = build_simulation(sc, cfg, motion="script", render_scale=None)
    cam = next(s for s in sim.sources.values() if isinstance(s, CameraSource))
    frames = []
    for k in range(n * 4):  # every 4th frame, after the auto-exposure has settled
        f = cam.sample(int((1.0 + k * 0.5) * 1e9))
        if k % 4 == 3:
            frames.append(f.rgb)
    return frames


def real(folder: Path, n: int) -> list[np.ndarray]:
    import cv2

    files = sorted(p for p in folder.iterdir() if p.suffix.lower() in (".jpg", ".png"))
    step = max(1, len(files) // n)
    out = []
    for p in files[::step][:n]:
        img = cv2.imread(str(p), cv2.IMREAD_COLOR)
        if img is not None:
            out.append(img[..., ::-1].copy())
    return out


def exg(rgb: np.ndarray) -> np.ndarray:
    c = rgb.astype(np.float32)
    s = c.sum(2) + 1e-6
    r, g, b = c[..., 0] / s, c[..., 1] / s, c[..., 2] / s
    return 2 * g - r - b


def row_profile(rgb: np.ndarray) -> tuple[np.ndarray, float, int, float]:
    """The ExG row detector: Otsu vegetation mask, column sums of the lower half, smoothed;
    returns (profile, contrast, peaks, vegetation fraction)."""
    import cv2

    e = exg(rgb)
    e8 = np.clip((e + 1) * 127.5, 0, 255).astype(np.uint8)
    _, mask = cv2.threshold(e8, 0, 1, cv2.THRESH_BINARY + cv2.THRESH_OTSU)
    h, w = mask.shape
    prof = mask[h // 2:].sum(0).astype(float)
    k = max(3, w // 40) | 1
    prof = np.convolve(prof, np.ones(k) / k, mode="same")
    mean = prof.mean() + 1e-9
    contrast = float((np.percentile(prof, 95) - np.percentile(prof, 5)) / mean)
    inner = prof[1:-1]
    peaks = (inner > prof[:-2]) & (inner >= prof[2:]) & (inner > mean * 1.1)
    return prof / mean, contrast, int(peaks.sum()), float(mask.mean())


def stats(images: list[np.ndarray]) -> dict[str, float]:
    import cv2

    rows = []
    for img in images:
        e = exg(img)
        hsv = cv2.cvtColor(img, cv2.COLOR_RGB2HSV)
        _, contrast, peaks, veg = row_profile(img)
        rows.append({"exg_mean_ratio": float(e.mean()), "exg_p90_ratio": float(np.percentile(e, 90)),
                     "brightness_mean_ratio": float(img.mean() / 255),
                     "saturation_mean_ratio": float(hsv[..., 1].mean() / 255),
                     "vegetation_pct": 100 * veg, "row_contrast_ratio": contrast,
                     "row_peaks_count": peaks})
    return {k: float(np.median([r[k] for r in rows])) for k in rows[0]}


def figure(sets: dict[str, list[np.ndarray]], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import cv2
    import matplotlib.pyplot as plt

    names = list(sets)
    fig, ax = plt.subplots(len(names), 5, figsize=(22, 3.4 * len(names)))
    bins = {"ExG": np.linspace(-0.6, 0.8, 60), "brightness": np.linspace(0, 1, 50),
            "saturation": np.linspace(0, 1, 50)}
    for i, name in enumerate(names):
        imgs = sets[name]
        ax[i, 0].imshow(imgs[0])
        ax[i, 0].set_title(f"{name} ({len(imgs)} images)")
        ax[i, 0].axis("off")
        e = np.concatenate([exg(im).ravel()[::7] for im in imgs])
        b = np.concatenate([im.mean(2).ravel()[::7] / 255 for im in imgs])
        s = np.concatenate([cv2.cvtColor(im, cv2.COLOR_RGB2HSV)[..., 1].ravel()[::7] / 255
                            for im in imgs])
        for j, (label, v) in enumerate((("ExG", e), ("brightness", b), ("saturation", s))):
            ax[i, j + 1].hist(v, bins=bins[label], density=True, color=("g", "0.4", "m")[j])
            ax[i, j + 1].set_title(f"{name}: {label}")
        for im in imgs[:4]:
            prof, *_ = row_profile(im)
            ax[i, 4].plot(np.linspace(0, 1, len(prof)), prof, lw=1)
        ax[i, 4].set_title(f"{name}: ExG row profile (lower half)")
        ax[i, 4].set_xlabel("image column (fraction of width)")
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=70)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--frames", type=int, default=6, help="simulated frames per scenario")
    ap.add_argument("--real", type=int, default=40, help="real images per data set (at most)")
    ap.add_argument("--json", action="store_true")
    a = ap.parse_args()
    sets = {"sim maize": simulated("maize", a.frames), "sim rice": simulated("rice-paddy", a.frames),
            "real CRBD": real(REAL / "CRBD" / "images", a.real),
            "real CRDLDv2": real(REAL / "CRDLDv2_test_subset" / "image", a.real)}
    figs = Figures("camera_realism", inputs={"frames": a.frames, "real": a.real,
                                             "png": str(OUT / "camera_realism.png")})
    for name, imgs in sets.items():
        for k, v in stats(imgs).items():
            figs.add(k, round(v, 3), method=name.replace(" ", "_"))
    figure(sets, OUT / "camera_realism.png")
    figs.print(a.json)


if __name__ == "__main__":
    main()
