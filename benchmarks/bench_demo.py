"""What `agrihil demo` costs: CPU of the whole run, of its build, and per component.

The demo's own run (``run_recorded`` exactly as ``agrihil demo`` calls it: strawberry, the
perception resolution (640x400) unless ``--render-scale``, camera 5 fps, closed loop, run.mcap and run.rrd written) for ``--duration`` seconds
of field time, and the figures:

- ``cpu_s``: CPU of this process (all its threads: llvmpipe's, rerun's), from before the
  build to the recording closed (the modules this script imports first, agrihil.sim among
  them, are not in it: ``time agrihil demo`` counts ~2 s more); ``wall_s`` beside it (the
  machine may be shared);
- ``outside_dispatch_cpu_s``: the part spent outside the event loop's handlers (imports
  inside the run, building the world and the graph, closing the recording and run.rrd);
- per component (scheduler owner), CPU inside its handlers: ``<owner>_cpu_s``;
- the demo's KPIs, to show a speed change did not move them.

``--no-rrd`` runs without the rerun view, for what the view costs. Goal (issue 19): the demo
under a minute of CPU for its 60 s of field time.

    PYTHONPATH=. python benchmarks/bench_demo.py [--duration 60] [--render-scale 0.1] [--no-rrd]
        [--profile FILE.pstats] [--json]
"""

from __future__ import annotations

import argparse
import cProfile
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # this checkout's agrihil

from bench_sim import _OwnerClock  # noqa: E402

from agrihil.figures import Figures  # noqa: E402

KPIS = ("lateral_offset_p95_m", "lateral_offset_max_m", "lateral_offset_rms_m",
        "distance_driven_m")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--duration", type=float, default=60.0)
    ap.add_argument("--no-rrd", action="store_true")
    ap.add_argument("--render-scale", type=float, default=None,
                    help="camera render size as a fraction of the colour resolution (default: "
                         "the demo's, the perception resolution 640x400; 0.1 is 128x72)")
    ap.add_argument("--profile", type=Path, default=None,
                    help="also write a cProfile of the run there (pstats file)")
    ap.add_argument("--json", action="store_true")
    a = ap.parse_args()
    from agrihil.commands.sim_cmd import run_recorded

    owners = _OwnerClock()
    prof = cProfile.Profile() if a.profile else None
    w0, c0 = time.perf_counter(), time.process_time()
    if prof is not None:
        prof.enable()  # the main thread only: rerun's and llvmpipe's threads are not in it
    with tempfile.TemporaryDirectory() as tmp:
        run = run_recorded("strawberry", None, a.duration, Path(tmp) / "demo", motion="auto",
                           seed=None, render_scale=a.render_scale, command="demo", rrd=not a.no_rrd,
                           view=False, progress=False, fusion=True, control=True, camera_fps=5.0)
    cpu, wall = time.process_time() - c0, time.perf_counter() - w0
    if prof is not None:
        prof.disable()
        prof.dump_stats(a.profile)
    owners.restore()
    figs = Figures("bench_demo", inputs={"duration_s": a.duration, "rrd": not a.no_rrd,
                                         "render_scale": a.render_scale})
    figs.add("cpu_s", round(cpu, 2))
    figs.add("wall_s", round(wall, 2))
    figs.add("outside_dispatch_cpu_s", round(cpu - sum(owners.cpu.values()), 2))
    for owner, s in owners.cpu.most_common():
        figs.add(f"{owner.replace('/', '_').replace(':', '_')}_cpu_s", round(s, 2))
    for k in KPIS:
        figs.add(k, run.figures[k])
    figs.print(a.json)


if __name__ == "__main__":
    main()
