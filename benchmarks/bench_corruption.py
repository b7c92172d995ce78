"""Bit errors on the serial links (issue 19's "1 in 1000 bytes corrupted on every serial link"):
how many Hokuyo scans survive the wire, side by side with the (1 − p)^bytes a whole-reply
drop predicts, and the rice weeder's closed-loop figures with corruption on each set of
serial links against the clean run.

    python benchmarks/bench_corruption.py [--rate 1e-3] [--duration 10]

A SCIP MD reply of the URG-04LX is 2137 bytes. Dropped whole on any corrupted byte (the 6-bit
line checksum plus SCIP's 0x30–0x6F character range), only (1 − p)^2137 ≈ 12 % of scans would
arrive at 1e-3; the driver blanks a bad 64-character data line's steps instead, cuts a reply of
the request's length into lines by position (a flipped LF) and repairs the echo or status of
the request it sent (the ``scip`` module doc), so the scan rate column is well above the
whole-reply column.

Measured here (2 cores at load ~15, 10 s closed loop; lateral offset in cm):

    byte error rate  scans/s  (1-p)^bytes·10
            0.0e+00    10.00           10.00
            3.3e-04     9.92            4.90   (before the LF/echo/status repairs: 9.60)
            1.0e-03     8.23            1.18   (before them: 7.70; before block blanking: 1.12)

At 1e-3 (offline, 3000 replies) 80.0 % of scans were published, 84.0 % with the repairs; with
any number of bad blocks kept it would be 99.0 %, but the LiDAR rows pay for those scans (see
``scip.MAX_BAD_BLOCK_RATIO``). The closed-loop table below predates the repairs; the 12 s run
with all three links corrupted now gives RMS 1.11 / p95 1.71 cm against clean 1.15 / 1.67
(``hil_tests/test_closed_loop_rows.py``).

    links                  RMS   p95   max   driven  safety
    clean                  1.62  2.19  2.20  2.51 m  active throughout
    ahrs+gnss              1.47  1.83  1.84  2.51 m  active throughout
    front_lidar            1.07  1.48  1.50  2.31 m  active throughout
    front_lidar+ahrs+gnss  0.74  1.21  1.22  2.31 m  active throughout

Before the LiDAR row detector's start-up lane lock (lanelock branch) the corrupted runs gave
8.75 / 14.51 / 15.19 cm (front_lidar) against 1.36 / 1.89 / 1.91 clean, and a clean run with
the URG streaming every other scan (``interval: 1``, 5 Hz) 7.50 / 13.96 / 14.97 cm: not the
data (open loop the estimates with and without 1e-3 corruption agree within 0.5 cm frame by
frame) but, as far as measured, the detector's start-up lane lock: a line fitted along the
scan lines of the standing weeder and points placed with untrusted poses, which made the lane
depend on the timing of the first scans. With that fixed (and the predicted pose, Drive
sending at once) the 5 Hz run gives 1.28 / 1.99 cm
(``benchmarks/bench_lane_lock.py --interval 1 --delays 0``).
"""

from __future__ import annotations

import argparse
import logging
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path[:0] = [str(ROOT), str(ROOT / "hil_tests")]

import numpy as np  # noqa: E402
from closed_loop_fixtures import closed_loop, corrupted, paddy, paddy_weeder  # noqa: E402
from test_hokuyo import _run_lockstep  # noqa: E402  (the driver-emulator pair the tests run)

from agrihil.drivers.hokuyo import scip  # noqa: E402

URG = scip.MODELS["URG-04LX"]
SERIAL = ("front_lidar", "ahrs", "gnss")


def scan_rate(rate: float, seconds: float = 60.0) -> tuple[float, dict[str, int]]:
    """Scans per second the driver publishes from its emulator at a byte error rate."""
    drv, _, got = _run_lockstep(seconds, faults={"corrupt_rate": rate})
    return len(got) / seconds, dict(drv.errors)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rate", type=float, default=1e-3, help="probability per byte of a bit error")
    ap.add_argument("--duration", type=float, default=10.0, help="closed-loop field time, s")
    a = ap.parse_args()
    logging.disable(logging.WARNING)
    reply = len(scip.encode_scan(scip.ScanRequest("MD", URG.amin, URG.amax, 1), "99", 0,
                                 np.zeros(URG.amax - URG.amin + 1)))
    print(f"URG-04LX MD reply: {reply} bytes")
    print(f"{'byte error rate':>16} {'scans/s':>8} {'(1-p)^bytes·10':>15}  driver errors")
    for rate in (0.0, a.rate / 3, a.rate):
        hz, errs = scan_rate(rate)
        print(f"{rate:>16.1e} {hz:>8.2f} {10 * (1 - rate) ** reply:>15.2f}  {errs}")
    print(f"\nrice weeder, LiDAR rows, {a.duration:g} s, corruption {a.rate:g} per byte")
    print(f"{'links':>28} {'RMS cm':>7} {'p95 cm':>7} {'max cm':>7} {'driven m':>9}  last safety "
          "state")
    for links in ((), ("ahrs", "gnss"), ("front_lidar",), SERIAL):
        with tempfile.TemporaryDirectory() as tmp:
            t0 = time.perf_counter()
            f = closed_loop(Path(tmp) / "run", paddy(Path(tmp)),
                            corrupted(paddy_weeder(), links, a.rate), a.duration)
            wall = time.perf_counter() - t0
        last = f["safety_events"][-1]
        print(f"{'+'.join(links) or 'clean':>28} {100 * f['lateral_offset_rms_m']:>7.2f} "
              f"{100 * f['lateral_offset_p95_m']:>7.2f} {100 * f['lateral_offset_max_m']:>7.2f} "
              f"{f['distance_driven_m']:>9.2f}  {last['state']} at {last['t_s']} s "
              f"({last['reason']}) [{wall:.0f} s wall]")


if __name__ == "__main__":
    main()
