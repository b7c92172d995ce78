"""Hokuyo SCIP 2.0: codec against spec vectors and a real URG-04LX reply; driver against its
emulator in lockstep (mem://), over a real pseudo-terminal, and a UST-10LX over loopback TCP."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from agrihil.clock import NS_PER_MS, NS_PER_S
from agrihil.config import Device
from agrihil.drivers.hokuyo import scip
from agrihil.drivers.pairs import build_pair
from agrihil.drivers.sources import SequenceSource
from agrihil.messages import LaserScan
from agrihil.runtime import Runtime

URG = scip.MODELS["URG-04LX"]
CLEAN = {"bad_checksum": 0, "bad_char": 0, "bad_block": 0, "reframed": 0, "repaired_echo": 0,
         "repaired_status": 0, "truncated": 0, "skipped_bytes": 0}  # decoder counts, no fault


def _scans(n, period_s=0.1, model=URG, start_ns=0):
    """Source scans on the device's own step grid: range = 1 m + 1 mm·step + 10 mm·k."""
    out = []
    steps = np.arange(model.amin, model.amax + 1)
    for k in range(n):
        r = (1000 + steps + 10 * k) / 1000.0
        out.append(LaserScan(start_ns + int(k * period_s * NS_PER_S), 0, "src",
                             model.angle_of(model.amin), 2 * math.pi / model.ares, 0, period_s,
                             0.02, 5.6, r.astype(np.float32),
                             intensities=np.full(len(steps), 777.0, np.float32)))
    return out


# ---------------------------------------------------------------- codec


def test_spec_vectors(realdata):
    v = json.loads((realdata / "hokuyo_scip2" / "scip2_spec_vectors.json").read_text())
    for ex in v["checksum_examples"]:
        assert chr(scip.checksum(ex["data"].encode())) == ex["checksum"]
    for ex in v["decode_examples"]:
        assert scip.decode_int(ex["encoded"].encode()) == ex["value"]
        assert scip.encode_int(ex["value"], ex["chars"]) == ex["encoded"].encode()


def test_real_urg04lx_gd_reply_decodes_and_reencodes_byte_for_byte(realdata):
    raw = (realdata / "hokuyo_scip2" / "urg04lx_ug01_GD0044072501.raw").read_bytes()
    ref = json.loads((realdata / "hokuyo_scip2" / "urg04lx_ug01_GD0044072501.decoded.json").read_text())
    dec = scip.ScipDecoder()
    (reply,) = dec.feed(raw)
    assert dec.counts == CLEAN
    assert len(raw) == 2134 and len(reply.body) == 1 + 32  # timestamp + ceil(2046 / 64) data lines
    scan = scip.decode_scan(reply)
    assert scan.timestamp_ms == ref["timestamp_ms"] and len(scan.ranges_mm) == 682
    assert scan.ranges_mm.tolist() == ref["ranges_mm"]
    assert scip.encode_scan(scan.request, "00", scan.timestamp_ms, scan.ranges_mm) == raw
    params = scip.ScannerParams.from_pp({k: str(v) for k, v in ref["sensor"].items()}, URG)
    ls = scip.scan_to_laserscan(scan, params, stamp_ns=0, recv_ns=0, frame_id="l")
    assert ls.angle_min == pytest.approx((44 - 384) * 2 * math.pi / 1024)
    assert ls.angles[384 - 44] == pytest.approx(0.0)  # step 384 is straight ahead
    assert np.isnan(ls.ranges[0]) and ls.ranges[3] == pytest.approx(4.19)  # 6 = error code


def test_corrupted_line_is_counted_and_decoder_resyncs(realdata):
    raw = (realdata / "hokuyo_scip2" / "urg04lx_ug01_GD0044072501.raw").read_bytes()
    bad = bytearray(raw)
    bad[300] ^= 0x01
    dec = scip.ScipDecoder()
    out = dec.feed(bytes(bad) + raw[:1000]) + dec.feed(raw[1000:])
    assert len(out) == 2 and dec.counts["bad_block"] == 1 and out[0].bad_blocks == (4,)
    assert scip.decode_scan(out[1]).ranges_mm.tolist()[:4] == [6, 6, 6, 4190]
    assert out[1].bad_blocks == ()


GD_DATA = 13 + 4 + 6  # the GD reply's data lines start after echo, status and timestamp lines
GD_LINE = 64 + 2  # 64 characters, checksum, LF


def _gd(realdata):
    d = realdata / "hokuyo_scip2"
    raw = (d / "urg04lx_ug01_GD0044072501.raw").read_bytes()
    ref = json.loads((d / "urg04lx_ug01_GD0044072501.decoded.json").read_text())
    return raw, np.array(ref["ranges_mm"])


def _without_block(ranges_mm, block, chars=3):
    """The scan with the steps carried by data line ``block`` set to 0 (no return)."""
    out = ranges_mm.copy()
    lo, hi = block * 64, min(len(out) * chars, (block + 1) * 64)
    out[lo // chars:-(-hi // chars)] = 0
    return out


@pytest.mark.parametrize("bit", [6, 7])
@pytest.mark.parametrize("at", [301, 1500])  # data lines 4 and 22
def test_byte_flipped_in_bit_6_or_7_blanks_its_block(realdata, bit, at):
    """The 6-bit checksum cannot see these flips; SCIP's character range can. Only the steps
    of the flipped byte's 64-character block become no return; every other step decodes as sent."""
    raw, ranges = _gd(realdata)
    bad = bytearray(raw)
    bad[at] ^= 1 << bit
    assert scip.checksum(bytes(bad[at - 2:at + 1])) == scip.checksum(raw[at - 2:at + 1])
    dec = scip.ScipDecoder()
    (reply,) = dec.feed(bytes(bad))
    block = (at - GD_DATA) // GD_LINE
    assert reply.bad_blocks == (block,)
    assert dec.counts == {**CLEAN, "bad_block": 1}
    got = scip.decode_scan(reply).ranges_mm
    assert got.tolist() == _without_block(ranges, block).tolist()
    assert (got == 0).sum() > (ranges == 0).sum()  # the block really went


@pytest.mark.parametrize("bit", [6, 7])
@pytest.mark.parametrize("at", [14, 20])  # status line, timestamp line
def test_header_flipped_in_bit_6_or_7_drops_the_scan(realdata, bit, at):
    raw, _ = _gd(realdata)
    bad = bytearray(raw)
    bad[at] ^= 1 << bit
    dec = scip.ScipDecoder()
    assert dec.feed(bytes(bad)) == [] and dec.counts["bad_char"] == 1
    assert dec.counts["skipped_bytes"] == len(raw) and dec.counts["bad_block"] == 0
    (good,) = dec.feed(raw)  # and the next reply decodes
    assert len(scip.decode_scan(good).ranges_mm) == 682


@pytest.mark.parametrize("at,bit", [(13, 0), (14, 6), (15, 1)])
def test_corrupted_status_of_the_request_sent_is_repaired(realdata, at, bit):
    """The echo of the request sent, a sound timestamp, the request's length of data: the
    status can only have been the data status. A bad timestamp still drops the scan: its
    time places every point, and is not guessed."""
    raw, ranges = _gd(realdata)
    bad = bytearray(raw)
    bad[at] ^= 1 << bit
    dec = scip.ScipDecoder(expected_echo=b"GD0044072501")
    (reply,) = dec.feed(bytes(bad))
    assert reply.status == "00" and reply.repairs == ("repaired_status",)
    assert dec.counts == {**CLEAN, "repaired_status": 1}
    assert scip.decode_scan(reply).ranges_mm.tolist() == ranges.tolist()
    bad[at] ^= 1 << bit
    bad[20] ^= 0x01  # the timestamp instead
    assert dec.feed(bytes(bad)) == [] and dec.counts["bad_checksum"] == 1


def test_more_bad_blocks_than_the_ratio_drop_the_scan(realdata):
    """32 data lines: 3 bad ones (9 %) are kept at the 10 % default, each costing only its own
    steps; 4 (12.5 %) drop the scan."""
    raw, ranges = _gd(realdata)
    for n, kept in ((3, True), (4, False)):
        bad = bytearray(raw)
        for k in range(n):
            bad[GD_DATA + GD_LINE * (5 * k) + 10] ^= 0x01  # one low bit: the checksum sees it
        dec = scip.ScipDecoder()
        out = dec.feed(bytes(bad))
        assert (len(out) == 1) == kept
        assert dec.counts["bad_block"] == (n if kept else 0)
        assert dec.counts["bad_checksum"] == (0 if kept else n)
        if kept:
            got = scip.decode_scan(out[0]).ranges_mm
            good = np.ones(len(ranges), bool)
            for b in out[0].bad_blocks:
                good &= _without_block(np.ones(len(ranges), int), b) == 1
            assert got[good].tolist() == ranges[good].tolist() and not got[~good].any()
    one = bytearray(raw)
    one[GD_DATA + 10] ^= 0x01
    strict = scip.ScipDecoder(max_bad_block_ratio=0.0)  # the old rule: any bad line drops it
    assert strict.feed(bytes(one)) == [] and strict.counts["bad_checksum"] == 1


def test_byte_flipped_into_line_feed_blanks_only_its_block(realdata):
    """A byte turned into LF splits its line; the reply still has the request's length, so
    its lines are cut where the request puts them and only that block is lost."""
    raw, ranges = _gd(realdata)
    at = next(i for i in range(GD_DATA, len(raw)) if raw[i] == 0x4A  # 'J' ^ bit 6 = LF
              and raw[i - 1] != 0x0A != raw[i + 1])  # beside an LF it would end the reply
    bad = bytearray(raw)
    bad[at] ^= 0x40
    dec = scip.ScipDecoder()
    (reply,) = dec.feed(bytes(bad))
    block = (at - GD_DATA) // GD_LINE
    assert reply.bad_blocks == (block,) and reply.repairs == ("reframed",)
    assert dec.counts == {**CLEAN, "bad_block": 1, "reframed": 1}
    assert scip.decode_scan(reply).ranges_mm.tolist() == _without_block(ranges, block).tolist()


@pytest.mark.parametrize("line_no", [0, 5, 31])  # after the echo, a data line, the last data line
def test_flipped_line_feed_loses_no_step(realdata, line_no):
    """An LF flipped into another byte joins two lines; cut by position, both still pass their
    checksums: the scan decodes whole, and the repair is counted."""
    raw, ranges = _gd(realdata)
    at = 12 if line_no == 0 else GD_DATA + GD_LINE * line_no - 1
    assert raw[at] == 0x0A
    bad = bytearray(raw)
    bad[at] ^= 0x01
    dec = scip.ScipDecoder(expected_echo=b"GD0044072501")
    (reply,) = dec.feed(bytes(bad))
    assert reply.bad_blocks == () and reply.repairs == ("reframed",)
    assert dec.counts == {**CLEAN, "reframed": 1}
    assert scip.decode_scan(reply).ranges_mm.tolist() == ranges.tolist()


@pytest.mark.parametrize("at,bit", [(3, 0), (9, 6), (11, 7)])  # echo bytes: none has a checksum
def test_corrupted_echo_is_repaired_only_to_the_request_sent(realdata, at, bit):
    raw, ranges = _gd(realdata)
    bad = bytearray(raw)
    bad[at] ^= 1 << bit
    blind = scip.ScipDecoder()  # a decoder that does not know the request cannot repair it
    assert [scip.decode_scan(r) for r in blind.feed(bytes(bad))] in ([], [None])
    dec = scip.ScipDecoder(expected_echo=b"GD0044072501")
    (reply,) = dec.feed(bytes(bad))
    assert reply.echo == b"GD0044072501" and reply.repairs == ("repaired_echo",)
    assert dec.counts == {**CLEAN, "repaired_echo": 1}
    assert scip.decode_scan(reply).ranges_mm.tolist() == ranges.tolist()
    other = scip.ScipDecoder(expected_echo=b"GD0000076801")  # another request: not its reply
    assert [scip.decode_scan(r) for r in other.feed(bytes(bad))] in ([], [None])
    assert other.counts["repaired_echo"] == 0


def test_cancelling_flips_never_decode_into_wrong_ranges():
    """Two flips in one line whose sums cancel (0x4F→0x5F, 0x30→0x20: +16 −16) pass the
    checksum; the byte out of SCIP's range still blanks the block: no step gets a wrong range."""
    req = scip.ScanRequest("MD", 44, 725, 1, 0, 0)
    raw = bytearray(scip.encode_scan(req, "99", 7, np.full(req.count, 31 * 64)))  # "0O0" each
    i = raw.index(b"0O0", 60)
    raw[i + 1] ^= 0x10
    raw[i + 2] ^= 0x10
    dec = scip.ScipDecoder()
    (reply,) = dec.feed(bytes(raw))
    assert dec.counts == {**CLEAN, "bad_block": 1}
    got = scip.decode_scan(reply).ranges_mm
    assert set(got.tolist()) == {0, 31 * 64}
    assert got.tolist() == _without_block(np.full(req.count, 31 * 64), reply.bad_blocks[0]).tolist()


def test_info_lines_checksum_excludes_semicolon():
    enc = scip.encode_info(b"PP", URG.pp_fields())
    assert b"DMIN:20;4\n" in enc and b"ARES:1024;\\\n" in enc and b"SCAN:600;e\n" in enc
    (r,) = scip.ScipDecoder().feed(enc)
    assert scip.parse_info(r)["AFRT"] == "384"


def test_multi_echo_with_intensity_roundtrip():
    req = scip.ScanRequest("HE", 0, 3, 1, 0, 0)
    echoes = np.array([[1000, 1500], [2000, 0], [0, 0], [3000, 3100]])
    enc = scip.encode_scan(req, "99", 1234, echoes[:, 0], np.array([5, 6, 7, 8]), echoes)
    (r,) = scip.ScipDecoder().feed(enc)
    s = scip.decode_scan(r)
    assert s.ranges_mm.tolist() == [1000, 2000, 0, 3000]
    assert s.intensities.tolist() == [5, 6, 7, 8]
    assert s.echoes_mm.tolist() == [[1000, 1500], [2000, 0], [0, 0], [3000, 3100]]


@settings(max_examples=300, deadline=None)
@given(st.lists(st.binary(max_size=300), max_size=8))
def test_fuzz_decoder_never_raises(chunks):
    dec = scip.ScipDecoder()
    for c in chunks:
        for r in dec.feed(c):
            scip.decode_scan(r)
            scip.parse_info(r)
    assert len(dec._buf) <= scip.MAX_BUFFER


# ---------------------------------------------------------------- driver + emulator


def _device(url="mem://front_lidar", **opts):
    return Device(driver="hokuyo", url=url, options={"model": "URG-04LX", **opts})


def _run_lockstep(seconds=1.0, **opts):
    rt = Runtime("lockstep", seed=3)
    drv, emu = build_pair("front_lidar", _device(**opts), SequenceSource(_scans(40)), "mem")
    rt.add(emu)
    rt.add(drv)
    got: list[LaserScan] = []
    rt.bus.subscribe("/front_lidar/scan", got.append)
    rt.run_for(seconds)
    rt.stop()
    return drv, emu, got


def test_lockstep_driver_gets_source_scans_with_device_time():
    drv, emu, got = _run_lockstep(1.05)
    assert drv.info["PP"]["AFRT"] == "384" and drv.info["VV"]["PROT"] == "SCIP 2.0"
    assert emu.commands[:5] == [b"SCIP2.0", b"QT", b"VV", b"PP", b"II"]
    assert b"MD0044072501000" in emu.commands
    assert len(got) >= 9
    for s in got:
        assert len(s.ranges) == 682 and s.frame_id == "front_lidar"
        assert s.angle_min == pytest.approx((44 - 384) * 2 * math.pi / 1024)
        assert s.time_increment_s == pytest.approx(0.1 / 1024)
    # the scan that began at source time t carries ranges 1 m + step mm + 10 mm·k
    for s in got:
        first_step_ns = s.stamp_ns
        start = first_step_ns - round(44 * 0.1 / 1024 * NS_PER_S)
        k = round(start / (0.1 * NS_PER_S))
        assert abs(start - k * 0.1 * NS_PER_S) <= 1 * NS_PER_MS  # device ms quantisation
        np.testing.assert_allclose(s.ranges, (1000 + np.arange(44, 726) + 10 * k) / 1000, atol=1e-6)
    assert drv.errors.total() == 0


def test_clock_offset_and_24bit_wraparound():
    # the device clock starts 2 s before its 24-bit wrap and runs 50 ppm fast
    start = scip.TIMESTAMP_MODULUS - 2000
    drv, _, got = _run_lockstep(4.0, clock_start_ms=start, drift_ppm=50)
    assert drv.clock.wraps_seen == 1
    stamps = np.array([s.stamp_ns for s in got])
    assert np.all(np.diff(stamps) > 0.09 * NS_PER_S) and np.all(np.diff(stamps) < 0.11 * NS_PER_S)
    assert max(s.device_time for s in got) > start and min(s.device_time for s in got) < 5000


def test_faults_counted_and_stream_recovers():
    faults = {"corrupt_rate": 2e-4, "freeze": [{"start_s": 1.5, "duration_s": 1.0}],
              "disconnect": [{"start_s": 4.0, "duration_s": 0.5}]}
    rt = Runtime("lockstep", seed=1)
    drv, emu = build_pair("front_lidar", _device(faults=faults), SequenceSource(_scans(100)), "mem")
    rt.add(emu)
    rt.add(drv)
    got = []
    rt.bus.subscribe("/front_lidar/scan", got.append)
    rt.run_for(7.0)
    # ~0.4 corrupted bytes per 2 kB scan; most only blank their block
    assert drv.errors["bad_block"] + drv.errors["bad_checksum"] >= 3
    assert drv.errors["timeout"] >= 1  # the freeze was noticed and start-up rerun
    assert drv.link.reconnects == 1
    late = [s for s in got if s.stamp_ns > 5.5 * NS_PER_S]
    assert len(late) >= 10  # streaming again after freeze and unplug
    rt.stop()


def test_scans_dropped_for_bit_errors_do_not_restart_the_stream():
    """At 1e-3 errors per byte only ~12 % of the 2137-byte scans arrive whole; most of the rest
    arrive with a block or two blanked or a repaired echo, status or LF, and the dropped ones
    (too many bad blocks, a bad timestamp) still show the device streaming, so the silence
    watchdog leaves it be."""
    drv, emu, got = _run_lockstep(10.0, faults={"corrupt_rate": 1e-3})
    assert drv.errors["bad_block"] >= 100  # ~2 per scan
    assert drv.errors["reframed"] + drv.errors["repaired_echo"] >= 3  # counted, never silent
    assert drv.errors["bad_checksum"] + drv.errors["bad_char"] >= 5  # the dropped ones
    assert drv.errors["timeout"] == 0 and len(emu.commands) == 13  # start-up once, never again
    # of 100: whole scans alone would be 12; 76 here, 70 when a flipped LF, echo or status
    # line dropped the scan too
    assert len(got) >= 74
    assert sum(np.isnan(s.ranges).any() for s in got) >= 50
    for s in got:
        _check_live_scan(s)


def _check_live_scan(s):
    """A live scan is one of the source scans: ranges − (1 m + step mm) is one 10 mm·k, on
    every step that has a range (a blanked block has none)."""
    extra = np.round(s.ranges * 1000 - 1000 - np.arange(44, 726))
    extra = extra[np.isfinite(extra)]
    assert len(extra) >= 682 * 0.85
    assert np.all(extra == extra[0]) and extra[0] % 10 == 0


def test_driver_over_a_real_pty():
    rt = Runtime("live")
    src = SequenceSource(_scans(30, start_ns=rt.clock.now_ns()))
    drv, emu = build_pair("front_lidar", _device(), src, "pty")
    assert emu.link.url.scheme == "pty" and drv.link.url.scheme == "pty"
    rt.add(emu)
    rt.add(drv)
    got = []
    rt.bus.subscribe("/front_lidar/scan", got.append)
    rt.run_for(1.0)
    rt.stop()
    assert len(got) >= 4, drv.errors
    assert drv.errors["bad_checksum"] == 0
    s = got[-1]
    assert len(s.ranges) == 682 and np.all(np.isfinite(s.ranges))
    _check_live_scan(s)
    # stamps follow the scan period on the wall clock (TM-synchronised device clock)
    d = np.diff([g.stamp_ns for g in got]) / NS_PER_S
    assert np.all(np.abs(d - 0.1) < 0.02)


def test_ust10lx_over_tcp_with_intensity():
    rt = Runtime("live")
    dev = Device(driver="hokuyo", url="tcp://127.0.0.1:10940",
                 options={"model": "UST-10LX", "command": "ME"})
    ust = scip.MODELS["UST-10LX"]
    src = SequenceSource(_scans(100, 0.025, ust, start_ns=rt.clock.now_ns()))
    drv, emu = build_pair("rear_lidar", dev, src, "tcp", rt=rt)
    rt.add(drv)
    got = []
    rt.bus.subscribe("/rear_lidar/scan", got.append)
    rt.run_for(0.8)
    rt.stop()
    assert len(got) >= 8
    s = got[-1]
    assert len(s.ranges) == 1081 and s.angle_min == pytest.approx(-0.75 * math.pi)
    assert np.all(s.intensities == 777)


def test_pty_unplug_and_replug_in_real_time():
    """The pty vanishes (USB cable pulled) and comes back on a new /dev/pts: the driver
    reconnects through the symlink, reruns start-up and streams again."""
    rt = Runtime("live")
    src = SequenceSource(_scans(40, start_ns=rt.clock.now_ns()))
    drv, emu = build_pair("front_lidar", _device(), src, "pty")
    rt.add(emu)
    rt.add(drv)
    got = []
    rt.bus.subscribe("/front_lidar/scan", got.append)
    rt.run_for(0.6)
    before = len(got)
    old_pts = emu.where
    emu.unplug()
    rt.run_for(0.4)
    assert drv.link.state.value == "reconnecting"
    emu.replug()
    rt.run_for(1.6)
    rt.stop()
    assert before >= 2 and old_pts.startswith("/dev/pts/")  # (the kernel may reuse the number)
    assert drv.link.losses == 1 and drv.link.reconnects == 1
    assert len(got) - before >= 4  # streaming again after the replug


@pytest.mark.parametrize("command,cluster", [("GD", 1), ("MS", 3), ("HD", 2)])
def test_other_scan_commands_in_lockstep(command, cluster):
    drv, emu, got = _run_lockstep(1.05, command=command, cluster=cluster)
    assert len(got) >= 7 and drv.errors.total() == 0
    s = got[-1]
    n = (725 - 44) // cluster + 1
    assert len(s.ranges) == n and s.angle_increment == pytest.approx(cluster * 2 * math.pi / 1024)
    steps = 44 + cluster * np.arange(n)
    extra = np.round(s.ranges * 1000 - 1000 - steps)  # each cluster reports its first step
    assert np.all(extra == extra[0]) and extra[0] % 10 == 0
    if command == "GD":
        assert sum(c.startswith(b"GD") for c in emu.commands) >= 7  # polled once per scan


def test_cluster_reports_its_smallest_step():
    steps = np.arange(URG.amin, URG.amax + 1)
    src = LaserScan(0, 0, "s", URG.angle_of(URG.amin), 2 * math.pi / 1024, 0, 0.1, 0.02, 5.6,
                    ((5000 - steps) / 1000).astype(np.float32))  # decreasing with step
    req = scip.ScanRequest("MD", 44, 725, 3)
    mm, _ = scip.laserscan_to_steps(src, URG, req)
    assert mm[0] == 5000 - 46 and mm[1] == 5000 - 49  # the last (nearest) step of each cluster


@pytest.mark.parametrize("drift_ppm", [1000.0, -1000.0])
def test_clock_drift_is_followed_after_tm_sync(drift_ppm):
    """A device oscillator 1000 ppm off drifts 12 ms in 12 s; the TM offset alone would keep
    that error, tracking keeps the stamps on the sweep starts (k · 100 ms of sim time)."""
    drv, _, got = _run_lockstep(12.0, drift_ppm=drift_ppm)
    assert drv.clock.pinned is not None  # TM sync happened
    first_step_ns = round(44 * 0.1 / 1024 * NS_PER_S)
    err_ms = [abs((s.stamp_ns - first_step_ns) - round((s.stamp_ns - first_step_ns) / 1e8) * 1e8) / 1e6
              for s in got[-10:]]
    assert max(err_ms) < 6.0 if drift_ppm < 0 else max(err_ms) < 1.5
