"""Devices that deliver nothing: a silent device is WARN then ERROR on /diagnostics with one log
line naming it and what was expected; one that cannot be opened is ERROR with the OS's reason
and retried; the reconnect backoff is capped near the device's restart time."""

from __future__ import annotations

import logging
import math
import os

import pytest

from agrihil.clock import NS_PER_S
from agrihil.config import Device
from agrihil.drivers.gnss.emulator import GnssSample
from agrihil.drivers.pairs import build_pair
from agrihil.drivers.registry import build_driver
from agrihil.drivers.sources import SequenceSource
from agrihil.drivers.transport import Link, LinkState, parse_url, reconnect_cap_s
from agrihil.messages import DiagnosticLevel, FixQuality, GnssFix, GnssHeading
from agrihil.runtime import Component, Runtime

HEALTH_KEYS = {"health", "reason", "expected", "where", "link", "frames", "bytes_in", "silent_s",
               "last_data_ns", "last_frame_ns", "reconnects"}


def write_rig(tmp_path, devices: str):
    """A differential robot's vehicle file in ``tmp_path`` with ``devices`` (YAML lines)."""
    cfg = tmp_path / "rig.yaml"
    cfg.write_text("name: rig\nkind: differential\n"
                   "dimensions: {length_m: 1.0, width_m: 1.0, track_m: 0.8, wheel_radius_m: 0.2}\n"
                   f"devices:{devices}recording: {{disk_floor_mb: 1}}\n")
    return cfg


def _status(diags, name):
    """The per-second status Diagnostics of one device (those carrying the health keys)."""
    return [d for d in diags if d.name == name and d.value("health") is not None]


def _fixes(n, rate=10):
    out = []
    for k in range(n):
        t = int(k * NS_PER_S / rate)
        out.append(GnssSample(t, GnssFix(t, t, "truth", 31.9, 117.2, 40.0, FixQuality.RTK_FIXED,
                                         18, 0.6, (0.0001, 0, 0, 0, 0.0004, 0, 0, 0, 0.0009),
                                         1.25, math.radians(60.0), None, None),
                              GnssHeading(t, t, "truth", 0.5)))
    return out


def test_silent_gnss_is_warn_then_error_with_one_log_line_each(caplog):
    """A port that opens and never sends a byte is not OK: WARN after 1 s, ERROR after 3 s,
    and only the changes are logged, not every second."""
    rt = Runtime("lockstep")
    diags = []
    rt.bus.subscribe("/diagnostics", diags.append)
    rt.add(build_driver("gnss", Device(driver="gnss", url="mem://gnss",
                                       options={"rate_hz": 10, "protocol": "nmea"})))
    with caplog.at_level(logging.WARNING, logger="agrihil"):
        rt.run_for(10.0)
    st = _status(diags, "gnss")
    assert len(st) == 10 and HEALTH_KEYS <= {k for k, _ in st[0].values}
    assert [int(d.level) for d in st] == [0, 1, 1, 2, 2, 2, 2, 2, 2, 2]
    assert st[3].message == "no bytes for 4.0 s on mem://gnss (expected 10 Hz NMEA)"
    assert st[3].value("health") == "silent" and st[3].value("frames") == "0"
    assert st[3].value("last_data_ns") == "-1" and st[3].value("expected") == "10 Hz NMEA"
    lines = [r.getMessage() for r in caplog.records if r.getMessage().startswith("gnss:")]
    assert lines == ["gnss: no bytes for 2.0 s on mem://gnss (expected 10 Hz NMEA)",
                     "gnss: no bytes for 4.0 s on mem://gnss (expected 10 Hz NMEA)"]


def test_frozen_device_goes_silent_then_recovers_and_health_summary_counts_frames(caplog):
    rt = Runtime("lockstep")
    dev = Device(driver="gnss", url="mem://gnss", options={
        "rate_hz": 10, "faults": {"freeze": [{"start_s": 2.0, "duration_s": 4.0}]}})
    drv, emu = build_pair("gnss", dev, SequenceSource(_fixes(100)), "mem")
    rt.add(emu)
    rt.add(drv)
    diags = []
    rt.bus.subscribe("/diagnostics", diags.append)
    with caplog.at_level(logging.WARNING, logger="agrihil"):
        rt.run_for(2.0)
        h = drv.health()
        assert h.state == "ok" and h.level == DiagnosticLevel.OK and h.frames >= 19
        rt.run_for(3.9)
        h = drv.health()
        assert h.state == "silent" and h.level == DiagnosticLevel.ERROR
        assert h.last_data_ns is not None and h.last_data_ns <= 2 * NS_PER_S
        rt.run_for(2.1)
    assert drv.health().state == "ok"
    levels = [int(d.level) for d in _status(diags, "gnss")]
    assert levels[:2] == [0, 0] and 1 in levels and 2 in levels and levels[-1] == 0
    lines = [r.getMessage() for r in caplog.records if r.getMessage().startswith("gnss:")]
    assert lines[-1] == "gnss: delivering again on mem://gnss" and len(lines) == 3


def test_bytes_that_decode_to_nothing_count_as_silence():
    """A wrong baud rate: bytes arrive, nothing decodes."""

    class Noise(Component):
        def on_start(self):
            self.link = Link("mem://ahrs", "ahrs", "device", record=False)
            self.link.open(self, lambda d, t: None)
            self.every(0.01, lambda: self.link.write(b"\x00\x7f" * 20))

    rt = Runtime("lockstep")
    diags = []
    rt.bus.subscribe("/diagnostics", diags.append)
    rt.add(Noise("noise"))
    rt.add(build_driver("ahrs", Device(driver="xsens", url="mem://ahrs")))
    rt.run_for(4.0)
    last = _status(diags, "ahrs")[-1]
    assert last.level == DiagnosticLevel.ERROR and last.value("health") == "silent"
    assert "nothing decoded for 4.0 s on mem://ahrs (expected 100 Hz MTData2)" in last.message


def test_absent_serial_device_is_error_with_the_os_reason_and_retried():
    rt = Runtime("live")
    diags = []
    rt.bus.subscribe("/diagnostics", diags.append)
    drv = rt.add(build_driver("gnss", Device(driver="gnss", url="serial:///dev/ttyAGRIHIL_NONE",
                                             options={"rate_hz": 10})))
    drv.diag_period_s = 0.3
    rt.run_for(1.6)
    rt.stop()
    st = _status(diags, "gnss")
    assert st and all(d.level == DiagnosticLevel.ERROR for d in st)
    assert st[-1].value("health") == "no_device"
    assert st[-1].message.startswith("cannot open /dev/ttyAGRIHIL_NONE: ")
    assert "No such file or directory" in st[-1].message and "expected 10 Hz NMEA/UBX" in st[-1].message
    retries = [d for d in diags if d.message.startswith("reconnecting")]
    assert len(retries) >= 4  # 0.1, 0.2, 0.4, 0.8 s: it keeps trying


def test_pty_whose_emulator_never_writes_is_silent(tmp_path):
    """Real-time: the device end of a pty is there (the port opens) but never writes."""

    class Mute(Component):
        def on_start(self):
            self.link = Link(f"pty://{tmp_path}/gnss", "gnss", "device", record=False)
            self.link.open(self, lambda d, t: None)

        def on_stop(self):
            self.link.close()

    rt = Runtime("live")
    rt.add(Mute("mute"))
    rt.start()
    assert os.path.islink(tmp_path / "gnss")
    diags = []
    rt.bus.subscribe("/diagnostics", diags.append)
    drv = build_driver("gnss", Device(driver="gnss", url=f"pty://{tmp_path}/gnss",
                                      options={"rate_hz": 10}))
    drv.diag_period_s, drv.silence_warn_s, drv.silence_error_s = 0.25, 0.4, 0.9
    rt.add(drv)
    rt.run_for(1.3)
    rt.stop()
    st = _status(diags, "gnss")
    assert st[-1].level == DiagnosticLevel.ERROR and st[-1].value("link") == "open"
    assert f"on {tmp_path}/gnss (expected 10 Hz NMEA/UBX)" in st[-1].message
    assert any(d.level == DiagnosticLevel.WARN for d in st)


# --------------------------------------------------------------------------- backoff


class _End(Component):
    def __init__(self, name, url, side):
        super().__init__(name)
        self.link = Link(url, "dev", side)

    def on_start(self):
        self.link.open(self, lambda d, t: None)


@pytest.mark.parametrize("url, cap", [("mem://dev", 1.0), ("mem://dev?reconnect_max_s=0.3", 0.3)])
def test_reconnect_backoff_is_capped_near_the_restart_time(url, cap):
    """An 8 s outage is over (the link open again) within the cap of the replug, not 5 s later."""
    rt = Runtime("lockstep")
    host = rt.add(_End("host", url, "host"))
    dev = rt.add(_End("device", "mem://dev", "device"))
    diags = []
    rt.bus.subscribe("/diagnostics", diags.append)
    rt.start()
    rt.scheduler.call_at(NS_PER_S, dev.link.unplug)
    rt.scheduler.call_at(9 * NS_PER_S, dev.link.replug)
    t_open = []
    rt.scheduler.call_every(NS_PER_S // 100, lambda: (
        t_open.append(rt.clock.now_ns()) if host.link.state == LinkState.OPEN
        and rt.clock.now_ns() > 9 * NS_PER_S and not t_open else None))
    rt.run_until(15 * NS_PER_S)
    delays = [float(d.value("retry_in_s")) for d in diags if d.message.startswith("reconnecting")]
    assert max(delays) == pytest.approx(cap)
    assert t_open and (t_open[0] - 9 * NS_PER_S) / 1e9 <= cap + 0.011


def test_reconnect_cap_defaults_per_transport():
    assert reconnect_cap_s(parse_url("serial:///dev/ttyUSB0?baudrate=115200")) == 1.0
    assert reconnect_cap_s(parse_url("tcp://192.168.0.10:10940")) == 3.0
    assert reconnect_cap_s(parse_url("tcp://192.168.0.10:10940?reconnect_max_s=8")) == 8.0


# --------------------------------------------------------------------------- CAN bus absent


def test_absent_can_bus_is_error_and_retried_in_the_driver():
    rt = Runtime("live")
    diags, states = [], []
    rt.bus.subscribe("/diagnostics", diags.append)
    rt.bus.subscribe("/m/state", states.append)
    rt.add(build_driver("m", Device(driver="cia402", url="can://socketcan/agrihil_none0",
                                    options={"node_id": 2, "eds": "agrihil_cia402_servo.eds"})))
    rt.run_for(0.8)  # on_start does not raise: the bus is retried at 0.1, 0.2, 0.4 s
    rt.stop()
    errs = [d for d in diags if d.name == "m" and d.level == DiagnosticLevel.ERROR]
    assert len(errs) >= 3 and errs[0].message.startswith("cannot open CAN bus socketcan:agrihil_none0: ")
    assert [d.value("retry_in_s") for d in errs[:3]] == ["0.10", "0.20", "0.40"]
    assert states and states[-1].state == "offline"
    assert states[-1].faults[0].startswith("cannot open CAN bus socketcan:agrihil_none0: ")


def test_record_keeps_recording_the_serial_devices_without_the_can_bus(tmp_path):
    """The README's promise: a missing CAN bus does not abort the recording."""
    import json
    import subprocess
    import sys
    from pathlib import Path

    cfg = write_rig(tmp_path, f"""
  ahrs:
    driver: xsens
    url: pty://{tmp_path}/ahrs
    emulate: true
    options: {{rate_hz: 100}}
  left_drive:
    driver: cia402
    url: can://socketcan/agrihil_none0?bitrate=500000
    options: {{node_id: 2, eds: agrihil_cia402_servo.eds}}
""")
    root = Path(__file__).resolve().parents[1]

    def cli(*args):
        return subprocess.run([sys.executable, "-m", "agrihil", *args], cwd=root,
                              capture_output=True, text=True, timeout=120)

    r = cli("record", "--config", str(cfg), "--out", str(tmp_path / "rec"), "--duration", "2")
    assert r.returncode == 0, r.stderr
    assert "left_drive: cannot open CAN bus socketcan:agrihil_none0" in r.stderr
    rep = json.loads(cli("info", str(tmp_path / "rec"), "--json").stdout)
    counts = {t["topic"]: t["count"] for t in rep["topics"]}
    assert counts["/ahrs/imu"] >= 50 and counts["/left_drive/state"] >= 1
