"""Peak memory and time of ``agrihil info --repair`` on a crashed recording of about 50 MB.

The recording: raw wire chunks of incompressible bytes (20 kB at 100 Hz, so the size on disk
is the size of the data) plus an IMU at 100 Hz, recorded in lockstep, then cut at 90 % of its
length and its metadata.yaml removed — what a power cut leaves. The repair runs in a fresh
process per tree (``--tree`` may be given several times, e.g. this tree and /work/main), and
the recording is made in a process of its own: Linux carries ``ru_maxrss`` across fork and
exec, so a big parent would show in the child's peak. ``base_rss_mb`` is the repair process
after its imports, ``peak_rss_mb`` its peak resident set size.

    python benchmarks/bench_repair.py [--mb 50] [--tree .] [--tree /work/main] [--json]
"""

from __future__ import annotations

import argparse
import json
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from agrihil.figures import Figures  # noqa: E402
from agrihil.logging.recorder import Recorder, WriterOptions  # noqa: E402
from agrihil.messages import ImuSample, RawChunk  # noqa: E402
from agrihil.runtime import Component, Runtime  # noqa: E402

REPAIR = """
import json, resource, sys, time
sys.path.insert(0, {tree!r})
from agrihil.logging import integrity
base = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
t0 = time.perf_counter()
res = integrity.repair({log!r})
print(json.dumps({{"wall_s": time.perf_counter() - t0,
                  "peak_rss_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024,
                  "base_rss_mb": base,
                  "messages": res[0]["recovered_messages_count"]}}))
"""


class Noise(Component):
    def on_start(self) -> None:
        self.rng = np.random.default_rng(0)
        self.k = 0
        self.every(0.01, self._tick)

    def _tick(self) -> None:
        t = self.now_ns()
        self.k += 1
        self.publish("/lidar/raw", RawChunk(t, "lidar", self.rng.bytes(20_000)))
        self.publish("/ahrs/imu", ImuSample(t, t, "ahrs", (1.0, 0.0, 0.0, 0.0), (0.0, 0.0, 0.01),
                                            (0.0, 0.0, 9.81)))


def make_crashed(out: Path, mb: float) -> Path:
    rt = Runtime("lockstep")
    rt.add(Recorder(out, options=WriterOptions(compression="none")))
    rt.add(Noise("noise"))
    rt.run_for(mb * 1e6 / 20_000 / 100)
    rt.stop()
    mcap = out / "part_000" / "part_000.mcap"
    blob = mcap.read_bytes()
    mcap.write_bytes(blob[: len(blob) * 9 // 10])
    (out / "part_000" / "metadata.yaml").unlink()
    return mcap


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--mb", type=float, default=50.0)
    ap.add_argument("--tree", action="append", help="source tree whose repair is measured")
    ap.add_argument("--json", action="store_true")
    ap.add_argument("--make", type=Path, help=argparse.SUPPRESS)  # the recording-making child
    a = ap.parse_args()
    if a.make:
        make_crashed(a.make, a.mb)
        return
    trees = a.tree or [str(ROOT)]
    tmp = Path(tempfile.mkdtemp(prefix="bench-repair-"))
    try:
        fig = Figures("bench_repair", inputs={"recording_mb": a.mb, "trees": trees})
        for tree in trees:
            log = tmp / f"run-{len(fig.by_method)}"
            subprocess.run([sys.executable, __file__, "--make", str(log), "--mb", str(a.mb)],
                           check=True)
            size = (log / "part_000" / "part_000.mcap").stat().st_size / 1e6
            r = subprocess.run([sys.executable, "-c", REPAIR.format(tree=tree, log=str(log))],
                               capture_output=True, text=True, check=True, cwd=tree)
            m = json.loads(r.stdout.strip().splitlines()[-1])
            fig.add("file_mb", round(size, 1), method=tree)
            fig.add("base_rss_mb", round(m["base_rss_mb"], 1), method=tree)
            fig.add("peak_rss_mb", round(m["peak_rss_mb"], 1), method=tree)
            fig.add("wall_time_s", round(m["wall_s"], 2), method=tree)
            fig.add("recovered_messages_count", m["messages"], method=tree)
        fig.print(a.json)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


if __name__ == "__main__":
    main()
