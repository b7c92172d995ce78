"""Mutation fuzzing of the serial codecs and drivers on real captures: unexpected exceptions,
memory, inputs per second.

Seeds are the real receiver captures and device frames in ``../shared/realdata`` (every gpsd
log, the MTi-300 Xbus frames, the URG-04LX GD reply). Each input is one seed chunk mutated a
few times (bit flips, byte changes, inserted or deleted runs, spliced seeds, duplicated or cut
tails, and "interesting" numbers such as ``1.4e154``, ``nan`` or an all-ones float written into
NMEA fields and Xbus items); half of the inputs get their checksums repaired afterwards so the
field decoders, not only the framing, see the damage. Every input goes through a codec
(``nmea.parse``, the UBX/NMEA/RTCM splitter and UBX payload parsing, the Xbus decoder and
MTData2 → ImuSample, the SCIP decoder and scan → LaserScan) and, every ``--driver-every``-th
one, through the real driver (GNSS, Xsens, Hokuyo) in a lockstep runtime kept for the whole
run, so state that grows with bad input (warning sets, timers, buffers) shows in the RSS.

An exception out of a codec, or a handler error the scheduler caught in a driver, is
unexpected: the codecs and drivers must count bad input, never raise. Written here rather than
on Hypothesis or atheris: a million structured mutations of real captures in one process, with
the RSS measured around them, is what is asked; Hypothesis' shrinking and database are not
needed for a throughput run and atheris needs a native build.

Run: ``python benchmarks/bench_fuzz.py [--inputs N] [--seed S] [--json]``.
"""

from __future__ import annotations

import argparse
import collections
import gc
import json
import logging
import random
import re
import sys
import time
from collections.abc import Callable, Iterator
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from agrihil.clock import NS_PER_S  # noqa: E402
from agrihil.config import Device  # noqa: E402
from agrihil.drivers.gnss import nmea, ubx  # noqa: E402
from agrihil.drivers.hokuyo import scip  # noqa: E402
from agrihil.drivers.pairs import build_pair  # noqa: E402
from agrihil.drivers.xsens import xbus  # noqa: E402
from agrihil.figures import Figures  # noqa: E402
from agrihil.messages import RawChunk  # noqa: E402
from agrihil.runtime import Runtime  # noqa: E402

REALDATA = ROOT.parent / "shared" / "realdata"
INTERESTING = [b"1.4e154", b"-1.4e154", b"1e309", b"nan", b"inf", b"-0", b"", b"9" * 40,
               b"1_0", b"0x10", b"-", b".", b"1e-320", b"4294967296", b"-2147483649"]
INTERESTING_FLOATS = [b"\x7f\xc0\x00\x00", b"\x7f\x80\x00\x00", b"\xff\x80\x00\x00",
                      b"\x7f\x7f\xff\xff", b"\x00\x00\x00\x00", b"\x7f\xef\xff\xff\xff\xff\xff\xff",
                      b"\x7f\xf8\x00\x00\x00\x00\x00\x00", b"\xff\xff\xff\xff"]


class _LineCounter(logging.Handler):
    """Counts the log lines the drivers would have written (their rate limit is under test)."""

    def __init__(self) -> None:
        super().__init__(logging.WARNING)
        self.lines = 0

    def emit(self, record: logging.LogRecord) -> None:
        self.lines += 1


def rss_kb() -> int:
    for line in Path("/proc/self/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1])
    return 0


# --------------------------------------------------------------------------- seeds


def seeds() -> dict[str, list[bytes]]:
    """Chunks of real captures per target."""
    logs = sorted((REALDATA / "gpsd").glob("*.log"))
    sentences = [ln + b"\r\n" for p in logs for ln in p.read_bytes().splitlines()
                 if ln[:1] in (b"$", b"!")]
    stream = [p.read_bytes() for p in logs]
    streams = [s[i:i + 512] for s in stream for i in range(0, len(s), 512)]
    frames = [bytes.fromhex(f["frame_hex"]) for f in json.loads(
        (REALDATA / "xsens_mti" / "xbus_frames_from_tests.json").read_text())["frames"]]
    frames += [bytes.fromhex(e["frame_hex_reconstructed"]) for e in json.loads(
        (REALDATA / "xsens_mti" / "mtmanager_mtdata2_examples.json").read_text())["examples"]]
    gd = (REALDATA / "hokuyo_scip2" / "urg04lx_ug01_GD0044072501.raw").read_bytes()
    return {"nmea": sentences, "gnss_stream": streams, "xbus": frames, "scip": [gd]}


# --------------------------------------------------------------------------- mutation


class Mutator:
    def __init__(self, rng: random.Random, pool: list[bytes]) -> None:
        self.rng = rng
        self.pool = pool

    def __call__(self, data: bytes) -> bytes:
        b = bytearray(data)
        for _ in range(self.rng.choice((1, 1, 2, 3, 5))):
            self.rng.choice(self.ops)(self, b)
        return bytes(b[:8192])

    def _pos(self, b: bytearray) -> int:
        return self.rng.randrange(len(b) + 1)

    def flip(self, b: bytearray) -> None:
        if b:
            b[self.rng.randrange(len(b))] ^= 1 << self.rng.randrange(8)

    def byte(self, b: bytearray) -> None:
        if b:
            b[self.rng.randrange(len(b))] = self.rng.choice((0, 0x0A, 0x0D, 0x24, 0x2A, 0x2C,
                                                             0xB5, 0x62, 0xD3, 0xFA, 0xFF,
                                                             self.rng.randrange(256)))

    def insert(self, b: bytearray) -> None:
        i = self._pos(b)
        b[i:i] = self.rng.randbytes(self.rng.choice((1, 2, 4, 16, 100)))

    def delete(self, b: bytearray) -> None:
        if b:
            i = self.rng.randrange(len(b))
            del b[i:i + self.rng.choice((1, 2, 8, 64))]

    def splice(self, b: bytearray) -> None:
        other = self.rng.choice(self.pool)
        i, j = self._pos(b), self.rng.randrange(len(other) + 1)
        b[i:] = other[j:j + self.rng.randrange(1, 300)]

    def duplicate(self, b: bytearray) -> None:
        if b:
            i = self.rng.randrange(len(b))
            b[i:i] = b[i:i + self.rng.randrange(1, 64)]

    def truncate(self, b: bytearray) -> None:
        del b[self._pos(b):]

    def number(self, b: bytearray) -> None:
        """An interesting value in place of one comma-separated field (NMEA), or of 4/8 bytes."""
        commas = [m.start() for m in re.finditer(b",", b)]
        if len(commas) >= 2 and self.rng.random() < 0.8:
            k = self.rng.randrange(len(commas) - 1)
            b[commas[k] + 1:commas[k + 1]] = self.rng.choice(INTERESTING)
        elif len(b) > 8:
            v = self.rng.choice(INTERESTING_FLOATS)
            i = self.rng.randrange(len(b) - len(v))
            b[i:i + len(v)] = v

    ops = (flip, byte, insert, delete, splice, duplicate, truncate, number, number)


def repair(target: str, data: bytes) -> bytes:
    """Fix what the framing checks so the damage reaches the field decoders."""
    if target in ("nmea", "gnss_stream"):
        def fix(m: re.Match) -> bytes:
            body = m.group(1)
            return b"$" + body + b"*%02X" % nmea.checksum(body)
        return re.sub(rb"\$([^$*\r\n]{0,200})\*[0-9A-Fa-f]{0,2}", fix, data)
    if target == "xbus":
        if len(data) >= 5 and data[0] == xbus.PREAMBLE:
            return xbus.encode_frame(data[2], data[4:-1][:2000], data[1])
        return data
    if target == "scip":
        out = []
        for ln in data.split(b"\n"):
            out.append(ln[:-1] + bytes([scip.checksum(ln[:-1])]) if len(ln) >= 2 else ln)
        return b"\n".join(out)
    return data


# --------------------------------------------------------------------------- targets


def codec_nmea(data: bytes) -> None:
    s = nmea.parse(data)
    if isinstance(s, nmea.Gst):
        nmea.gst_covariance(s)
    elif isinstance(s, (nmea.Hdt, nmea.Ths, nmea.Pashr)):
        nmea.heading_message(s, stamp_ns=0, recv_ns=0, frame_id="g")
    if s is not None and not isinstance(s, nmea.NmeaError):
        nmea.as_json(s)


class Codecs:
    """One long-lived incremental decoder per protocol (state must not grow with garbage)."""

    def __init__(self) -> None:
        self.splitter = ubx.StreamSplitter()
        self.xbus = xbus.XbusDecoder()
        self.scip = scip.ScipDecoder()
        self.params = scip.MODELS["URG-04LX"]

    def gnss_stream(self, data: bytes) -> None:
        for p in self.splitter.feed(data):
            if p.protocol == "nmea":
                codec_nmea(p.raw)
            elif p.protocol == "ubx":
                m = ubx.parse_ubx(p.raw)
                if m is not None and p.ubx_id == (0x01, 0x07):
                    try:
                        ubx.fix_from_pvt(m, stamp_ns=0, recv_ns=0, frame_id="g")
                    except (AttributeError, TypeError, ValueError):
                        pass  # the driver's own contract: a short payload parses without fields

    def xbus_frames(self, data: bytes) -> None:
        for f in self.xbus.feed(data):
            if f.mid == xbus.MID.MTDATA2:
                xbus.to_imu_sample(xbus.decode_mtdata2(f.payload), stamp_ns=0, recv_ns=0,
                                   frame_id="i")

    def scip_replies(self, data: bytes) -> None:
        for r in self.scip.feed(data):
            s = scip.decode_scan(r)
            if s is not None:
                scip.scan_to_laserscan(s, self.params, stamp_ns=0, recv_ns=0, frame_id="l")


class Drivers:
    """Each serial driver behind its muted emulator in one lockstep runtime for the whole run."""

    DEVICES = {"gnss": Device(driver="gnss", url="mem://gnss", options={"rate_hz": 10}),
               "xbus": Device(driver="xsens", url="mem://ahrs", options={}),
               "scip": Device(driver="hokuyo", url="mem://lidar", options={"model": "URG-04LX"})}

    def __init__(self) -> None:
        self.rt = Runtime("lockstep")
        self.emus = {}
        self.drivers = {}
        for key, dev in self.DEVICES.items():
            name = dev.url.removeprefix("mem://")
            drv, emu = build_pair(name, dev, None, "mem")
            self.rt.add(emu)
            self.rt.add(drv)
            self.emus[key], self.drivers[key] = emu, drv
        self.rt.start()
        self.pending: list[tuple[str, bytes]] = []
        self.fed = 0

    def feed(self, key: str, data: bytes) -> None:
        self.pending.append(("gnss" if key in ("nmea", "gnss_stream") else key, data))
        if len(self.pending) >= 200:
            self.flush()

    def flush(self) -> None:
        t0 = self.rt.clock.now_ns()
        for i, (key, data) in enumerate(self.pending):
            self.emus[key].replay_raw([RawChunk(t0 + (i + 1) * NS_PER_S // 100, key, data)])
        self.rt.run_for((len(self.pending) + 1) / 100 + 0.05)
        self.fed += len(self.pending)
        self.pending.clear()

    @property
    def errors(self) -> list:
        return self.rt.scheduler.errors

    def close(self) -> None:
        self.flush()
        self.rt.stop()


# --------------------------------------------------------------------------- run


def run(n_inputs: int, seed: int = 0, driver_every: int = 10,
        progress: Callable[[int], None] | None = None) -> dict:
    """Fuzz ``n_inputs`` inputs; returns the figures and the first unexpected exceptions."""
    rng = random.Random(seed)
    log = logging.getLogger("agrihil")
    lines = _LineCounter()
    log.addHandler(lines)
    log.propagate = False
    pools = seeds()
    everything = [c for p in pools.values() for c in p]
    mutate = Mutator(rng, everything)
    codecs = Codecs()
    targets: dict[str, Callable[[bytes], None]] = {
        "nmea": codec_nmea, "gnss_stream": codecs.gnss_stream, "xbus": codecs.xbus_frames,
        "scip": codecs.scip_replies}
    weights = {"nmea": 4, "gnss_stream": 3, "xbus": 2, "scip": 1}
    order = [t for t, w in weights.items() for _ in range(w)]
    drivers = Drivers()
    unexpected: collections.Counter[str] = collections.Counter()
    first: list[str] = []
    per_target: collections.Counter[str] = collections.Counter()

    def inputs() -> Iterator[tuple[str, bytes]]:
        for _ in range(n_inputs):
            t = rng.choice(order)
            data = mutate(rng.choice(pools[t]))
            yield t, repair(t, data) if rng.random() < 0.5 else data

    # warm-up outside the measured RSS: imports, first allocations of every path
    for t, data in zip(order, (pools[t][0] for t in order)):
        targets[t](data)
        drivers.feed(t, data)
    drivers.flush()
    gc.collect()
    rss0 = rss_kb()
    t0 = time.perf_counter()
    rss_mid = None
    for k, (t, data) in enumerate(inputs()):
        per_target[t] += 1
        try:
            targets[t](data)
        except Exception as exc:  # noqa: BLE001 — the point: any exception is a finding
            unexpected[type(exc).__name__] += 1
            if len(first) < 5:
                first.append(f"{t}: {type(exc).__name__}: {exc} on {data[:120]!r}")
        if k % driver_every == 0:
            drivers.feed(t, data)
        if progress is not None and k % 100_000 == 0:
            progress(k)
        if k == n_inputs // 2:
            gc.collect()
            rss_mid = rss_kb()
    drivers.close()
    elapsed = time.perf_counter() - t0
    gc.collect()
    rss1 = rss_kb()
    codec_exceptions = sum(unexpected.values())
    for e in drivers.errors:  # the scheduler caught these in a driver's handler
        unexpected[f"driver {e.owner}: {type(e.error).__name__}"] += 1
        if len(first) < 10:
            first.append(f"driver {e.owner}: {type(e.error).__name__}: {e.error}")
    return {
        "inputs_count": n_inputs, "driver_inputs_count": drivers.fed,
        "unexpected_exceptions_count": codec_exceptions + drivers.rt.scheduler.error_count,
        "rss_before_mb": round(rss0 / 1024, 1), "rss_half_mb": round((rss_mid or rss0) / 1024, 1),
        "rss_after_mb": round(rss1 / 1024, 1), "elapsed_s": round(elapsed, 1),
        "inputs_per_s_hz": round(n_inputs / elapsed) if elapsed else 0,
        "decode_errors_count": sum(sum(d.errors.values()) for d in drivers.drivers.values()),
        "log_lines_count": lines.lines,
        "by_target": dict(per_target), "unexpected": dict(unexpected), "first": first,
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--inputs", type=int, default=1_000_000, help="how many mutated inputs")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--driver-every", type=int, default=10,
                    help="every N-th input also goes through its driver")
    ap.add_argument("--json", action="store_true", help="print one JSON object")
    args = ap.parse_args()
    if not REALDATA.is_dir():
        sys.exit(f"bench_fuzz: the seeds are real captures in {REALDATA}, which is not there")
    res = run(args.inputs, args.seed, args.driver_every,
              None if args.json else lambda k: print(f"  {k} inputs ...", file=sys.stderr))
    fig = Figures("bench fuzz", inputs={"realdata": str(REALDATA), "seed": args.seed,
                                        "driver_every": args.driver_every,
                                        "by_target": res["by_target"]})
    for name in ("inputs_count", "driver_inputs_count", "unexpected_exceptions_count",
                 "decode_errors_count", "log_lines_count", "rss_before_mb", "rss_half_mb", "rss_after_mb",
                 "elapsed_s", "inputs_per_s_hz"):
        fig.add(name, res[name])
    if args.json:
        print(fig.to_json())
    else:
        from rich.console import Console

        Console().print(fig.table())
        for line in res["first"]:
            print(line)
    sys.exit(1 if res["unexpected_exceptions_count"] else 0)


if __name__ == "__main__":
    main()
