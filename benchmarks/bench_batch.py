"""Batch runs on Ray: a 2 × 4 sweep (2 scenarios × 4 seeds) with 1 and with 2 workers, side by
side with the same runs one after another in this process, Ray's overhead per task, and the
projected time to replay a season of recordings on a cluster from the per-task cost.

    python benchmarks/bench_batch.py [--duration 5] [--season-hours 200] [--cpus-per-node 2]
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from agrihil.batch import report  # noqa: E402
from agrihil.batch.runner import run_batch  # noqa: E402
from agrihil.batch.tasks import ReplayTask, SimTask, run_task  # noqa: E402
from agrihil.figures import Figures  # noqa: E402

SCENARIOS = ("maize", "rice-paddy")
SEEDS = 4


def _sweep(out: Path, duration: float) -> list[SimTask]:
    return [SimTask(sc, s, str(out / sc / str(s)), duration) for sc in SCENARIOS
            for s in range(SEEDS)]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--duration", type=float, default=5.0, help="field time per run, s")
    ap.add_argument("--season-hours", type=float, default=200.0)
    ap.add_argument("--cpus-per-node", type=int, default=2)
    a = ap.parse_args()
    figs = Figures("bench_batch", inputs={"scenarios": list(SCENARIOS), "seeds": SEEDS,
                                          "duration_s": a.duration})
    with tempfile.TemporaryDirectory() as tmp:
        root = Path(tmp)
        t0 = time.perf_counter()
        serial = [run_task(t) for t in _sweep(root / "serial", a.duration)]
        serial_s = time.perf_counter() - t0
        figs.add("wall_time_s", round(serial_s, 2), method="serial, in-process")
        for workers in (1, 2):
            t0 = time.perf_counter()
            results, cap = run_batch(_sweep(root / f"w{workers}", a.duration), workers=workers,
                                     progress=False)
            wall = time.perf_counter() - t0
            b = report.batch_figures("batch", {}, results, wall, cap).figures
            m = f"ray, {workers} worker{'s' * (workers > 1)}"
            figs.add("wall_time_s", round(wall, 2), method=m)
            figs.add("speed_up_x", round(serial_s / wall, 2), method=m)
            figs.add("ray_overhead_per_task_s", b.get("ray_overhead_per_task_s"), method=m)
            figs.add("failed_count", b["failed_count"], method=m)
        # per-task cost of re-evaluating a recording: replay one run of the sweep
        log = serial[0]["summary"]["inputs"]
        rec = root / "serial" / SCENARIOS[0] / "0"
        r = run_task(ReplayTask(str(rec), str(root / "replay")))
        speed_up = r["summary"]["figures"]["speed_up_x"]
    figs.add("replay_speed_up_per_core_x", speed_up)
    core_h = a.season_hours / speed_up
    figs.inputs["replayed"] = log["scenario"]
    figs.inputs["season_hours"] = a.season_hours
    for nodes in (1, 4, 16, 64):
        figs.add(f"season_on_{nodes}_nodes_s", round(core_h * 3600 / (nodes * a.cpus_per_node)))
    figs.print()
    for nodes in (1, 4, 16, 64):
        print(f"{a.season_hours:g} h of recordings on {nodes} node(s) × {a.cpus_per_node} CPUs: "
              f"{core_h / (nodes * a.cpus_per_node):.1f} h")


if __name__ == "__main__":
    main()
