"""Serial-device codecs and drivers: how fast, and what share of a CPU at the real rates.

- NMEA decode throughput, ours vs pynmea2, on every sentence of gpsd's regression logs
  (``../shared/realdata/gpsd``), plus how often the two agree on lat/lon. pynmea2 only splits
  on ``parse`` and converts a field when it is read, so it is timed both ways ("parse" and
  "all fields" read once); ours converts every field of the sentences it knows;
- SCIP 2.0 MD scans/s (682 readings, URG-04LX), decode to LaserScan and encode;
- Xbus MTData2 packets/s (the real MTi-300 "Packet Breakdown" frame, 11 items) to ImuSample;
- garbage: seconds for each incremental decoder (SCIP, Xbus, UBX/NMEA splitter) to skip 64 KiB
  of random bytes fed one byte per read (a decoder that rescans its buffer is quadratic);
- driver CPU share at the real device rates (10 Hz scans, 400 Hz IMU, 20 Hz GNSS): the
  drivers run in lockstep on a recording of their emulators' bytes, so only driver work
  (transport hand-off, decoding, stamping, publishing) is timed.

Run: ``python benchmarks/bench_serial.py [--json] [--seconds S]``.
"""

from __future__ import annotations

import argparse
import math
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from agrihil.clock import NS_PER_S  # noqa: E402
from agrihil.config import Device  # noqa: E402
from agrihil.drivers.gnss import nmea, ubx  # noqa: E402
from agrihil.drivers.gnss.emulator import GnssSample  # noqa: E402
from agrihil.drivers.hokuyo import scip  # noqa: E402
from agrihil.drivers.pairs import build_pair  # noqa: E402
from agrihil.drivers.sources import SequenceSource  # noqa: E402
from agrihil.drivers.xsens import xbus  # noqa: E402
from agrihil.figures import Figures  # noqa: E402
from agrihil.messages import FixQuality, GnssFix, GnssHeading, ImuSample, LaserScan, quat_from_rpy  # noqa: E402
from agrihil.runtime import Runtime  # noqa: E402

REALDATA = ROOT.parent / "shared" / "realdata"


def _rate(fn, n_items: int, min_s: float = 0.5) -> float:
    """Items per second of ``fn()`` (which processes ``n_items``), best of repeated runs."""
    best = math.inf
    total = 0.0
    while total < min_s:
        t0 = time.perf_counter()
        fn()
        dt = time.perf_counter() - t0
        best = min(best, dt)
        total += dt
    return n_items / best


def bench_nmea(fig: Figures) -> None:
    import pynmea2

    lines = []
    for log in sorted((REALDATA / "gpsd").glob("*.log")):
        for p in ubx.StreamSplitter().feed(log.read_bytes()):
            if p.protocol == "nmea":
                lines.append(p.raw.decode("ascii", "replace").strip())

    def ours():
        for s in lines:
            nmea.parse(s)

    def theirs():
        for s in lines:
            try:
                pynmea2.parse(s)
            except Exception:
                pass

    def theirs_values():  # pynmea2 converts lazily: touch every field as a driver would
        for s in lines:
            try:
                m = pynmea2.parse(s)
                for f in getattr(m, "fields", ()):
                    getattr(m, f[1], None)
            except Exception:
                pass

    fig.inputs["nmea_sentences"] = len(lines)
    fig.add("nmea_decode_hz", round(_rate(ours, len(lines))), "agrihil")
    fig.add("nmea_decode_hz", round(_rate(theirs, len(lines))), "pynmea2")
    fig.add("nmea_decode_hz", round(_rate(theirs_values, len(lines))), "pynmea2_all_fields")
    agree = both = 0
    for s in lines:
        a = nmea.parse(s)
        if not isinstance(a, nmea.Gga) or a.lat is None:
            continue
        try:
            b = pynmea2.parse(s)
        except Exception:
            continue
        both += 1
        agree += abs(a.lat - b.latitude) < 1e-9 and abs(a.lon - b.longitude) < 1e-9
    fig.add("gga_lat_lon_agreement_pct", round(100.0 * agree / max(1, both), 2))
    fig.add("gga_compared_count", both)


def bench_scip(fig: Figures) -> None:
    p = scip.MODELS["URG-04LX"]
    req = scip.ScanRequest("MD", 44, 725, 1, 0, 0)
    rng = np.random.default_rng(0)
    ranges = rng.integers(20, 5600, 682)
    frames = [scip.encode_scan(req, "99", 1000 + k, ranges) for k in range(200)]
    blob = b"".join(frames)

    def decode():
        dec = scip.ScipDecoder()
        for r in dec.feed(blob):
            s = scip.decode_scan(r)
            scip.scan_to_laserscan(s, p, stamp_ns=0, recv_ns=0, frame_id="l")

    ls = scip.scan_to_laserscan(scip.decode_scan(scip.ScipDecoder().feed(frames[0])[0]), p,
                                stamp_ns=0, recv_ns=0, frame_id="l")

    def encode():
        for k in range(200):
            scip.encode_laserscan(ls, p, req, k)

    fig.add("scip_md_decode_hz", round(_rate(decode, 200)))
    fig.add("scip_md_encode_hz", round(_rate(encode, 200)))
    fig.add("scip_md_reply_bytes", len(frames[0]))


def bench_xbus(fig: Figures) -> None:
    import json

    ex = json.loads((REALDATA / "xsens_mti" / "mtmanager_mtdata2_examples.json").read_text())["examples"][0]
    frame = bytes.fromhex(ex["frame_hex_reconstructed"])
    blob = frame * 2000

    def decode():
        dec = xbus.XbusDecoder()
        for f in dec.feed(blob):
            xbus.to_imu_sample(xbus.decode_mtdata2(f.payload), stamp_ns=0, recv_ns=0, frame_id="i")

    fig.add("xbus_mtdata2_decode_hz", round(_rate(decode, 2000)))
    fig.add("xbus_mtdata2_frame_bytes", len(frame))


GARBAGE_BYTES = 64 * 1024


def bench_garbage(fig: Figures) -> None:
    junk = np.random.default_rng(7).integers(0, 256, GARBAGE_BYTES, dtype=np.uint8).tobytes()
    decoders = {"scip": lambda: scip.ScipDecoder().feed, "xbus": lambda: xbus.XbusDecoder().feed,
                "ubx_nmea_rtcm": lambda: ubx.StreamSplitter().feed}
    for name, make in decoders.items():
        feed = make()
        t0 = time.perf_counter()
        for i in range(len(junk)):
            feed(junk[i:i + 1])
        fig.add("garbage_64k_bytewise_s", round(time.perf_counter() - t0, 3), name)


def _sources(seconds: float):
    p = scip.MODELS["URG-04LX"]
    n_scan, n_imu, n_gnss = int(seconds * 10) + 2, int(seconds * 400) + 2, int(seconds * 20) + 2
    rng = np.random.default_rng(1)
    scans = [LaserScan(int(k * NS_PER_S / 10), 0, "s", p.angle_of(p.amin), 2 * math.pi / p.ares, 0, 0.1,
                       0.02, 5.6, rng.uniform(0.3, 5.5, 682).astype(np.float32)) for k in range(n_scan)]
    imu = [ImuSample(int(k * NS_PER_S / 400), 0, "i", quat_from_rpy(0.01, 0.02, 0.001 * k), (0.0, 0.0, 0.4),
                     (0.1, 0.2, 9.8), (0.0, 0.0, 0.0), (0.3, 0.1, -0.5)) for k in range(n_imu)]
    gnss = [GnssSample(int(k * NS_PER_S / 20),
                       GnssFix(0, 0, "g", 31.9 + 1e-7 * k, 117.2, 30.0, FixQuality.RTK_FIXED, 20, 0.5,
                               (1e-4, 0, 0, 0, 1e-4, 0, 0, 0, 4e-4), 1.0, 0.3),
                       GnssHeading(0, 0, "g", 0.3)) for k in range(n_gnss)]
    return {"front_lidar": scans, "ahrs": imu, "gnss": gnss}


DEVICES = {
    "front_lidar": Device(driver="hokuyo", url="mem://front_lidar", options={"model": "URG-04LX"}),
    "ahrs": Device(driver="xsens", url="mem://ahrs", options={"rate_hz": 400}),
    "gnss": Device(driver="gnss", url="mem://gnss", options={"rate_hz": 20, "sentences": ["RMC", "GGA", "GST", "HDT"]}),
}


def bench_cpu(fig: Figures, seconds: float) -> None:
    srcs = _sources(seconds)
    # 1. record what each emulator puts on the wire
    rec = []
    rt = Runtime("lockstep")
    rt.bus.subscribe_pattern("/*/raw", lambda t, m: rec.append(m))
    for name, dev in DEVICES.items():
        drv, emu = build_pair(name, dev, SequenceSource(srcs[name]), "mem")
        rt.add(emu)
        rt.add(drv)
    rt.run_for(seconds)
    rt.stop()
    # 2. each driver alone on that recording: its CPU time over the simulated time
    for name, dev in DEVICES.items():
        rt = Runtime("lockstep")
        drv, emu = build_pair(name, dev, None, "mem")
        rt.add(emu)
        rt.add(drv)
        rt.start()
        emu.replay_raw(c for c in rec if c.device == name)
        t0 = time.process_time()
        rt.run_for(seconds)
        cpu = time.process_time() - t0
        rt.stop()
        out = {"front_lidar": "scan", "ahrs": "imu", "gnss": "fix"}[name]
        fig.add("driver_cpu_pct", round(100.0 * cpu / seconds, 3), name)
        fig.add("messages_per_s_hz", round(drv.counts[out] / seconds, 1), name)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--json", action="store_true", help="print one JSON object")
    ap.add_argument("--seconds", type=float, default=20.0, help="simulated seconds for the CPU share")
    args = ap.parse_args()
    fig = Figures("bench serial", inputs={"realdata": str(REALDATA), "cpu_seconds": args.seconds})
    bench_nmea(fig)
    bench_scip(fig)
    bench_xbus(fig)
    bench_garbage(fig)
    bench_cpu(fig, args.seconds)
    fig.print(args.json)


if __name__ == "__main__":
    main()
