"""The PNG report of one calibration: every per-scan (per-frame, per-sample) series the method
produced, one panel each, under a title with the verdict and the estimates."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from agrihil.calibration.verdict import Result


def write_png(result: Result, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    series = {k: np.asarray(v) for k, v in result.plot.items() if k != "t_s"}
    x = np.asarray(result.plot["t_s"]) if "t_s" in result.plot else None
    n = max(1, len(series))
    fig, axes = plt.subplots(n, 1, figsize=(8, 1.8 * n + 1.2), squeeze=False)
    for ax, (name, y) in zip(axes[:, 0], series.items()):
        xs = x if x is not None and len(x) == len(y) else np.arange(len(y))
        ax.plot(xs, y.astype(float), ".", ms=2)
        ax.set_ylabel(name, fontsize=8)
        ax.grid(alpha=0.3)
    axes[-1, 0].set_xlabel("time, s" if x is not None else "scan line / frame")
    est = ", ".join(f"{k} {v:.4g}" for k, v in result.estimates.items() if not k.endswith("_count"))
    verdict = "PASS" if result.passed else "FAIL: " + ", ".join(
        f"{c.name} {c.value:.3g} > {c.limit:g}" for c in result.checks if not c.ok)
    fig.suptitle(f"{result.command} {result.device}: {verdict}\n{est}", fontsize=8)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=80)
    plt.close(fig)
