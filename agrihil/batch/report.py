"""A batch's results as ``batch.json`` (DESIGN "Figures"), ``batch.csv``, and a comparison of
two batches — the table a reviewer reads before merging a change.

``batch.json``: ``figures`` holds the batch's own (tasks, failures, wall time, speed-up
against running the tasks one after another, Ray's overhead per task); ``by_method`` one entry
per group (scenario, or pipeline for replays) with ``mean_<figure>``, ``p95_<figure>`` and
``worst_<figure>`` over its runs for every top-level figure of the runs' summaries, plus the
worst run's seed (``worst_seed_<figure>_count``); ``runs`` every run with its inputs, status,
error and figures. Wall-clock figures (``wall_time_s``, ``realtime_factor_x`` …) are left out
of the per-run comparison since they differ from run to run by nature.
"""

from __future__ import annotations

import csv
import json
import math
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from agrihil.batch.runner import TaskResult
from agrihil.figures import Figures

# measured on the wall clock: never equal twice, so not part of "same batch, same summaries"
WALL_CLOCK_FIGURES = frozenset({"wall_time_s", "build_time_s", "realtime_factor_x",
                                "speed_up_x"})
# a figure whose name holds one of these is better when higher; any other, when lower
_HIGHER_IS_BETTER = ("realtime_factor", "speed_up", "_fps", "rate_hz", "written", "detected",
                     "detection_rate", "accuracy", "mota", "motp", "idf1", "r2", "valid",
                     "samples_used", "output_messages", "distance_driven")


def higher_is_better(name: str) -> bool:
    return any(k in name for k in _HIGHER_IS_BETTER)


def comparable(summary: dict[str, Any]) -> dict[str, Any]:
    """A run's summary without its wall-clock figures: what a rerun must reproduce."""
    figs = {k: v for k, v in summary.get("figures", {}).items() if k not in WALL_CLOCK_FIGURES}
    by = {m: {k: v for k, v in f.items() if k not in WALL_CLOCK_FIGURES}
          for m, f in summary.get("by_method", {}).items()}
    return {"figures": figs, "by_method": by}


def _numbers(results: Sequence[TaskResult]) -> dict[str, list[tuple[float, TaskResult]]]:
    vals: dict[str, list[tuple[float, TaskResult]]] = {}
    for r in results:
        if not r.ok or r.summary is None:
            continue
        for k, v in r.summary.get("figures", {}).items():
            if isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v):
                vals.setdefault(k, []).append((float(v), r))
    return vals


def _seed(r: TaskResult) -> int | None:
    return getattr(r.task, "seed", None)


def aggregate(results: Sequence[TaskResult]) -> dict[str, Any]:
    """mean, p95 and worst (with its seed) of every numeric top-level figure of the runs."""
    out: dict[str, Any] = {"runs_count": len(results),
                           "failed_count": sum(not r.ok for r in results)}
    for name, pairs in sorted(_numbers(results).items()):
        xs = np.array([v for v, _ in pairs])
        worst_v, worst_r = (max if not higher_is_better(name) else min)(pairs, key=lambda p: p[0])
        out[f"mean_{name}"] = float(xs.mean())
        out[f"p95_{name}"] = float(np.percentile(xs, 95))
        out[f"worst_{name}"] = worst_v
        if _seed(worst_r) is not None:
            out[f"worst_seed_{name.rsplit('_', 1)[0]}_count"] = _seed(worst_r)
    return out


def batch_figures(command: str, inputs: dict[str, Any], results: Sequence[TaskResult],
                  wall_s: float, workers: int) -> Figures:
    figs = Figures(command, inputs=inputs)
    task_s = [r.task_wall_s for r in results if r.task_wall_s is not None]
    figs.add("tasks_count", len(results))
    figs.add("failed_count", sum(not r.ok for r in results))
    figs.add("retried_count", sum(r.attempts > 1 for r in results))
    figs.add("workers_count", workers)
    figs.add("wall_time_s", round(wall_s, 3))
    figs.add("serial_task_time_s", round(sum(task_s), 3))
    figs.add("speed_up_x", round(sum(task_s) / wall_s, 3) if wall_s > 0 else None)
    # what Ray adds per task beyond the runs themselves, if the workers were never idle
    if task_s:
        overhead = (wall_s * min(workers, len(results)) - sum(task_s)) / len(results)
        figs.add("ray_overhead_per_task_s", round(overhead, 3))
    groups: dict[str, list[TaskResult]] = {}
    for r in results:
        groups.setdefault(r.task.group, []).append(r)
    for g, rs in groups.items():
        for k, v in aggregate(rs).items():
            figs.add(k, v, method=g)
    return figs


def write(out: Path, figs: Figures, results: Sequence[TaskResult]) -> dict[str, Any]:
    """OUT/batch.json and OUT/batch.csv; returns the JSON object."""
    d = figs.to_dict()
    d["runs"] = [{**r.to_dict(), "summary": None,
                  "figures": (r.summary or {}).get("figures", {})} for r in results]
    out.mkdir(parents=True, exist_ok=True)
    (out / "batch.json").write_text(json.dumps(d, indent=2, default=str) + "\n")
    _write_csv(out / "batch.csv", results)
    return d


def _write_csv(path: Path, results: Sequence[TaskResult]) -> None:
    names = sorted({k for r in results for k in (r.summary or {}).get("figures", {})})
    with path.open("w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["group", "run", "seed", "ok", "attempts", "error", *names])
        for r in results:
            fig = (r.summary or {}).get("figures", {})
            w.writerow([r.task.group, r.task.label, _seed(r) if _seed(r) is not None else "",
                        r.ok, r.attempts, r.error or "", *(fig.get(n, "") for n in names)])


def compare(new: dict[str, Any], old: dict[str, Any]) -> list[dict[str, Any]]:
    """Per group and aggregate figure: old, new, and whether it got better or worse."""
    rows = []
    for group, figs in new.get("by_method", {}).items():
        before = old.get("by_method", {}).get(group, {})
        for name, v in figs.items():
            b = before.get(name)
            if not isinstance(v, (int, float)) or not isinstance(b, (int, float)) or v == b:
                continue
            if name.startswith("worst_seed_") or name in ("runs_count",):
                continue
            base = name.split("_", 1)[1] if name.startswith(("mean_", "p95_", "worst_")) else name
            better = (v > b) == higher_is_better(base)
            rows.append({"group": group, "figure": name, "before": b, "after": v,
                         "verdict": "better" if better else "worse"})
    return rows
