"""Decoder edge cases a fuzzer found: overflowing GST σ, u-blox epoch order, garbage that grows
the rate-limited warning set, non-finite Xbus quaternions, SCIP garbage fed a byte per read."""

from __future__ import annotations

import logging
import math
import struct
import tracemalloc

import numpy as np
import pytest

from agrihil.clock import NS_PER_S
from agrihil.config import Device
from agrihil.drivers.gnss import nmea
from agrihil.drivers.hokuyo import scip
from agrihil.drivers.pairs import build_pair
from agrihil.drivers.xsens import xbus
from agrihil.drivers.xsens.xbus import MID, XDI
from agrihil.messages import RawChunk
from agrihil.runtime import Runtime


def _replay(driver: str, chunks: list[bytes], period_s: float = 0.01, **opts):
    """The driver of ``driver`` fed ``chunks`` one every ``period_s`` by a muted emulator;
    returns (runtime, driver, published messages by topic suffix)."""
    rt = Runtime("lockstep")
    drv, emu = build_pair(driver, Device(driver=driver, url=f"mem://{driver}", options=opts), None, "mem")
    rt.add(emu)
    rt.add(drv)
    rt.start()
    got: dict[str, list] = {}
    rt.bus.subscribe_pattern(f"/{driver}/*", lambda t, m: got.setdefault(t.rsplit("/", 1)[1], []).append(m))
    emu.replay_raw(RawChunk(int((i + 1) * period_s * NS_PER_S), driver, c) for i, c in enumerate(chunks))
    rt.run_for(period_s * (len(chunks) + 2) + 0.1)
    return rt, drv, got


# --------------------------------------------------------------------------- GNSS

GGA = "GNGGA,{t},3154.0000,N,11712.0000,E,4,18,0.6,40.0,M,0.0,M,1.0,0001"


def _epoch(t: str, sigma: str = "0.02") -> bytes:
    return (nmea.with_checksum(GGA.format(t=t))
            + nmea.with_checksum(f"GNGST,{t},0.1,0.1,0.1,0.0,{sigma},0.02,0.03"))


def test_gst_sigma_whose_square_overflows_is_a_counted_decode_error():
    bad = nmea.parse(nmea.with_checksum("GNGST,120000.00,0.1,0.1,0.1,0.0,1.4e154,0.02,0.03"))
    assert isinstance(bad, nmea.NmeaError) and "sigma_lat" in bad.reason
    # the bad GST shares one read with its GGA and the next epoch: nothing of it is lost
    rt, drv, got = _replay("gnss", [_epoch("120000.00", "1.4e154") + _epoch("120000.10")], rate_hz=10)
    rt.stop()
    assert rt.scheduler.error_count == 0
    assert drv.errors["bad_field"] == 1
    fixes = got["fix"]
    assert [f.utc_time_s for f in fixes] == [43200.0, 43200.1]
    assert fixes[0].position_covariance is None  # no GST covariance for the first epoch
    assert fixes[1].position_covariance[0] == pytest.approx(0.02 ** 2)


def test_every_sentence_of_a_time_of_fix_joins_its_epoch(realdata):
    """Every gpsd capture through the driver at the default epoch gap: no sentence is thrown away
    as late (the ZED-F9P sends ~2.6 kB of GSV/GLL between GGA and GST/ZDA; before, 58 of 58),
    and every ZED-F9P fix carries its GST covariance (σ_lat 2.3 m, σ_lon 3.5 m, σ_alt 4.0 m in
    the first epoch)."""
    for log in sorted((realdata / "gpsd").glob("*.log")):
        raw = log.read_bytes()
        rt, drv, got = _replay("gnss", [raw[i:i + 200] for i in range(0, len(raw), 200)], rate_hz=10)
        rt.stop()
        assert drv.counts["late_sentence"] == 0, log.name
        if log.name == "ublox-zed-f9p-nmea.log":
            fixes = got["fix"]
            assert len(fixes) == raw.count(b"GST,") == 29
            assert all(f.position_covariance is not None for f in fixes)
            assert fixes[0].position_covariance[0] == pytest.approx(3.5 ** 2)  # east = σ_lon
            assert fixes[0].position_covariance[4] == pytest.approx(2.3 ** 2)


def test_distinct_corrupted_sentences_keep_the_warning_set_and_log_small(caplog):
    """5 000 sentences with garbage in their type and a bad checksum: one log line per kind
    (not one each), a bounded once-only set, flat memory; every one still counted."""
    rng = np.random.default_rng(1)
    alpha = np.frombuffer(b"ABCDEFGHIJKLMNOPQRSTUVWXYZ0123456789#%&", dtype=np.uint8)
    heads = rng.choice(alpha, size=(5000, 5)).tobytes()
    lines = [b"$" + heads[5 * k:5 * k + 5] + b",123519,4807.038,N*00\r\n" for k in range(5000)]
    chunks = [b"".join(lines[i:i + 100]) for i in range(0, len(lines), 100)]
    caplog.set_level(logging.WARNING, logger="agrihil")
    tracemalloc.start()
    try:
        rt, drv, _ = _replay("gnss", chunks, rate_hz=10)
        grown, _peak = tracemalloc.get_traced_memory()
    finally:
        tracemalloc.stop()
    assert drv.errors["bad_checksum"] == 5000
    assert len(drv._said) <= 12
    assert len([r for r in caplog.records if "bad checksum" in r.getMessage()]) <= 12
    assert grown < 400_000  # before: 4 999 entries and lines, 1.1 MB traced
    rt.stop()


def test_a_driver_rearming_its_epoch_timer_keeps_few_timers():
    """The epoch timer is re-armed on every read: the component's timer list must not keep
    every one it ever made (before: one Handle per read, for the life of the run)."""
    chunks = [_epoch(f"12{k // 600 % 60:02d}{k // 10 % 60:02d}.{k % 10}0") for k in range(3000)]
    rt, drv, got = _replay("gnss", chunks, period_s=0.1, rate_hz=10)
    assert len(got["fix"]) == 3000
    assert len(drv._timers) < 200
    rt.stop()


# --------------------------------------------------------------------------- Xbus


def _quat_item(values: tuple[float, ...], fmt: str, precision: int) -> bytes:
    data = struct.pack(f">4{fmt}", *values)
    return struct.pack(">HB", XDI.QUATERNION | precision, len(data)) + data


@pytest.mark.parametrize("values,fmt,precision", [
    ((math.nan, 0.0, 0.0, 1.0), "f", 0),
    ((math.inf, 0.0, 0.0, 0.0), "d", 3),
    ((1e200, 1e200, 0.0, 0.0), "d", 3),  # finite, but its squared norm overflows
    ((0.0, 0.0, 0.0, 0.0), "f", 0),  # no rotation can be made of it
])
def test_unusable_xbus_quaternion_is_rejected_and_counted(values, fmt, precision):
    counter = struct.pack(">HBH", XDI.PACKET_COUNTER, 2, 7)
    d = xbus.decode_mtdata2(counter + _quat_item(values, fmt, precision))
    assert d.bad_items == 1 and d.get("quaternion") is None and d.get("packet_counter") == 7
    assert xbus.to_imu_sample(d, stamp_ns=0, recv_ns=0, frame_id="imu").orientation is None
    frame = xbus.encode_frame(MID.MTDATA2, counter + _quat_item(values, fmt, precision))
    rt, drv, got = _replay("xsens", [frame])
    rt.stop()
    assert drv.errors["bad_item"] == 1
    assert [m.orientation for m in got["imu"]] == [None]


def test_xbus_rotation_matrix_that_is_no_rotation_is_rejected():
    data = struct.pack(">9d", 1e300, 0, 0, 0, 1e300, 0, 0, 0, 1.0)  # before: NaN orientation
    d = xbus.decode_mtdata2(struct.pack(">HB", XDI.ROTATION_MATRIX | 3, len(data)) + data)
    assert d.bad_items == 1 and d.get("rotation_matrix") is None


def test_a_good_xbus_quaternion_still_passes():
    d = xbus.decode_mtdata2(_quat_item((1.0, 0.0, 0.0, 0.0), "f", 0))
    assert d.bad_items == 0 and d.get("quaternion") == (1.0, 0.0, 0.0, 0.0)


# --------------------------------------------------------------------------- SCIP


class _CountingBuffer(bytearray):
    """A bytearray that adds up how many bytes its ``find`` calls had to look at."""

    searched = 0

    def find(self, sub, start=0, *rest):  # type: ignore[override]
        type(self).searched += len(self) - start
        return super().find(sub, start, *rest)


def test_scip_decoder_searches_each_byte_once_when_fed_a_byte_per_read():
    junk = np.random.default_rng(7).integers(0, 256, 16384, dtype=np.uint8).tobytes()
    junk = junk.replace(b"\n", b"x")  # no reply boundary at all: the buffer only grows
    dec = scip.ScipDecoder()
    dec._buf = _CountingBuffer()
    _CountingBuffer.searched = 0
    for i in range(len(junk)):
        dec.feed(junk[i:i + 1])
    assert _CountingBuffer.searched <= 2 * len(junk)  # before: n²/2, 134 M for 16 KiB


def test_scip_reply_fed_a_byte_per_read_decodes_as_when_fed_whole():
    p = scip.MODELS["URG-04LX"]
    req = scip.ScanRequest("MD", 44, 725, 1, 0, 0)
    ranges = np.arange(p.amin, p.amax + 1, dtype=np.int64) % 4000 + 20
    scans = [scip.encode_scan(req, "99", 1234 + k, ranges) for k in range(2)]
    wire = b"\n" + scans[0] + b"garbage\n\n" + scans[1]
    whole = scip.ScipDecoder().feed(wire)
    dec = scip.ScipDecoder()
    bytewise = [r for i in range(len(wire)) for r in dec.feed(wire[i:i + 1])]
    assert len(whole) == 2 and dec.counts["truncated"] == 1
    assert [(r.echo, r.body) for r in bytewise] == [(r.echo, r.body) for r in whole]
    # each reply was complete with its last byte: it began its own length before the read end
    assert [r.pending for r in bytewise] == [len(s.replace(b"\r", b"")) for s in scans]
