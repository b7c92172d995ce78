"""Disk and CPU budget of a recording per hour, for each example vehicle at its configured
rates: ``agrihil record --emulate sim:SCENARIO --duration S`` of each config, scaled to an hour.

- ``disk_per_hour_mb``: the recording's size (MCAP parts, zstd as configured, raw wire
  traffic included) per second of vehicle time, times 3600. Simulated camera images compress
  better than real ones (flat textures), so a camera vehicle's real figure is higher.
- ``cpu_per_vehicle_s_pct``: CPU seconds (user + system) of the whole run per second of
  vehicle time. This run also renders the simulated world and runs the emulators, so it is an
  upper bound of what recording costs on the vehicle.

    python benchmarks/bench_field_budget.py [--seconds 10] [--json]
"""

from __future__ import annotations

import argparse
import resource
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from agrihil.figures import Figures  # noqa: E402

RUNS = {"strawberry_robot": "strawberry", "rice_weeder": "rice-paddy",
        "follower_tractor": "leader-straight"}


def _cpu_children() -> float:
    r = resource.getrusage(resource.RUSAGE_CHILDREN)
    return r.ru_utime + r.ru_stime


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--seconds", type=float, default=10.0)
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args()
    fig = Figures("bench field budget", inputs={"seconds": args.seconds})
    for config, scenario in RUNS.items():
        with tempfile.TemporaryDirectory() as tmp:
            out = Path(tmp) / "run"
            before = _cpu_children()
            subprocess.run([sys.executable, "-m", "agrihil", "record", "--config",
                            str(ROOT / "configs" / f"{config}.yaml"), "--out", str(out),
                            "--emulate", f"sim:{scenario}", "--duration", str(args.seconds)],
                           cwd=ROOT, check=True, capture_output=True)
            cpu = _cpu_children() - before
            size = sum(f.stat().st_size for f in out.rglob("*") if f.is_file())
        fig.add("disk_per_hour_mb", round(size / 1e6 / args.seconds * 3600, 1), method=config)
        fig.add("cpu_per_vehicle_s_pct", round(100 * cpu / args.seconds, 1), method=config)
    fig.print(args.json)


if __name__ == "__main__":
    main()
