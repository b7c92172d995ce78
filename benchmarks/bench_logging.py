"""Recording throughput under a full sensor load, against rosbags' bare writer.

Load (per second of sensor time): URG-04LX scans at 10 Hz (682 ranges), MTi at 400 Hz, GNSS
at 20 Hz, a 1280×720 RGB-D camera at 30 Hz, two drives' PDOs at 100 Hz (two TPDO CAN frames +
one MotorState each), plus the raw wire chunks of the serial devices (SCIP frame, MTData2
packet, NMEA sentences) as the drivers publish them.

Methods, all writing rosbag2/MCAP with zstd chunks unless named otherwise:

- ``recorder_raw_images``: agrihil's Recorder, lockstep (synchronous: conversion to ROS,
  CDR serialisation, write) with colour as rgb8 Image and depth as 32FC1 — exact;
- ``recorder_jpeg_16uc1``: the same with colour as JPEG CompressedImage and depth as 16UC1 mm;
- ``recorder_live_*``: the recorder as on the vehicle (wall clock, bounded queue, writer
  thread) under the load published in real time: what it had to drop, by percentage;
- ``rosbags_writer_zstd`` / ``rosbags_writer_none``: rosbags' Writer alone, fed the CDR bytes
  the recorder produced (serialisation not timed) — the floor our overhead sits on.

``realtime_factor_x`` is sensor seconds recorded per wall second: below 1 the disk side cannot
keep up with the load and a live recorder would drop (and say so).

    python benchmarks/bench_logging.py [--seconds 2] [--json]
"""

from __future__ import annotations

import argparse
import shutil
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from agrihil.figures import Figures  # noqa: E402
from agrihil.logging import rosmsgs  # noqa: E402
from agrihil.logging.recorder import BagWriter, Recorder, WriterOptions  # noqa: E402
from agrihil.messages import (  # noqa: E402
    CameraIntrinsics, CanFrame, DriveState, FixQuality, GnssFix, ImuSample, LaserScan, MotorState,
    RawChunk, RgbdFrame,
)
from agrihil.runtime import Component, Runtime  # noqa: E402

RATES = {"scan": 10, "imu": 400, "fix": 20, "rgbd": 30, "pdo": 100}
# bus messages per sensor second: scan+raw, imu+raw, fix+raw, rgbd, 2 drives x (2 PDOs + state)
BUS_MESSAGES_PER_S = (2 * RATES["scan"] + 2 * RATES["imu"] + 2 * RATES["fix"] + RATES["rgbd"]
                      + 2 * 3 * RATES["pdo"])
LIVE_QUEUE_MB = 128  # ~20 raw RGB-D frames: small, so a short run shows the drop accounting


class Load(Component):
    """Publishes the full sensor load on the bus at the devices' rates."""

    def __init__(self) -> None:
        super().__init__("load")
        rng = np.random.default_rng(0)
        self.rgb = rng.integers(0, 255, (720, 1280, 3), dtype=np.uint8)
        # a smooth scene compresses like a real one; pure noise would not
        yy, xx = np.mgrid[0:720, 0:1280]
        self.rgb = ((self.rgb // 8) + np.stack([xx // 6, yy // 4, (xx + yy) // 9], -1)
                    .astype(np.uint8)).astype(np.uint8)
        self.depth = (1.0 + yy / 720.0 * 8.0 + rng.normal(0, 0.01, (720, 1280))).astype(np.float32)
        self.k = CameraIntrinsics(1280, 720, 900.0, 900.0, 640.0, 360.0)
        self.scan_raw = b"MD0044072501000\n99b\n" + b"0C0C0C0C" * 170 + b"\n\n"
        self.mt2 = bytes(range(256))[:98]
        self.n = 0

    def on_start(self) -> None:
        self.every(1 / RATES["scan"], self.scan)
        self.every(1 / RATES["imu"], self.imu)
        self.every(1 / RATES["fix"], self.fix)
        self.every(1 / RATES["rgbd"], self.rgbd)
        self.every(1 / RATES["pdo"], self.pdo)

    def scan(self) -> None:
        t = self.now_ns()
        r = (2 + np.sin(np.arange(682) / 30 + t / 1e9)).astype(np.float32)
        self.publish("/front_lidar/raw", RawChunk(t, "front_lidar", self.scan_raw))
        self.publish("/front_lidar/scan", LaserScan(t, t, "front_lidar", -2.08, 0.00614, 9.8e-5,
                                                    0.1, 0.02, 5.6, r))

    def imu(self) -> None:
        t = self.now_ns()
        self.publish("/ahrs/raw", RawChunk(t, "ahrs", self.mt2))
        self.publish("/ahrs/imu", ImuSample(t, t, "ahrs", (0.0, 0.0, 0.0, 1.0), (0.0, 0.0, 0.1),
                                            (0.0, 0.0, 9.81), packet_counter=self.n % 65536))
        self.n += 1

    def fix(self) -> None:
        t = self.now_ns()
        self.publish("/gnss/raw", RawChunk(t, "gnss", b"$GPGGA,123519,4807.038,N,01131.000,E,4,"
                                                       b"08,0.9,545.4,M,46.9,M,1.0,0001*4F\r\n"))
        self.publish("/gnss/fix", GnssFix(t, t, "gnss", 48.1, 11.5, 545.4, FixQuality.RTK_FIXED,
                                          8, 0.9))

    def rgbd(self) -> None:
        t = self.now_ns()
        self.publish("/camera/rgbd", RgbdFrame(t, t, "camera_optical", self.rgb, self.depth,
                                               self.k))

    def pdo(self) -> None:
        t = self.now_ns()
        for node, dev in ((2, "left_drive"), (3, "right_drive")):
            for cob in (0x180, 0x280):
                self.publish("/can0/raw", CanFrame(t, t, "can0", cob + node, bytes(8)))
            self.publish(f"/{dev}/state", MotorState(t, t, dev, 1, DriveState.ENABLED, 3.0, 1.0))


class Capture(BagWriter):
    """A BagWriter that also keeps what it was given, for the bare-writer comparison."""

    def __init__(self, *a, **kw) -> None:
        super().__init__(*a, **kw)
        self.kept: list[tuple[str, str, int, bytes]] = []

    def write(self, topic, msgtype, log_ns, data) -> None:
        self.kept.append((topic, msgtype, log_ns, data))
        super().write(topic, msgtype, log_ns, data)


def run_recorder(out: Path, seconds: float, color: str, depth: str,
                 capture: bool = False) -> tuple[float, BagWriter]:
    opts = WriterOptions(color_format=color, depth_encoding=depth, disk_floor_mb=0,
                         split_size_mb=None)
    writer = (Capture if capture else BagWriter)(out, opts)
    rt = Runtime("lockstep")
    rt.add(Recorder(out, writer=writer))
    rt.add(Load())
    t0 = time.perf_counter()
    rt.run_for(seconds)
    rt.stop()
    return time.perf_counter() - t0, writer


def run_live(out: Path, seconds: float, color: str, depth: str) -> tuple[float, Recorder]:
    """The recorder as on the vehicle: live clock, writer thread, bounded queue (drops counted)."""
    opts = WriterOptions(color_format=color, depth_encoding=depth, disk_floor_mb=0,
                         split_size_mb=None)
    rt = Runtime("live")
    rec = Recorder(out, options=opts, queue_bytes_max=LIVE_QUEUE_MB * 1024 * 1024)
    rt.add(rec)
    rt.add(Load())
    t0 = time.perf_counter()
    rt.run_for(seconds)
    rt.stop()  # drains the queue
    return time.perf_counter() - t0, rec


def run_bare(out: Path, kept: list[tuple[str, str, int, bytes]], compress: bool) -> float:
    from rosbags.rosbag2 import CompressionFormat, CompressionMode, StoragePlugin, Writer

    t0 = time.perf_counter()
    w = Writer(out, version=9, storage_plugin=StoragePlugin.MCAP)
    if compress:
        w.set_compression(CompressionMode.STORAGE, CompressionFormat.ZSTD)
    with w:
        conns = {}
        store = rosmsgs.typestore()
        for topic, typ, ts, data in kept:
            c = conns.get((topic, typ))
            if c is None:
                c = conns[(topic, typ)] = w.add_connection(topic, typ, typestore=store)
            w.write(c, ts, data)
    return time.perf_counter() - t0


def size_mb(path: Path) -> float:
    return sum(p.stat().st_size for p in path.rglob("*.mcap")) / 1e6


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=2.0, help="sensor seconds to record")
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args()
    tmp = Path(tempfile.mkdtemp(prefix="bench-logging-"))
    try:
        fig = Figures("bench_logging", inputs={"sensor_seconds": args.seconds, "rates_hz": RATES,
                                               "camera": "1280x720 rgb8 + 32FC1 depth",
                                               "live_queue_mb": LIVE_QUEUE_MB})
        wall, w = run_recorder(tmp / "raw", args.seconds, "raw", "32FC1", capture=True)
        kept = w.kept
        n = len(kept)
        in_mb = sum(len(k[3]) for k in kept) / 1e6
        fig.add("load_mbps", round(in_mb / args.seconds, 1))
        fig.add("load_messages_hz", round(n / args.seconds, 1))
        results = {"recorder_raw_images": (wall, size_mb(tmp / "raw"), n, in_mb)}
        wall2, w2 = run_recorder(tmp / "jpg", args.seconds, "jpeg", "16UC1")
        results["recorder_jpeg_16uc1"] = (wall2, size_mb(tmp / "jpg"), w2.counts.total(),
                                          w2.bytes_written / 1e6)
        for color, depth in (("raw", "32FC1"), ("jpeg", "16UC1")):
            name = f"recorder_live_{'raw_images' if color == 'raw' else 'jpeg_16uc1'}"
            wall4, rec = run_live(tmp / name, args.seconds, color, depth)
            st = rec.stats
            got = st.received.total()
            fig.add("dropped_pct", round(100.0 * st.dropped.total() / max(1, got), 1), name)
            # the live scheduler skips ticks it is too late for (GIL contention with the
            # writer thread): how much of the nominal load was published at all
            expected = args.seconds * BUS_MESSAGES_PER_S
            fig.add("published_pct", round(100.0 * got / expected, 1), name)
            fig.add("dropped_rgbd_pct", round(100.0 * st.dropped["/camera/rgbd"]
                                              / max(1, st.received["/camera/rgbd"]), 1), name)
            results[name] = (wall4, size_mb(tmp / name), st.written.total(),
                             rec.writer.bytes_written / 1e6)
        for comp in (True, False):
            name = "rosbags_writer_zstd" if comp else "rosbags_writer_none"
            dst = tmp / name
            wall3 = run_bare(dst, kept, comp)
            results[name] = (wall3, size_mb(dst), n, in_mb)
        for m, (wt, mb, count, data_mb) in results.items():
            fig.add("wall_time_s", round(wt, 3), m)
            fig.add("realtime_factor_x", round(args.seconds / wt, 2), m)
            fig.add("throughput_mbps", round(data_mb / wt, 1), m)
            fig.add("throughput_messages_hz", round(count / wt, 0), m)
            fig.add("file_size_mb", round(mb, 1), m)
        fig.print(as_json=args.json)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


if __name__ == "__main__":
    main()
