"""End-to-end control latency: the last byte of a sensor frame → the CAN frame (RPDO) that
carries the command computed from it, per row source (LiDAR, grid map, camera rows) and for
leader following; and the stack's CPU share at real-time rates.

Method (lockstep closed loop, the same graph as ``agrihil demo``): a probe follows each row
estimate back to the sensor frame it came from (the newest one published with a stamp not
after the estimate's) and forward to the first ``/control/steering`` of source ``rows``, the
first ``/<drive>/command`` after that and the first host RPDO on the CAN bus after that. In
lockstep handlers take no virtual time, so that chain is the *scheduling* latency (timer
phases: Drive's 50 Hz tick, the motor driver's control cycle). The CPU the chain costs on
this machine is measured per handler (the thread's CPU time around every dispatch) and added: the
detector's own time frame by frame, the other stages' mean CPU per chain in the dispatches
between the frame's decode and its RPDO ("other"; a 50 Hz stage's work between two camera
frames is not on the camera's chain). Latency =
scheduling + compute ("lat" columns): pessimistic, since compute done while the chain waits
for a timer is counted on top of the wait, and the stages' mean counts their off-chain work.

"1-core" columns: the run's dispatches replayed in their order on one idle core, each
starting when due or when the one before it ends and costing its measured CPU (the
simulator's, the emulated nodes' — in lockstep they run inside the host's CAN send — and the
recorder's, whose live handler only queues, cost nothing). The chain's latency is from the
due time of the dispatch that decoded the frame to the end of the one that sent the RPDO:
waits, queueing behind other handlers and every handler in between included. The last
lines list, per chain, the CPU of the stack's dispatches in that span by owner.

CPU share: CPU time in the stack's handlers (drivers, fusion, perception, control,
recorder — not the simulator, its renderer or the emulators) per second of field time, in %
of one core. Goal (issue 19): p99 ≤ 20 ms; one LiDAR period is 100 ms.

    PYTHONPATH=. python benchmarks/bench_control_latency.py [--seconds 12]
"""

from __future__ import annotations

import argparse
import bisect
import json
import sys
import tempfile
import time
from collections import defaultdict
from pathlib import Path
from typing import Any

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "hil_tests"))

from closed_loop_fixtures import paddy, paddy_weeder  # noqa: E402

from agrihil.commands.sim_cmd import run_recorded  # noqa: E402
from agrihil.config import load_vehicle  # noqa: E402
from agrihil.drivers.canopen_motor.bus import CanPort  # noqa: E402
from agrihil.messages import CanFrame, Diagnostic, PoseEstimate  # noqa: E402


def camera_weeder() -> Any:
    """The rice weeder on camera rows alone (seed 000's detector), LiDAR and its pipelines off."""
    v = load_vehicle(ROOT / "configs" / "rice_weeder.yaml")
    devices = {n: d for n, d in v.devices.items() if n != "front_lidar"}
    return v.model_copy(update={"devices": devices, "pipelines": ["rows_camera"],
                                "control": v.control.model_copy(update={"row_source": "camera"})})

SIM_OWNERS = ("sim/", "truth", "kpi", "auto_arm", "rerun", "test", "", "camera")


class Probe:
    """Publish times of the chain's messages, and wall time per handler owner."""

    def __init__(self, sensor_topic: str, rows_topic: str, drive: str, source: str = "rows") -> None:
        self.sensor_topic, self.rows_topic, self.drive = sensor_topic, rows_topic, drive
        self.source = source  # the controller whose /control/steering closes the chain
        self.sensor: list[tuple[int, int]] = []  # (stamp, published)
        self.rows: list[tuple[int, int]] = []
        self.steer: list[int] = []
        self.cmd: list[int] = []
        self.can: list[int] = []
        self.wall: dict[str, float] = defaultdict(float)
        self.calls: dict[str, list[float]] = defaultdict(list)
        self.sim_names: set[str] = set()
        # every dispatch in order: due time, owner, CPU; and the dispatch each chain step
        # was published in (sensor frame, estimate, steering, drive command, RPDO)
        self.when: list[int] = []
        self.owner: list[str] = []
        self.cpu: list[float] = []
        self.at: dict[str, list[int]] = defaultdict(list)
        self.off: list[float] = []  # the part of each dispatch's CPU off the scheduler thread
        self._credit = [0.0, 0.0]  # this dispatch's CPU: [on the stack's thread, off it]
        self._nested: list[float] = []

    def __call__(self, sim: Any) -> None:
        rt = sim.rt
        bus = rt.bus
        now = rt.clock.now_ns
        self.sim_names = {getattr(e, "name", "") for e in sim.emulators.values()}
        bus.subscribe(self.sensor_topic, lambda m: self.sensor.append((m.stamp_ns, now())))
        bus.subscribe(self.rows_topic, lambda m: getattr(m, "valid", getattr(m, "detected", False))
                      and self.rows.append((m.stamp_ns, now())))
        bus.subscribe("/control/steering", lambda m: m.source == self.source and
                      self.steer.append(now()))
        bus.subscribe(f"/{self.drive}/command", lambda m: self.cmd.append(now()))
        bus.subscribe_pattern("/*/raw", lambda topic, m: self._on_raw(m, now()))
        sched = rt.scheduler
        inner = sched._dispatch
        publish = bus.publish

        def tapped(topic: str, msg: Any) -> None:
            step = self._step(topic, msg)
            if step:
                self.at[step].append(len(self.when) - 1)
            publish(topic, msg)

        bus.publish = tapped

        # in lockstep a CAN frame is handed to the emulated nodes inside the sender's send,
        # so their work (and the motor model they advance) runs inside the host's dispatch:
        # credited off the stack's thread; a frame they answer with is host work again
        receive = CanPort._on_rx
        CanPort._on_rx = lambda port, msg: self._section(port.device_side, receive, port, msg)

        def timed(h: Any) -> None:
            # this thread's CPU time, not the wall: on a shared machine the wall clock also
            # counts the time other processes had the core
            self.when.append(h.when_ns)
            self.owner.append(h.owner)
            self._credit = [0.0, 0.0]
            t = time.thread_time()
            self._section(self.off_core(h.owner), inner, h)
            dt = time.thread_time() - t
            self.cpu.append(self._credit[0])
            self.off.append(self._credit[1])
            self.wall[h.owner] += dt
            # a frame's cost, not a status line's or a pose's: rows_lidar and the leader
            # pipeline also take /fusion/pose at 50 Hz, ~0.2 ms each, which filled the
            # percentiles of "detector" with pose updates
            if not any(isinstance(a, (Diagnostic, PoseEstimate)) for a in h.args):
                self.calls[h.owner].append(dt)

        sched._dispatch = timed

    def _section(self, off: bool, fn: Any, *args: Any) -> Any:
        """Run ``fn``, crediting its own CPU (not that of sections nested in it) on or off."""
        t = time.thread_time()
        self._nested.append(0.0)
        try:
            return fn(*args)
        finally:
            elapsed = time.thread_time() - t
            self._credit[off] += elapsed - self._nested.pop()
            if self._nested:
                self._nested[-1] += elapsed

    def off_core(self, owner: str) -> bool:
        """Not on the scheduler thread live: the simulated world, and the recorder (its live
        handler only queues the message; a writer thread serialises and writes it)."""
        return owner == "recorder" or self.is_sim(owner)

    def _step(self, topic: str, m: Any) -> str | None:
        """Which step of the chain a publish is (None: not one)."""
        if topic == self.sensor_topic:
            return "sensor"
        if topic == self.rows_topic:
            return "rows" if getattr(m, "valid", getattr(m, "detected", False)) else None
        if topic == "/control/steering":
            return "steer" if m.source == self.source else None
        if topic == f"/{self.drive}/command":
            return "cmd"
        if isinstance(m, CanFrame) and not m.is_rx and topic.endswith("/raw") and \
                (m.arbitration_id & 0x780) in (0x200, 0x300, 0x400, 0x500):
            return "can"
        return None

    def chain_dispatches(self) -> list[tuple[int, int]]:
        """(first, last) dispatch of every estimate's chain: the sensor frame's decode to the
        send of the RPDO that carries its command."""
        sensor = self.at["sensor"]
        stamps = [s for s, _ in self.sensor]
        out = []
        for (stamp, _), k_est in zip(self.rows, self.at["rows"]):
            i = bisect.bisect_right(stamps, stamp) - 1
            if i < 0 or i >= len(sensor):
                continue
            k = k_est
            for step in ("steer", "cmd", "can"):
                seq = self.at[step]
                j = bisect.bisect_left(seq, k)
                if j == len(seq):
                    break
                k = seq[j]
            else:
                out.append((sensor[i], k))
        return out

    def one_core(self) -> tuple[np.ndarray, dict[str, float]]:
        """Latency of every chain, ms, with the lockstep run's dispatches replayed on one idle
        core in their order: each starts when due or when the one before it ends and costs
        its measured CPU (the simulator's and emulators' cost nothing: on a vehicle they are
        the world; nor does the recorder, see :meth:`off_core`). Also the mean CPU per chain, ms, by owner, of the stack's dispatches
        between the frame's decode and the RPDO: what actually delays the command."""
        finish, end = [], 0
        for when, cpu in zip(self.when, self.cpu):
            end = max(when, end) + int(cpu * 1e9)
            finish.append(end)
        chains = self.chain_dispatches()
        by_owner: dict[str, float] = defaultdict(float)
        for a, b in chains:
            for k in range(a, b + 1):
                o = self.owner[k]
                if o == "recorder":  # listed, though off the thread live
                    by_owner["recorder (off-thread live)"] += self.off[k] * 1e3 / len(chains)
                elif not self.is_sim(o):
                    by_owner[o] += self.cpu[k] * 1e3 / len(chains)
        lat = np.asarray([(finish[b] - self.when[a]) / 1e6 for a, b in chains])
        return lat, dict(by_owner)

    def _on_raw(self, m: Any, t_ns: int) -> None:
        # an RPDO (COB-ID 0x200/0x300/0x400/0x500 + node; TPDOs are 0x180/0x280/...)
        if isinstance(m, CanFrame) and (m.arbitration_id & 0x780) in (0x200, 0x300, 0x400, 0x500):
            self.can.append(t_ns)

    def is_sim(self, owner: str) -> bool:
        return owner.startswith(SIM_OWNERS[:1]) or owner in SIM_OWNERS or \
            owner in self.sim_names or owner.endswith(("emulator", "_emu"))

    def chains_ms(self) -> np.ndarray:
        """Scheduling latency (virtual time) of every estimate's chain, ms."""
        sensor_stamps = [s for s, _ in self.sensor]
        out = []
        for stamp, t_est in self.rows:
            k = bisect.bisect_right(sensor_stamps, stamp) - 1
            if k < 0:
                continue
            t0 = self.sensor[k][1]
            t = t_est
            for seq in (self.steer, self.cmd, self.can):
                j = bisect.bisect_left(seq, t)
                if j == len(seq):
                    break
                t = seq[j]
            else:
                out.append((t - t0) / 1e6)
        return np.asarray(out)


def measure(label: str, scenario: str, vehicle: Any, seconds: float, sensor: str, rows: str,
            drive: str, detector: str, stages: tuple[str, ...],
            render_scale: float | None = None, source: str = "rows") -> dict[str, float]:
    probe = Probe(sensor, rows, drive, source)
    with tempfile.TemporaryDirectory() as tmp:
        sc = scenario if scenario != "paddy" else paddy(Path(tmp))
        run_recorded(sc, None, seconds, Path(tmp) / "run", motion="motors", seed=None,
                     render_scale=render_scale, command="bench", rrd=False, view=False,
                     progress=False, control=True, vehicle_cfg=vehicle, setup=probe,
                     camera_fps=5.0)
    sched = probe.chains_ms()
    det = np.asarray(probe.calls.get(detector, [0.0])) * 1e3
    frames = max(1, len(probe.rows))
    # until camlat10 "other" was the stages' whole-run CPU over the frames: at 5 camera fps it
    # also counted nine of every ten 50 Hz control ticks (~10 ms); kept as "_run_mean"
    run_mean = sum(probe.wall.get(s, 0.0) for s in stages) * 1e3 / frames
    stack_s = sum(w for o, w in probe.wall.items() if not probe.is_sim(o))
    one_core, on_chain = probe.one_core()
    other = sum(on_chain.get(s, 0.0) for s in stages)
    n = min(len(sched), len(det))
    total = sched[-n:] + det[-n:] + other
    old = sched[-n:] + det[-n:] + run_mean
    return {
        "one_core_p50_ms": float(np.percentile(one_core, 50)),
        "one_core_p99_ms": float(np.percentile(one_core, 99)),
        "on_chain_ms": {o: round(v, 2) for o, v in sorted(on_chain.items(), key=lambda kv: -kv[1])
                        if v >= 0.05},
        "estimates_count": len(sched),
        "scheduling_p50_ms": float(np.percentile(sched, 50)),
        "scheduling_p99_ms": float(np.percentile(sched, 99)),
        "detector_p50_ms": float(np.percentile(det, 50)),
        "detector_p99_ms": float(np.percentile(det, 99)),
        "other_stages_per_frame_ms": other,
        "other_stages_run_mean_ms": run_mean,
        "latency_run_mean_p50_ms": float(np.percentile(old, 50)),
        "latency_run_mean_p99_ms": float(np.percentile(old, 99)),
        "latency_p50_ms": float(np.percentile(total, 50)),
        "latency_p99_ms": float(np.percentile(total, 99)),
        "stack_cpu_share_pct": 100.0 * stack_s / seconds,
        "owners": {o: round(w, 3) for o, w in sorted(probe.wall.items(), key=lambda kv: -kv[1])[:12]},
    }


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--seconds", type=float, default=12.0)
    ap.add_argument("--only", default="", help="comma-separated chains (lidar, gridmap, camera, "
                    "leader); default all")
    ap.add_argument("--json", type=Path, help="also write the figures here")
    a = ap.parse_args()
    chains = {
        "lidar": lambda: measure("lidar", "paddy", paddy_weeder(), a.seconds, "/front_lidar/scan",
                                 "/rows/lidar", "left_drive", "rows_lidar",
                                 ("front_lidar", "lidar_cloud", "rows_follow", "safety", "drive")),
        "gridmap": lambda: measure("gridmap", "strawberry", load_vehicle(ROOT / "configs" /
                                                                           "strawberry_robot.yaml"),
                                   a.seconds, "/camera/rgbd", "/rows/gridmap", "drive_controller",
                                   "rows_gridmap", ("clock_sync", "ground_plane",
                                                    "rows_follow", "safety", "drive"),
                                   render_scale=0.1),
        # ground_plane: on these chains only where it runs before the command goes out
        "camera": lambda: measure("camera", "paddy", camera_weeder(), a.seconds, "/camera/rgbd",
                                  "/rows/camera", "left_drive", "rows_camera",
                                  ("clock_sync", "ground_plane", "rows_follow", "safety", "drive"),
                                  render_scale=0.25),
        "leader": lambda: measure("leader", "leader-straight", load_vehicle(ROOT / "configs" /
                                                                            "follower_tractor.yaml"),
                                  a.seconds, "/camera/rgbd", "/leader", "traction", "leader",
                                  ("clock_sync", "ground_plane", "leader_follow", "safety",
                                   "drive"), render_scale=0.1, source="leader"),
    }
    only = [c for c in a.only.split(",") if c] or list(chains)
    res = {name: chains[name]() for name in only}
    if a.json:
        a.json.write_text(json.dumps(res, indent=1))
    print(f"{'source':8} {'n':>4} {'sched p50':>9} {'sched p99':>9} {'det p50':>8} {'det p99':>8} "
          f"{'other':>6} {'lat p50':>8} {'lat p99':>8} {'1-core p50':>10} {'1-core p99':>10} "
          f"{'stack CPU':>9}")
    for src, r in res.items():
        print(f"{src:8} {r['estimates_count']:4d} {r['scheduling_p50_ms']:9.1f} "
              f"{r['scheduling_p99_ms']:9.1f} {r['detector_p50_ms']:8.1f} {r['detector_p99_ms']:8.1f} "
              f"{r['other_stages_per_frame_ms']:6.1f} {r['latency_p50_ms']:8.1f} "
              f"{r['latency_p99_ms']:8.1f} {r['one_core_p50_ms']:10.1f} {r['one_core_p99_ms']:10.1f} "
              f"{r['stack_cpu_share_pct']:8.1f}%")
    for src, r in res.items():
        print(f"{src}: with 'other' as before camlat10 (stages' run CPU / frames "
              f"{r['other_stages_run_mean_ms']:.1f} ms): lat p50 {r['latency_run_mean_p50_ms']:.1f}"
              f" p99 {r['latency_run_mean_p99_ms']:.1f}")
    for src, r in res.items():
        print(f"{src}: heaviest handlers (s): {r['owners']}")
    for src, r in res.items():
        print(f"{src}: CPU between the frame's decode and its RPDO (ms per chain): {r['on_chain_ms']}")
    print("goal (issue 19): latency p99 <= 20 ms; one LiDAR period is 100 ms")


if __name__ == "__main__":
    main()
