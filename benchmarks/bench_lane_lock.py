"""The LiDAR row detector's start-up lane lock over several start timings: the rice weeder's
closed loop (``hil_tests``' paddy run) with the GNSS receiver silent for D seconds before RTK
fixed, which moves the moment fusion's pose becomes trusted against the scans and the start of
the motion. A lane lock that depends on luck shows as a run with a wheel on a row.

    PYTHONPATH=. python benchmarks/bench_lane_lock.py [--delays 0,0.25,0.5,1] [--interval 0]

``--interval 1``: the URG streams every other scan (5 Hz), the case of bench_corruption.py.

Measured here (2 cores at load ~12, 12 s + D; lateral offset RMS / p95 cm, wheel clearance cm):

    delay   before (main b65692e)      after (lane lock + predicted pose + Drive at once)
    0       1.24  1.89  13.1          1.48  2.18  12.8
    0.25    7.88 14.09   0.0          0.59  0.95  14.0
    0.5     8.24 14.32   0.0          1.19  1.63  13.3
    1.0     0.36  0.74  14.2          1.15  1.72  13.2
    0, 5 Hz 7.50 13.96   -            1.28  1.99  13.0   (--interval 1; before: bench_corruption)
    0.5, 5 Hz                         1.39  2.07  12.9
"""

from __future__ import annotations

import argparse
import logging
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path[:0] = [str(ROOT), str(ROOT / "hil_tests")]

from closed_loop_fixtures import closed_loop, event, paddy_weeder, scenario_file  # noqa: E402

from agrihil.config import Vehicle  # noqa: E402


def at_interval(v: Vehicle, interval: int) -> Vehicle:
    lidar = v.devices["front_lidar"]
    lidar = lidar.model_copy(update={"options": {**lidar.options, "interval": interval}})
    return v.model_copy(update={"devices": {**v.devices, "front_lidar": lidar}})


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--delays", default="0,0.25,0.5,1", help="GNSS silent for these s, comma-separated")
    ap.add_argument("--interval", type=int, default=0, help="URG scans skipped between two sent")
    a = ap.parse_args()
    logging.disable(logging.WARNING)
    v = at_interval(paddy_weeder(), a.interval) if a.interval else paddy_weeder()
    print(f"{'delay s':>7} {'RMS cm':>7} {'p95 cm':>7} {'clear cm':>8} {'driven m':>8}  active at")
    for delay in (float(d) for d in a.delays.split(",")):
        schedule = [{"from_s": 0.0, "quality": "rtk_fixed"}] if delay == 0 else \
            [{"from_s": 0.0, "quality": "none"}, {"from_s": delay, "quality": "rtk_fixed"}]
        with tempfile.TemporaryDirectory() as tmp:
            sc = scenario_file(Path(tmp), "rice-paddy", sensors={"gnss": {"schedule": schedule}})
            f = closed_loop(Path(tmp) / "run", sc, v, 12.0 + delay)
        act = event(f, "active")
        print(f"{delay:>7.2f} {100 * f['lateral_offset_rms_m']:>7.2f} {100 * f['lateral_offset_p95_m']:>7.2f} "
              f"{100 * f['wheel_row_clearance_min_m']:>8.1f} {f['distance_driven_m']:>8.2f}  "
              f"{act['t_s'] if act else 'never'}", flush=True)


if __name__ == "__main__":
    main()
