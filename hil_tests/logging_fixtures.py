"""Synthetic sensor traffic for the logging tests: a component publishing a small vehicle's
worth of messages at fixed rates (scans, IMU, fixes, raw bytes, CAN, rows, diagnostics)."""

from __future__ import annotations

import math

import numpy as np

from agrihil.messages import (
    CanFrame, Diagnostic, DiagnosticLevel, FixQuality, GnssFix, ImuSample, LaserScan, RawChunk,
    RowEstimate, RowLine,
)
from agrihil.runtime import Component


def scan(t_ns: int, k: int, n: int = 181) -> LaserScan:
    r = (2.0 + 0.5 * np.sin(np.arange(n) / 10 + k / 5)).astype(np.float32)
    r[k % n] = np.nan
    return LaserScan(t_ns, t_ns + 1_000_000, "front_lidar", -math.pi / 2, math.pi / (n - 1),
                     1e-4, 0.1, 0.02, 5.6, r)


def imu(t_ns: int, k: int) -> ImuSample:
    return ImuSample(t_ns, t_ns + 100_000, "ahrs", (0.0, 0.0, math.sin(k / 100), math.cos(k / 100)),
                     (0.001 * k, 0.0, 0.1), (0.0, 0.1, 9.81), packet_counter=k % 65536,
                     device_time=k * 100)


def fix(t_ns: int, k: int) -> GnssFix:
    return GnssFix(t_ns, t_ns + 2_000_000, "gnss", 52.0 + k * 1e-7, 5.0 + k * 1e-7, 10.0 + k * 0.01,
                   FixQuality.RTK_FIXED, 18, 0.6)


class Traffic(Component):
    """Publishes at ``scale`` × (scan 10 Hz, imu 100 Hz, fix 20 Hz, raw 10 Hz, can 50 Hz,
    rows 10 Hz) and one Diagnostic per second; counts what it published by topic."""

    def __init__(self, name: str = "traffic", scale: float = 1.0) -> None:
        super().__init__(name)
        self.scale = scale
        self.k: dict[str, int] = {}
        self.sent: dict[str, int] = {}

    def on_start(self) -> None:
        for topic, hz in (("/front_lidar/scan", 10), ("/ahrs/imu", 100), ("/gnss/fix", 20),
                          ("/front_lidar/raw", 10), ("/can0/raw", 50), ("/rows/lidar", 10),
                          ("/traffic_diag", 1)):
            self.every(1.0 / (hz * self.scale), self._tick, topic)

    def _tick(self, topic: str) -> None:
        k = self.k.get(topic, 0)
        self.k[topic] = k + 1
        t = self.now_ns()
        msg: object
        if topic == "/front_lidar/scan":
            msg = scan(t, k)
        elif topic == "/ahrs/imu":
            msg = imu(t, k)
        elif topic == "/gnss/fix":
            msg = fix(t, k)
        elif topic == "/front_lidar/raw":
            msg = RawChunk(t, "front_lidar", b"MD0044072501000\n" + bytes([k % 256]) * 64)
        elif topic == "/can0/raw":
            msg = CanFrame(t, t, "can0", 0x181 + k % 2, bytes([k % 256, 1, 2, 3]))
        elif topic == "/rows/lidar":
            msg = RowEstimate(t, "lidar", (RowLine(1, (1.0, 0.3, 0.0), (1.0, 0.0, 0.0), 0.9),),
                              True, 0.3 - k * 0.001, 0.01, -0.1)
        else:
            topic = "/diagnostics"
            msg = Diagnostic(t, "front_lidar", DiagnosticLevel.OK, "streaming",
                             (("bad_checksum_count", str(k)), ("rate_hz", "10.0")))
        self.sent[topic] = self.sent.get(topic, 0) + 1
        self.publish(topic, msg)
