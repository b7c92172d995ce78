"""CANopen motor stack: command-to-PDO latency and the CPU cost of a 100 Hz control loop with
two drives, side by side:

- ``agrihil_lockstep``: our drivers + emulators + Drive on the lockstep bus (SimClock);
- ``agrihil_live_virtual``: the same on python-can's virtual bus, wall clock, real threads;
- ``canopen_threads_virtual``: the peer way — canopen's own ``PdoMap.start`` (python-can
  periodic-send thread) for two RPDOs and ``network.sync.start`` at 100 Hz, two LocalNodes
  answering on the virtual bus; no state machine, supervision or bus messages.

Latency = from a new set-point (MotorCommand published / PDO variable set) to the RPDO frame
carrying it arriving at the device side. CPU = process CPU seconds per second of control.

Run: ``python benchmarks/bench_canopen.py [--json] [--seconds S]``.
"""

from __future__ import annotations

import argparse
import statistics
import struct
import sys
import threading
import time
import warnings
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import can  # noqa: E402
import canopen  # noqa: E402

from agrihil.config import Device, load_vehicle  # noqa: E402
from agrihil.control.drive import Drive  # noqa: E402
from agrihil.drivers.registry import build_driver, build_emulator  # noqa: E402
from agrihil.figures import Figures  # noqa: E402
from agrihil.messages import MotorCommand, MotorMode, SteeringCommand  # noqa: E402
from agrihil.runtime import Runtime  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
SERVO = dict(eds="agrihil_cia402_servo.eds", gear_ratio=50.0, encoder_cpr=4096)


def _p95(xs: list[float]) -> float:
    xs = sorted(xs)
    return xs[min(len(xs) - 1, int(0.95 * len(xs)))] if xs else float("nan")


def bench_lockstep(seconds: float) -> dict[str, float]:
    """Rice weeder: two CiA 402 drives + emulators + Drive at 100 Hz, in simulated time."""
    veh = load_vehicle(ROOT / "configs" / "rice_weeder.yaml")
    rt = Runtime("lockstep")
    for name, dev in veh.devices.items():
        if dev.driver.value == "cia402":
            rt.add(build_emulator(f"{name}_emu", dev, None))
            rt.add(build_driver(name, dev))
    rt.add(Drive(veh, rate_hz=100.0))
    sent: dict[int, int] = {}
    lat: list[float] = []

    def on_raw(f):  # RPDO1 of node 2: controlword + target velocity
        if f.arbitration_id == 0x202 and not f.is_rx:
            target = struct.unpack_from("<i", f.data, 2)[0]
            t = sent.pop(target, None)
            if t is not None:
                lat.append((f.stamp_ns - t) / 1e6)

    rt.bus.subscribe("/can0/raw", on_raw)
    rt.run_for(0.3)
    scale = 4096 * 50 / 6.283185307179586
    k = 0

    def command() -> None:  # a fresh set-point at a time unrelated to the 10 ms cycle
        nonlocal k
        k += 1
        v = 0.5 + 0.001 * k
        sent[round(v * scale)] = rt.clock.now_ns()
        rt.bus.publish("/left_drive/command", MotorCommand(rt.clock.now_ns(), "left_drive", 1,
                                                           MotorMode.VELOCITY, v))

    h = rt.scheduler.call_every(7_300_000, command)
    c0, w0 = time.process_time(), time.perf_counter()
    rt.run_for(seconds)
    cpu, wall = time.process_time() - c0, time.perf_counter() - w0
    h.cancel()
    # one SDO upload (statusword) from the left driver to its emulator, no threads
    node = next(c for c in rt.components if c.name == "left_drive").node
    n_sdo = 2000
    w1 = time.perf_counter()
    for _ in range(n_sdo):
        node.sdo[0x6041].raw
    sdo_us = (time.perf_counter() - w1) / n_sdo * 1e6
    # and the whole closed loop with the Drive (steering → 2 motors → odometry)
    c1 = time.process_time()
    for _ in range(int(seconds * 20)):
        rt.bus.publish("/control/steering", SteeringCommand(rt.clock.now_ns(), "bench", 0.4, 0.2))
        rt.run_for(0.05)
    loop_cpu = time.process_time() - c1
    rt.stop()
    return {"cmd_to_pdo_mean_ms": statistics.fmean(lat), "cmd_to_pdo_p95_ms": _p95(lat),
            "cpu_per_control_second_ms": 1000 * cpu / seconds,
            "closed_loop_cpu_per_second_ms": 1000 * loop_cpu / seconds,
            "realtime_factor_x": seconds / wall, "sdo_round_trip_us": sdo_us,
            "samples_count": len(lat)}


def _device_tap(channel: str, cob: int, offset: int) -> tuple[can.BusABC, list[tuple[float, int]]]:
    """A listener on the device side of the virtual wire: arrival (perf_counter) of each RPDO."""
    bus = can.Bus(interface="virtual", channel=channel)
    seen: list[tuple[float, int]] = []

    def rx() -> None:
        while True:
            try:
                m = bus.recv(0.5)
            except Exception:
                return
            if m is None:
                if getattr(bus, "_open", True) is False:
                    return
                continue
            if m.arbitration_id == cob:
                seen.append((time.perf_counter(), struct.unpack_from("<i", m.data, offset)[0]))

    threading.Thread(target=rx, daemon=True).start()
    return bus, seen


def _match(sent: dict[int, float], seen: list[tuple[float, int]]) -> list[float]:
    out = []
    for t, v in seen:
        if v in sent:
            out.append((t - sent.pop(v)) * 1000)
    return out


def bench_live(seconds: float) -> dict[str, float]:
    ch = "bench_agrihil"
    rt = Runtime("live")
    for node in (2, 3):
        dev = Device(driver="cia402", url=f"can://virtual/{ch}", options=dict(node_id=node, **SERVO))
        rt.add(build_emulator(f"d{node}_emu", dev, None))
        rt.add(build_driver(f"d{node}", dev))
    tap, seen = _device_tap(ch, 0x202, 2)
    rt.run_for(0.5)
    scale = 4096 * 50 / 6.283185307179586
    sent: dict[int, float] = {}
    c0 = time.process_time()
    t_end = time.perf_counter() + seconds
    k = 0
    while time.perf_counter() < t_end:
        k += 1
        v = 0.5 + 0.001 * k
        sent[round(v * scale)] = time.perf_counter()
        for n in (2, 3):
            rt.bus.publish(f"/d{n}/command", MotorCommand(rt.clock.now_ns(), f"d{n}", 1,
                                                          MotorMode.VELOCITY, v))
        rt.run_for(0.0073)
    cpu = time.process_time() - c0
    rt.stop()
    tap.shutdown()
    lat = _match(sent, seen)
    return {"cmd_to_pdo_mean_ms": statistics.fmean(lat) if lat else float("nan"),
            "cmd_to_pdo_p95_ms": _p95(lat), "cpu_per_control_second_ms": 1000 * cpu / seconds,
            "samples_count": len(lat)}


def bench_canopen_threads(seconds: float) -> dict[str, float]:
    """The peer: canopen's threaded periodic PDOs and SYNC, LocalNodes as devices."""
    ch = "bench_peer"
    eds = str(ROOT.parent / "shared" / "realdata" / "canopen" / "e35.eds")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        dev_net = canopen.Network()
        dev_net.connect(interface="virtual", channel=ch)
        host = canopen.Network()
        host.connect(interface="virtual", channel=ch)
        rpdos = []
        for node in (2, 3):
            local = canopen.LocalNode(node, eds)
            dev_net.add_node(local)
            remote = host.add_node(node, eds)
            remote.rpdo.read(from_od=True)
            remote.rpdo[1].cob_id = 0x200 + node  # e35.eds carries node 32's DCF value
            rpdos.append(remote.rpdo[1])
    tap, seen = _device_tap(ch, 0x202, 0)
    for m in rpdos:
        m[0].raw = 0
        m.start(0.01)
    host.sync.start(0.01)
    scale = 4096 * 50 / 6.283185307179586
    sent: dict[int, float] = {}
    c0 = time.process_time()
    t_end = time.perf_counter() + seconds
    k = 0
    while time.perf_counter() < t_end:
        k += 1
        v = round((0.5 + 0.001 * k) * scale)
        sent[v] = time.perf_counter()
        for m in rpdos:
            m[0].raw = v  # 0x60FF target velocity is the first entry of e35's RPDO1
            m.update()
        time.sleep(0.0073)
    cpu = time.process_time() - c0
    host.sync.stop()
    for m in rpdos:
        m.stop()
    host.disconnect()
    dev_net.disconnect()
    tap.shutdown()
    lat = _match(sent, seen)
    return {"cmd_to_pdo_mean_ms": statistics.fmean(lat) if lat else float("nan"),
            "cmd_to_pdo_p95_ms": _p95(lat), "cpu_per_control_second_ms": 1000 * cpu / seconds,
            "samples_count": len(lat)}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--json", action="store_true")
    ap.add_argument("--seconds", type=float, default=3.0)
    args = ap.parse_args()
    fig = Figures("bench canopen", inputs={"seconds": args.seconds, "drives": 2,
                                           "control_rate_hz": 100})
    for method, fn in (("agrihil_lockstep", bench_lockstep), ("agrihil_live_virtual", bench_live),
                       ("canopen_threads_virtual", bench_canopen_threads)):
        for k, v in fn(args.seconds).items():
            fig.add(k, v, method=method)
    fig.print(args.json)


if __name__ == "__main__":
    main()
