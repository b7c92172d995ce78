"""The field report of `agrihil monitor`: scores per method against truth (DESIGN.md
"Figures"), then ``plants.csv``, ``rows.csv``, ``map.png`` and ``summary.json``."""

from __future__ import annotations

import csv
import json
import math
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from agrihil.perception.monitoring.scores import cluster_rows, gaps, mu_nae, nearest_row, r2
from agrihil.perception.monitoring.tracker import CRITERIA, Tracklet


@dataclass
class Report:
    plants: list[dict[str, Any]] = field(default_factory=list)
    rows: list[dict[str, Any]] = field(default_factory=list)
    lines: dict[int, np.ndarray] = field(default_factory=dict)
    gap_segments: list[tuple[np.ndarray, np.ndarray]] = field(default_factory=list)


def _track_xy(t: Tracklet) -> np.ndarray:
    return np.median([d.world_xyz[:2] for d in t.detections], axis=0)


def _row_spacing(lines: dict[int, np.ndarray]) -> float:
    means = np.array([pl.mean(0) for pl in lines.values()])
    if len(means) < 2:
        return 1.0
    d = np.linalg.norm(means[:, None] - means[None], axis=2)
    return float(d[d > 0].min())


def _rows_of(xy: np.ndarray, lines: dict[int, np.ndarray], heading: float,
             row_gap: float) -> np.ndarray:
    if lines:
        return nearest_row(xy, lines, _row_spacing(lines) / 2)
    return cluster_rows(xy, heading, row_gap)[0]


def near_stamp(keys: Any, t_ns: int, tol_ns: int = 10_000_000) -> int | None:
    """The key nearest ``t_ns`` within ``tol_ns`` (the driver's stamp may differ from the
    simulator's exposure time by its clock sync)."""
    best = min(keys, key=lambda k: abs(k - t_ns), default=None)
    return best if best is not None and abs(best - t_ns) <= tol_ns else None


def _area_errors(tracks: list[Tracklet], areas: dict[int, dict[int, float]]) -> list[float]:
    out = []
    for t in tracks:
        for d in t.detections:
            if d.truth_id < 0:
                continue
            k = near_stamp(areas.keys(), d.stamp_ns)
            true = areas.get(k, {}).get(d.truth_id) if k is not None else None
            if true:
                out.append(100.0 * abs(d.area_m2 - true) / true)
    return out


def summarise(recording: Path, prefix: str, pose_topic: str, criterion: str,
              band: tuple[float, float], skip: int, counted: dict[str, list[Tracklet]],
              truth: Any, dets_by_frame: list[list[Any]], cost: dict[str, float],
              frames_seen: int, vehicle: Any, row_gap: float, gap_m: float,
              min_row_plants: int, min_views: int) -> tuple[Any, Report]:
    from agrihil.figures import Figures

    main = counted[criterion]
    all_dets = [d for fr in dets_by_frame for d in fr]
    heading = _heading(all_dets)
    figs = Figures("monitor", {"recording": str(recording), "camera": prefix, "pose": pose_topic,
                               "criterion": criterion, "depth_range_m": list(band),
                               "skip_frames": skip, "segmenter": "classical"})
    figs.add("frames_count", frames_seen)
    figs.add("frames_tracked_count", int(cost["frames"]))
    figs.add("detections_count", len(all_dets))
    figs.add("segment_track_mean_ms", 1e3 * cost["segment_track"] / max(cost["frames"], 1))
    figs.add("plants_counted_count", len(main))
    lines = truth.lines
    if truth.present:
        _score(figs, counted, truth, heading, row_gap, skip, min_row_plants, min_views)
        _subclass(figs, main, all_dets, truth)
    rep = _report(main, lines, heading, row_gap, gap_m, vehicle, dets_by_frame)
    figs.add("rows_count", len(rep.rows))
    figs.add("gaps_count", sum(r["gaps_count"] for r in rep.rows))
    return figs, rep


def _heading(dets: list[Any]) -> float:
    """Mean driving direction from the poses of the frames."""
    if not dets:
        return 0.0
    yaws = [math.atan2(d.world_base[1, 0], d.world_base[0, 0]) for d in dets]
    return math.atan2(float(np.mean(np.sin(yaws))), float(np.mean(np.cos(yaws))))


def _score(figs: Any, counted: dict[str, list[Tracklet]], truth: Any, heading: float,
           row_gap: float, skip: int, min_row_plants: int, min_views: int) -> None:
    ids = np.array([i for i, n in truth.views.items() if n >= min_views and truth.cls[i] == 1],
                   int)
    t_rows = _rows_of(truth.plants[ids, :2], truth.lines, heading, row_gap) if len(ids) else \
        np.zeros(0, int)
    rows = sorted(r for r in set(t_rows.tolist()) if r >= 0
                  and (t_rows == r).sum() >= min_row_plants)
    gt = [int((t_rows == r).sum()) for r in rows]
    figs.add("truth_rows_count", len(rows))
    figs.add("truth_plants_count", int(sum(gt)))
    for name, tracks in counted.items():
        crops = [t for t in tracks if t.majority("sub_class") == "crop"]
        pr = _rows_of(np.array([_track_xy(t) for t in crops]).reshape(-1, 2), truth.lines,
                      heading, row_gap)
        pred = [int((pr == r).sum()) for r in rows]
        base = next(c for c in sorted(CRITERIA, key=len, reverse=True) if name.startswith(c))
        tag = name[len(base):]
        tag = tag.replace(f"_skip{skip}", "_skip")
        figs.add(f"count_mu_nae{tag}_ratio", mu_nae(gt, pred), base)
        figs.add(f"count_r2{tag}_ratio", r2(gt, pred), base)
        figs.add(f"count{tag}_count", int(sum(pred)), base)
        if not tag:
            err = _area_errors(tracks, truth.areas)
            figs.add("area_median_error_pct", float(np.median(err)) if err else math.nan, base)
            figs.add("area_p90_error_pct", float(np.percentile(err, 90)) if err else math.nan,
                     base)


def _subclass(figs: Any, tracks: list[Tracklet], dets: list[Any], truth: Any) -> None:
    """Crop/weed calls against truth: per counted track of the main criterion (its decided
    class, what the report counts) and per mask (the segmenter's colour vote)."""
    figs.add("subclass_accuracy_ratio", subclass_accuracy(tracks, truth.cls))
    ok = [(d.instance.sub_class == "crop") == (truth.cls[d.truth_id] == 1)
          for d in dets if 0 <= d.truth_id < len(truth.cls)]
    figs.add("subclass_mask_accuracy_ratio", float(np.mean(ok)) if ok else math.nan)


def subclass_accuracy(tracks: list[Tracklet], truth_cls: np.ndarray) -> float:
    """Share of counted tracks over a true object (the one under most of their masks) whose
    sub-class says crop exactly when the object is a crop (class 1); NaN without any."""
    ok = []
    for t in tracks:
        ids = Counter(d.truth_id for d in t.detections if 0 <= d.truth_id < len(truth_cls))
        if ids:
            crop = truth_cls[ids.most_common(1)[0][0]] == 1
            ok.append((t.majority("sub_class") == "crop") == crop)
    return float(np.mean(ok)) if ok else math.nan


def _report(tracks: list[Tracklet], lines: dict[int, np.ndarray], heading: float,
            row_gap: float, gap_m: float, vehicle: Any,
            dets_by_frame: list[list[Any]]) -> Report:
    rep = Report(lines=lines)
    t0 = next((fr[0].stamp_ns for fr in dets_by_frame if fr), 0)
    xy = np.array([_track_xy(t) for t in tracks]).reshape(-1, 2)
    rows = _rows_of(xy, lines, heading, row_gap)
    proj = _projection(vehicle)
    along = np.cos(heading) * xy[:, 0] + np.sin(heading) * xy[:, 1]
    for t, p, r in zip(tracks, xy, rows):
        lat = lon = math.nan
        if proj is not None:
            lat, lon, _ = proj.to_geodetic(float(p[0]), float(p[1]), 0.0)
        rep.plants.append({
            "id": t.id, "row": int(r), "class": t.majority("super_class"),
            "sub_class": t.majority("sub_class"), "x_m": round(float(p[0]), 3),
            "y_m": round(float(p[1]), 3), "lat_deg": round(lat, 8), "lon_deg": round(lon, 8),
            "area_cm2": round(1e4 * float(np.median([d.area_m2 for d in t.detections])), 1),
            "first_seen_s": round((t.detections[0].stamp_ns - t0) / 1e9, 3),
            "last_seen_s": round((t.detections[-1].stamp_ns - t0) / 1e9, 3)})
    for r in sorted(set(rows.tolist())):
        sel = rows == r
        g = gaps(along[sel], gap_m)
        order = np.argsort(along[sel])
        pts, al = xy[sel][order], along[sel][order]
        for a, b in g:
            rep.gap_segments.append((pts[np.searchsorted(al, a)], pts[np.searchsorted(al, b)]))
        areas = [p["area_cm2"] for p, s in zip(rep.plants, sel) if s]
        rep.rows.append({"row": int(r), "count": int(sel.sum()),
                         "mean_area_cm2": round(float(np.mean(areas)), 1),
                         "gaps_count": len(g), "gap_total_m": round(sum(b - a for a, b in g), 3),
                         "gaps_m": ";".join(f"{a:.2f}-{b:.2f}" for a, b in g)})
    return rep


def _projection(vehicle: Any) -> Any:
    from agrihil.geodesy import LocalProjection

    if vehicle is None or vehicle.projection.origin_lat_deg is None:
        return None
    return LocalProjection(vehicle.projection)


def write_report(out: Path, figs: Any, rep: Report) -> None:
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    _csv(out / "plants.csv", rep.plants, ["id", "row", "class", "sub_class", "x_m", "y_m",
                                          "lat_deg", "lon_deg", "area_cm2", "first_seen_s",
                                          "last_seen_s"])
    _csv(out / "rows.csv", rep.rows, ["row", "count", "mean_area_cm2", "gaps_count",
                                      "gap_total_m", "gaps_m"])
    (out / "summary.json").write_text(json.dumps(figs.to_dict(), indent=2) + "\n")
    _map(out / "map.png", rep)


def _csv(path: Path, rows: list[dict[str, Any]], cols: list[str]) -> None:
    with open(path, "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=cols)
        w.writeheader()
        w.writerows(rows)


def _map(path: Path, rep: Report) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(8, 6), dpi=110)
    for pl in rep.lines.values():
        ax.plot(pl[:, 0], pl[:, 1], color="0.8", lw=0.8, zorder=1)
    if rep.plants:
        x = [p["x_m"] for p in rep.plants]
        y = [p["y_m"] for p in rep.plants]
        sc = ax.scatter(x, y, c=[p["area_cm2"] for p in rep.plants], cmap="viridis", s=18,
                        zorder=3)
        fig.colorbar(sc, ax=ax, label="visible area cm²")
        pad = 0.5
        ax.set_xlim(min(x) - pad, max(x) + pad)
        ax.set_ylim(min(y) - pad, max(y) + pad)
    for i, (a, b) in enumerate(rep.gap_segments):
        ax.plot([a[0], b[0]], [a[1], b[1]], color="red", lw=2.5, zorder=2,
                label="gap" if i == 0 else None)
    if rep.gap_segments:
        ax.legend(loc="upper right")
    ax.set_xlabel("x m (world, east)")
    ax.set_ylabel("y m (world, north)")
    ax.set_aspect("equal", adjustable="datalim")
    ax.set_title(f"{len(rep.plants)} plants in {len(rep.rows)} rows")
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)
