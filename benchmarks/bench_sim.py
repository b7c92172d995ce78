"""Simulation speed as a multiple of real time, per built-in scenario, with all sensors on.

For every built-in scenario (and its default vehicle: every LiDAR, AHRS, GNSS and camera of
that config), a lockstep run of ``--seconds`` of field time goes through the whole wire path
(simulator → emulator → bytes → driver → bus, plus ground truth; motion scripted, nothing
recorded), and the figures are:

- ``realtime_x``: field seconds per wall second of the run (> 1: faster than real time);
- ``cpu_realtime_x``: the same per CPU second of this process (the machine may be shared);
- per sensor, CPU of its emulator per sample: ``<device>_ms_per_sample_ms`` (rendering by the
  simulator plus encoding on the wire; the camera has no wire);
- ``build_s``: building the world (meshes, BVH) and the graph.

Reference: 1.0 x is real time — what a HIL run on the wall clock needs; a 30 fps camera has
33 ms per frame. The camera renders at the perception resolution (the stereo pair's
640x400) unless ``--render-scale`` gives a fraction of its colour resolution (1 = 1280x720);
``camera_pixels_count`` says which. The machine may be shared: the ``*_ms`` figures are CPU
time of this process (all its threads, the rasteriser's included), wall time is in
``realtime_x``.

With ``--camera`` it times the camera source alone, frame by frame, at the perception
resolution (640x400) and the full colour resolution (1280x720) side by side, CPU ms per frame
(``time.process_time``: this process's threads, llvmpipe's included — the machine is shared,
so wall time says little) split into where it goes: ``render_ms`` (rasteriser: shadow,
geometry and shading passes, read-back), ``stereo_ms`` (contrast, left/right occlusion, the
disparity model), ``optics_ms`` (motion blur, lens warp: 0 unless the scenario turns them
on), ``truth_ms`` (labels, instances, visible plants, image rows, leader boxes) and
``frame_ms`` (all of ``CameraSource.sample``; the rest is per-frame Python). The camera
source does its CPU work while llvmpipe's threads draw (``Rasteriser.draw_geometry`` /
``draw_colour`` return at once), so without ``--passes`` the sections' CPU includes the
rasteriser's threads working beside them: only ``frame_ms`` and the wall figures are clean
there; ``--passes`` finishes every pass before the next step (no overlap: per-pass and
per-section figures apart, the frame dearer).

    python benchmarks/bench_sim.py [--seconds 5] [--render-scale 1.0] [--only strawberry] [--json]
    python benchmarks/bench_sim.py --camera [--frames 20] [--only maize] [--json]
    python benchmarks/bench_sim.py --camera --only maize --fine-ground --lp-threads 0 --lp-threads 2
    python benchmarks/bench_sim.py --camera --only leader-straight --ground-tol 5e-4 --passes
    python benchmarks/bench_sim.py --camera --only maize --shade-step 1 --passes

``frame_min_ms`` is the cheapest frame (the least disturbed on a shared machine);
``frame_wall_ms`` the wall time per frame next to the CPU time (llvmpipe's threads can make
it shorter on an idle machine; on a loaded one waiting makes it longer);
``--fine-ground`` adds the camera drawing the LiDAR's full ground mesh (before the camera
got its coarse ground, ``World.camera_mesh``), ``--ground-tol M`` the coarse ground at another
tolerance, ``--lp-threads N`` a child process with llvmpipe at N raster threads
(``LP_NUM_THREADS``; 0 = all in the calling thread). ``--shade-step 1`` adds the camera shading every pixel (the default shades every second
pixel of each axis and upsamples along the surface ids). ``--passes`` adds each GL pass's CPU
and wall ms (``shadow_pass``, ``geometry_pass``, ``shading_pass``, ``finish_pass``,
``readback``), timed
between two ``glFinish`` (which costs the frame the overlap of the passes).
"""

from __future__ import annotations

import argparse
import collections
import json
import os
import subprocess
import logging
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # this checkout's agrihil

from agrihil import runtime as runtime_mod  # noqa: E402
from agrihil.config import load_vehicle  # noqa: E402
from agrihil.figures import Figures  # noqa: E402
from agrihil.sim.run import build_simulation  # noqa: E402
from agrihil.sim.scenario import builtin_names, load_scenario  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]


class _OwnerClock:
    """CPU time per component owner, by wrapping the scheduler's dispatch."""

    def __init__(self) -> None:
        self.cpu: collections.Counter[str] = collections.Counter()
        self._orig = runtime_mod.Scheduler._dispatch
        clock = self

        def dispatch(sched: runtime_mod.Scheduler, h: runtime_mod.Handle) -> None:
            t = time.process_time()
            clock._orig(sched, h)
            clock.cpu[h.owner] += time.process_time() - t

        runtime_mod.Scheduler._dispatch = dispatch  # type: ignore[method-assign]

    def restore(self) -> None:
        runtime_mod.Scheduler._dispatch = self._orig  # type: ignore[method-assign]


def bench(name: str, seconds: float, render_scale: float | None) -> dict[str, float]:
    sc = load_scenario(name)
    cfg = load_vehicle(ROOT / "configs" / f"{sc.vehicle}.yaml")
    t0 = time.perf_counter()
    sim = build_simulation(sc, cfg, motion="script", render_scale=render_scale)
    sim.rt.start()
    build = time.perf_counter() - t0
    owners = _OwnerClock()
    w0, c0 = time.perf_counter(), time.process_time()
    try:
        sim.rt.run_for(seconds)
    finally:
        wall, cpu = time.perf_counter() - w0, time.process_time() - c0
        owners.restore()
        sim.rt.stop()
    out = {"realtime_x": seconds / wall, "cpu_realtime_x": seconds / cpu, "build_s": build,
           "handler_errors_count": sim.rt.scheduler.error_count}
    for dev, src in sim.sources.items():
        n = max(1, len(getattr(src, "stamps", [])))
        owner = f"{dev}/emulator" if f"{dev}/emulator" in owners.cpu else dev  # camera: itself
        out[f"{dev}_ms_per_sample_ms"] = 1000 * owners.cpu.get(owner, 0.0) / n
        intr = getattr(src, "intr", None)
        if intr is not None:
            out["camera_pixels_count"] = intr.width * intr.height
    return out


class _Sections:
    """CPU time inside named functions (patched for the run, restored after)."""

    def __init__(self, targets: dict[str, list[tuple[object, str]]]) -> None:
        self.cpu: collections.Counter[str] = collections.Counter()
        self.active: set[str] = set()
        self._orig: list[tuple[object, str, object]] = []
        for section, funcs in targets.items():
            for owner, attr in funcs:
                self._wrap(section, owner, attr)

    def _wrap(self, section: str, owner: object, attr: str) -> None:
        orig = getattr(owner, attr)
        cpu, active = self.cpu, self.active

        def timed(*a, **k):  # noqa: ANN002, ANN003, ANN202
            if section in active:  # nested in the same section: counted by the outer call
                return orig(*a, **k)
            active.add(section)
            t = time.process_time()
            try:
                return orig(*a, **k)
            finally:
                cpu[section] += time.process_time() - t
                active.discard(section)

        self._orig.append((owner, attr, orig))
        setattr(owner, attr, timed)

    def restore(self) -> None:
        for owner, attr, orig in reversed(self._orig):
            setattr(owner, attr, orig)


class _Passes:
    """CPU and wall ms of each rasteriser pass, with ``glFinish`` before and after it: llvmpipe
    queues draws and drops a full-screen one that a later opaque draw overwrites, so a pass
    timed without finishing reads 2–3× too cheap (the timing trap of issue 14's note)."""

    PASSES = {"shadow_pass": ("_depth_pass",), "geometry_pass": ("_geometry_pass",),
              "shading_pass": ("_shade",), "finish_pass": ("_finish",),
              "readback": ("read_geometry", "read_colour")}

    def __init__(self) -> None:
        from agrihil.sim import raster

        self.cpu: collections.Counter[str] = collections.Counter()
        self.wall: collections.Counter[str] = collections.Counter()
        self._orig = {attr: getattr(raster.Rasteriser, attr)
                      for attrs in self.PASSES.values() for attr in attrs}
        for name, attrs in self.PASSES.items():
            for attr in attrs:
                setattr(raster.Rasteriser, attr, self._timed(name, self._orig[attr]))

    def _timed(self, name: str, orig):  # noqa: ANN001, ANN202
        cpu, wall = self.cpu, self.wall

        def timed(r, *a, **k):  # noqa: ANN001, ANN002, ANN003, ANN202
            r.ctx.finish()
            t, w = time.process_time(), time.perf_counter()
            out = orig(r, *a, **k)
            r.ctx.finish()
            cpu[name] += time.process_time() - t
            wall[name] += time.perf_counter() - w
            return out
        return timed

    def restore(self) -> None:
        from agrihil.sim import raster

        for attr, orig in self._orig.items():
            setattr(raster.Rasteriser, attr, orig)


def bench_camera(name: str, frames: int, render_scale: float | None,
                 fine_ground: bool = False, passes: bool = False,
                 ground_tol_m: float | None = None, shade_step: int | None = None
                 ) -> dict[str, float]:
    """CPU ms per frame of the scenario's camera source, by section; ``fine_ground``: draw
    the LiDAR's full ground mesh instead of the camera's coarse one (the step before);
    ``shade_step``: the camera's shading step instead of the scenario's."""
    from agrihil.sim import optics, raster, sensors, stereo

    sc = load_scenario(name)
    if shade_step is not None:
        cam_model = sc.sensors.camera.model_copy(update={"shade_step": shade_step})
        sc = sc.model_copy(update={"sensors": sc.sensors.model_copy(update={"camera": cam_model})})
    cfg = load_vehicle(ROOT / "configs" / f"{sc.vehicle}.yaml")
    sim = build_simulation(sc, cfg, motion="script", render_scale=render_scale)
    if fine_ground:
        sim.world.camera_mesh = lambda: sim.world.mesh  # type: ignore[method-assign]
    elif ground_tol_m is not None:
        coarse = sim.world.camera_mesh
        sim.world.camera_mesh = lambda: coarse(ground_tol_m)  # type: ignore[method-assign]
    cam = next(s for s in sim.sources.values() if isinstance(s, sensors.CameraSource))
    cam.sample(int(0.5e9))  # the GL context, the field's upload and the shaders' JIT
    sections = {
        "render_ms": [(raster.Rasteriser, m) for m in ("render", "draw_geometry", "read_geometry",
                                                        "draw_colour", "read_colour")],
        "stereo_ms": [(sensors, "local_contrast"), (sensors, "occluded"),
                      (stereo.StereoModel, "measure")],
        "optics_ms": [(sensors, "motion_blur"), (optics.LensWarp, "colour"),
                      (optics.LensWarp, "depth"), (optics.LensWarp, "nearest")],
        "truth_ms": [(sensors.CameraSource, "_publish_frame_truth")],
        "frame_ms": [(sensors.CameraSource, "sample")]}
    sec = _Sections(sections)
    gl = _Passes() if passes else None
    per_frame, per_wall = [], []
    try:
        for k in range(frames):
            t, w = time.process_time(), time.perf_counter()
            cam.sample(int((1.0 + k / 30) * 1e9))  # 30 fps of field time
            per_frame.append(time.process_time() - t)
            per_wall.append(time.perf_counter() - w)
    finally:
        sec.restore()
        if gl is not None:
            gl.restore()
    out = {k: 1000 * sec.cpu[k] / frames for k in sections}
    out["frame_min_ms"] = 1000 * min(per_frame)  # the least disturbed frame on a shared machine
    out["frame_wall_ms"] = 1000 * sum(per_wall) / frames  # llvmpipe's threads overlap: wall < CPU
    out["frame_wall_min_ms"] = 1000 * min(per_wall)
    if gl is not None:
        for k in gl.PASSES:
            out[f"{k}_ms"] = 1000 * gl.cpu[k] / frames
            out[f"{k}_wall_ms"] = 1000 * gl.wall[k] / frames
    out["camera_pixels_count"] = cam.intr.width * cam.intr.height
    return out


def _camera_child(name: str, frames: int, lp_threads: int) -> dict[str, float]:
    """``--camera`` figures of one scenario at 640x400 from a child process whose llvmpipe
    runs ``lp_threads`` raster threads (0: everything in the calling thread)."""
    env = {**os.environ, "LP_NUM_THREADS": str(lp_threads)}
    out = subprocess.run([sys.executable, __file__, "--camera", "--only", name, "--frames",
                          str(frames), "--json", "--child"], env=env, check=True,
                         capture_output=True, text=True).stdout
    return json.loads(out)["by_method"][f"{name}_640x400"]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--seconds", type=float, default=5.0, help="field seconds per scenario")
    ap.add_argument("--render-scale", type=float, default=None,
                    help="fraction of the colour resolution (default: perception resolution)")
    ap.add_argument("--only", action="append", help="scenario name (repeatable)")
    ap.add_argument("--camera", action="store_true",
                    help="time the camera source alone at 640x400 and 1280x720, by section")
    ap.add_argument("--frames", type=int, default=20, help="--camera: frames per resolution")
    ap.add_argument("--fine-ground", action="store_true",
                    help="--camera: also with the LiDAR's full ground mesh (the step before)")
    ap.add_argument("--lp-threads", type=int, action="append",
                    help="--camera: also with llvmpipe at this many threads (repeatable)")
    ap.add_argument("--ground-tol", type=float, action="append",
                    help="--camera: also with the camera's ground blocks within this many metres "
                         "(repeatable; default World.GROUND_TOL_M)")
    ap.add_argument("--shade-step", type=int, action="append",
                    help="--camera: also with colour shaded at every N-th pixel (1: every pixel; "
                         "repeatable; default the scenario's, 2)")
    ap.add_argument("--passes", action="store_true",
                    help="--camera: time each GL pass (glFinish around it; slows the frame)")
    ap.add_argument("--child", action="store_true", help=argparse.SUPPRESS)
    ap.add_argument("--json", action="store_true")
    a = ap.parse_args()
    logging.getLogger("canopen").setLevel(logging.WARNING)
    if a.camera:
        figs = Figures("bench_sim_camera", inputs={"frames": a.frames, "cpu": "time.process_time",
                                                   "LP_NUM_THREADS": os.environ.get("LP_NUM_THREADS")})
        one_size = a.fine_ground or a.lp_threads or a.child or a.ground_tol or a.shade_step
        sizes = (("640x400", None),) if one_size else (
            ("640x400", None), ("1280x720", 1.0))
        for name in a.only or ["maize", "leader-straight"]:
            for label, scale in sizes:
                for k, v in bench_camera(name, a.frames, scale, passes=a.passes).items():
                    figs.add(k, round(v, 2), method=f"{name}_{label}")
                for tol in a.ground_tol or []:  # other ground tolerances, side by side
                    for k, v in bench_camera(name, a.frames, scale, passes=a.passes,
                                             ground_tol_m=tol).items():
                        figs.add(k, round(v, 2), method=f"{name}_{label}_ground_tol_{tol:g}")
                for st in a.shade_step or []:  # shading steps side by side
                    for k, v in bench_camera(name, a.frames, scale, passes=a.passes,
                                             shade_step=st).items():
                        figs.add(k, round(v, 2), method=f"{name}_{label}_shade_step_{st}")
                if a.fine_ground:  # the step before the camera's coarse ground
                    for k, v in bench_camera(name, a.frames, scale, fine_ground=True).items():
                        figs.add(k, round(v, 2), method=f"{name}_{label}_fine_ground")
                for n in a.lp_threads or []:  # llvmpipe reads its thread count at start: a child each
                    for k, v in _camera_child(name, a.frames, n).items():
                        figs.add(k, v, method=f"{name}_{label}_lp{n}")
        figs.print(a.json)
        return
    figs = Figures("bench_sim", inputs={"seconds": a.seconds, "render_scale": a.render_scale,
                                        "reference": "1.0 x = real time"})
    for name in a.only or builtin_names():
        for k, v in bench(name, a.seconds, a.render_scale).items():
            figs.add(k, round(v, 3), method=name)
    figs.print(a.json)


if __name__ == "__main__":
    main()
