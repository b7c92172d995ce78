"""Counts per row and how good they are (seed 002 §3.3): μNAE (eq. 4) and R², rows from the
surveyed (or simulated) row lines or, without them, from the counted plants themselves, and
the gaps along each row."""

from __future__ import annotations

import math

import numpy as np


def mu_nae(truth: list[int], predicted: list[int]) -> float:
    """Seed 002 eq. 4: μNAE = 1/I Σ |GTᵢ − Pᵢ| / GTᵢ over the I rows with GTᵢ > 0."""
    pairs = [(g, p) for g, p in zip(truth, predicted) if g > 0]
    if not pairs:
        return math.nan
    return float(np.mean([abs(g - p) / g for g, p in pairs]))


def r2(truth: list[int], predicted: list[int]) -> float:
    """R² of the linear model between truth and prediction (squared Pearson correlation, as
    seed 002 reads it: "explained … using a linear model"); NaN below two distinct rows."""
    g, p = np.asarray(truth, float), np.asarray(predicted, float)
    if len(g) < 2 or g.std() == 0 or p.std() == 0:
        return math.nan
    return float(np.corrcoef(g, p)[0, 1] ** 2)


def nearest_row(xy: np.ndarray, lines: dict[int, np.ndarray], max_m: float) -> np.ndarray:
    """Row id of each point (N, 2): the nearest row centre polyline within ``max_m``, else −1."""
    xy = np.asarray(xy, float).reshape(-1, 2)
    best = np.full(len(xy), np.inf)
    ids = np.full(len(xy), -1, int)
    for rid, pl in lines.items():
        a, b = pl[:-1, :2], pl[1:, :2]
        ab = b - a
        L = np.maximum((ab ** 2).sum(1), 1e-12)
        t = np.clip(((xy[:, None, :] - a[None]) * ab[None]).sum(2) / L[None], 0.0, 1.0)
        d = np.linalg.norm(xy[:, None, :] - (a[None] + t[..., None] * ab[None]), axis=2).min(1)
        closer = d < best
        best[closer], ids[closer] = d[closer], rid
    ids[best > max_m] = -1
    return ids


def cluster_rows(xy: np.ndarray, heading_rad: float, gap_m: float) -> tuple[np.ndarray, np.ndarray]:
    """Rows without row lines: plants sorted across the driving direction and split wherever
    two neighbours are more than ``gap_m`` apart. Returns (row ids 0.., lateral offsets)."""
    xy = np.asarray(xy, float).reshape(-1, 2)
    lateral = -math.sin(heading_rad) * xy[:, 0] + math.cos(heading_rad) * xy[:, 1]
    order = np.argsort(lateral)
    ids = np.zeros(len(xy), int)
    if len(xy):
        ids[order] = np.concatenate([[0], np.cumsum(np.diff(lateral[order]) > gap_m)])
    return ids, lateral


def gaps(along_m: np.ndarray, min_gap_m: float) -> list[tuple[float, float]]:
    """Stretches (start, end) along a row longer than ``min_gap_m`` with no counted plant."""
    s = np.sort(np.asarray(along_m, float))
    return [(float(a), float(b)) for a, b in zip(s[:-1], s[1:]) if b - a > min_gap_m]
