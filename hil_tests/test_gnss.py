"""GNSS: NMEA/UBX/RTCM3 codecs against gpsd's regression output and pynmea2's asserted values;
driver against its emulator (lockstep and pty), RTK state changes, outages, faults, NTRIP."""

from __future__ import annotations

import base64
import collections
import json
import math
import socket
import threading

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from agrihil.clock import NS_PER_S
from agrihil.config import Device, Projection
from agrihil.drivers.gnss import nmea, ubx
from agrihil.drivers.gnss.emulator import GnssSample
from agrihil.drivers.gnss.ntrip import ChunkedDecoder
from agrihil.geodesy import LocalProjection
from agrihil.drivers.pairs import build_pair
from agrihil.drivers.sources import SequenceSource
from agrihil.messages import FixQuality, GnssFix, GnssHeading, RawChunk
from agrihil.runtime import Runtime

GPSD_STATUS = {1: 1, 2: 2, 4: 3, 5: 4, 6: 5}  # GGA quality → gpsd TPV status enum


def _chk_pairs(path):
    """gpsd .chk: each echoed sentence followed by the JSON gpsd emitted after it."""
    cur = None
    for line in path.read_text(encoding="latin-1").splitlines():
        if line[:1] in "$!":
            cur = line.strip()
        elif line.startswith("{") and cur:
            try:
                yield cur, json.loads(line)
            except ValueError:
                pass


def test_gpsd_logs_match_gpsd_decode(realdata):
    n = collections.Counter()
    bad = []

    def check(field, ours, theirs, tol, s):
        n[field] += 1
        if ours is None or abs(ours - theirs) > tol:
            bad.append((field, ours, theirs, s))

    for chk in sorted((realdata / "gpsd").glob("*.log.chk")):
        for s, o in _chk_pairs(chk):
            p = nmea.parse(s)
            c = o.get("class")
            if c == "TPV" and isinstance(p, nmea.Gga) and p.lat is not None and "lat" in o:
                check("lat", p.lat, o["lat"], 1e-7, s)
                check("lon", p.lon, o["lon"], 1e-7, s)
                if "altMSL" in o and p.alt_msl is not None:
                    check("alt", p.alt_msl, o["altMSL"], 1e-3, s)
                if "altHAE" in o and p.alt_msl is not None and p.geoid_sep is not None:
                    check("alt_hae", p.alt_msl + p.geoid_sep, o["altHAE"], 1e-3, s)
                if "status" in o and p.quality in GPSD_STATUS:
                    check("quality", GPSD_STATUS[p.quality], o["status"], 0, s)
            if c == "TPV" and isinstance(p, nmea.Rmc) and p.valid and p.lat is not None and "lat" in o:
                check("lat", p.lat, o["lat"], 1e-7, s)
                if "speed" in o and p.speed_knots is not None:
                    check("speed", p.speed_knots * nmea.KNOT_MPS, o["speed"], 1e-3, s)
                if "track" in o and p.track_deg is not None:
                    check("track", p.track_deg, o["track"], 1e-4, s)
            if c == "GST" and isinstance(p, nmea.Gst):
                for ours, k in ((p.sigma_lat, "lat"), (p.sigma_lon, "lon"), (p.sigma_alt, "alt"),
                                (p.rms, "rms")):
                    if k in o and ours is not None:
                        check("gst_" + k, ours, o[k], 1e-3, s)
            if c == "ATT" and isinstance(p, (nmea.Hdt, nmea.Ths, nmea.Pashr)) and "heading" in o:
                check("heading", p.heading_deg, o["heading"], 1e-3, s)
    assert not bad, bad[:10]
    # every kind of field was really compared (RTK fixed/float qualities among them)
    assert n["lat"] > 200 and n["gst_lat"] > 150 and n["speed"] > 150 and n["track"] > 150
    assert n["alt"] > 80 and n["alt_hae"] > 30 and n["quality"] > 60 and n["heading"] >= 20


def test_gpsd_ubx_logs_match_gpsd_tpv(realdata):
    """UBX logs: every gpsd TPV position is one of our NAV-PVT / NAV-HPPOSLLH fixes (gpsd
    reports an epoch when the next begins, so we match by value, not by order)."""
    for name, min_tpv in (("ublox-neo-m8p.log", 50), ("ublox-zed-f9p-rtk.log", 9),
                          ("ublox-zed-f9p-hp.log", 25)):
        fixes = []
        for p in ubx.StreamSplitter().feed((realdata / "gpsd" / name).read_bytes()):
            m = ubx.parse_ubx(p.raw) if p.protocol == "ubx" else None
            if m is not None and m.identity in ("NAV-PVT", "NAV-HPPOSLLH"):
                fixes.append((float(m.lat), float(m.lon)))
        ours = np.array(fixes)
        tpv = [json.loads(l) for l in (realdata / "gpsd" / f"{name}.chk").read_text(
            encoding="latin-1").splitlines() if l.startswith('{"class":"TPV"')]
        tpv = [t for t in tpv if "lat" in t]
        assert len(tpv) >= min_tpv
        for t in tpv:
            d = np.abs(ours - [t["lat"], t["lon"]]).max(axis=1)
            assert d.min() < 1e-7, (name, t["lat"], t["lon"])


def test_f9p_rtk_log_gives_rtk_float_fixes(realdata):
    rt = Runtime("lockstep")
    dev = Device(driver="gnss", url="mem://gnss", options={"protocol": "ubx"})
    emu_dev = dev.model_copy(update={"url": "mem://gnss"})
    drv, emu = build_pair("gnss", dev, None, "mem")
    rt.add(emu)
    rt.add(drv)
    got = []
    rt.bus.subscribe("/gnss/fix", got.append)
    rt.start()
    raw = (realdata / "gpsd" / "ublox-zed-f9p-rtk.log").read_bytes()
    # replay the receiver's bytes through the emulator, as recorded RawChunks would be
    chunks = [RawChunk(int(i * 0.01 * NS_PER_S), "gnss", raw[i * 512:(i + 1) * 512]) for i in range(len(raw) // 512 + 1)]
    assert emu.replay_raw(chunks) == len(chunks)
    rt.run_for(1.0)
    rt.stop()
    assert len(got) == 10 and emu_dev.url == "mem://gnss"
    assert all(f.quality == FixQuality.RTK_FLOAT for f in got)  # carrSoln 1; gpsd status 4
    assert drv.errors.total() == 0


def test_mixed_nmea_ubx_rtcm_stream_split(realdata):
    raw = (realdata / "gpsd" / "ublox-zed-f9r.log").read_bytes()
    whole = ubx.StreamSplitter()
    a = whole.feed(raw)
    assert whole.by_protocol == {"nmea": 871, "ubx": 277, "rtcm": 224}
    assert whole.counts["bad_checksum"] == 0 and whole.counts["truncated"] == 0
    # byte by byte in odd chunks gives the same packets
    parts = ubx.StreamSplitter()
    b = []
    for i in range(0, len(raw), 37):
        b += parts.feed(raw[i:i + 37])
    assert [p.raw for p in a] == [p.raw for p in b]
    # the fix quality 5 (RTK float) GGAs of this log
    q = [nmea.parse(p.raw).quality for p in a if p.protocol == "nmea" and b"GGA" in p.raw[:7]]
    assert 5 in q


def test_pynmea2_oracle(realdata):
    cases = {c["test"]: c for c in json.loads(
        (realdata / "pynmea2" / "pynmea2_test_oracle.json").read_text())["cases"]}
    s = nmea.parse(cases["test_ashratt"]["sentence"])
    a = cases["test_ashratt"]["asserted"]
    assert (s.heading_deg, s.roll_deg, s.pitch_deg, s.heave_m) == (a["true_heading"], a["roll"], a["pitch"], a["heave"])
    assert (s.sigma_roll_deg, s.sigma_pitch_deg, s.sigma_heading_deg) == (
        a["roll_accuracy"], a["pitch_accuracy"], a["heading_accuracy"])
    assert s.utc == pytest.approx(13 * 3600 + 5 * 60 + 33.62)
    g = nmea.parse(cases["test_GST"]["sentence"])
    a = cases["test_GST"]["asserted"]
    assert (g.rms, g.semi_major, g.semi_minor, g.orientation_deg, g.sigma_lat, g.sigma_lon, g.sigma_alt) == (
        a["rms"], a["std_dev_major"], a["std_dev_minor"], a["orientation"], a["std_dev_latitude"],
        a["std_dev_longitude"], a["std_dev_altitude"])
    r = nmea.parse(cases["test_RMC"]["sentence"])
    assert r.lat == pytest.approx(cases["test_RMC"]["asserted"]["latitude"], abs=1e-12)
    assert r.lon == pytest.approx(cases["test_RMC"]["asserted"]["longitude"], abs=1e-12)
    assert r.valid and r.date == "191194" and r.utc == 22 * 3600 + 54 * 60 + 46
    gga = nmea.parse("$GPGGA,184353.07,1929.045,S,02410.506,E,1,04,2.6,100.00,M,-33.9,M,,0000*6D")
    assert gga.lat == pytest.approx(-19.484083333333334) and gga.lon == pytest.approx(24.1751)
    assert (gga.quality, gga.num_sats, gga.hdop, gga.alt_msl, gga.geoid_sep, gga.station) == (1, 4, 2.6, 100.0, -33.9, 0)
    z = nmea.parse(cases["test_ZDA"]["sentence"])
    assert (z.day, z.month, z.year) == (6, 7, 2008) and z.utc == pytest.approx(3723.05)
    t = nmea.parse(cases["test_THS"]["sentence"])
    assert (t.talker, t.heading_deg, t.mode) == ("IN", 304.5, "A")
    assert nmea.parse(cases["test_GSA"]["sentence"]).fix_type == 3
    v = nmea.parse(cases["test_missing_3"]["sentence"])
    assert v.speed_kmh is None and v.speed_knots == 0.0  # pynmea2: spd_over_grnd_kmph None
    # pynmea2 gives latitude 0.0 for an empty field; we keep "no position" as None on purpose
    assert nmea.parse(cases["test_missing_latlon"]["sentence"]).lat is None
    assert isinstance(nmea.parse(cases["test_corrupt_message"]["sentence"]), nmea.NmeaError)
    assert nmea.parse(cases["test_ashrltn"]["sentence"]) is None  # latency subtype: not attitude


def test_every_pynmea2_sentence_parses_or_errors_cleanly(realdata):
    for line in (realdata / "pynmea2" / "pynmea2_test_sentences.tsv").read_text().splitlines():
        if line.startswith("#") or not line.strip():
            continue
        _, _, status, sentence = line.split("\t", 3)
        r = nmea.parse(sentence)
        if status.startswith("bad") and "*" in sentence:
            assert isinstance(r, nmea.NmeaError) and r.kind == "bad_checksum", sentence


@settings(max_examples=300, deadline=None)
@given(st.lists(st.one_of(st.binary(max_size=200),
                          st.sampled_from([b"$GPGGA,1,2", b"\xb5\x62\x01\x07\xff\x00", b"\xd3\x00\x05",
                                           b"$GNRMC,,V*00\r\n", b"\r\n"])), max_size=10))
def test_fuzz_splitter_and_nmea_never_raise(chunks):
    sp = ubx.StreamSplitter()
    for c in chunks:
        for p in sp.feed(c):
            if p.protocol == "nmea":
                nmea.parse(p.raw)
            elif p.protocol == "ubx":
                ubx.parse_ubx(p.raw)
    assert len(sp._buf) <= ubx.UBX_MAX + 8 + 200


@settings(max_examples=300, deadline=None)
@given(st.text(alphabet="$GPNAMRCVTHS0123456789.,*-ENWSnaif_", max_size=120))
def test_fuzz_nmea_fields_never_raise(text):
    nmea.parse(text.encode())
    s = nmea.parse(nmea.with_checksum(text.lstrip("$")))
    for name in ("lat", "lon", "heading_deg", "alt_msl", "speed_knots", "utc"):
        v = getattr(s, name, None)
        assert v is None or math.isfinite(v)  # no NaN/inf ever passes as a value


def test_rtcm_crc24q_and_ntrip_chunked():
    f = ubx.rtcm_frame(bytes([0x3E, 0xD0]) + bytes(17))  # message 1005
    (p,) = ubx.StreamSplitter().feed(f)
    assert p.protocol == "rtcm" and p.rtcm_type == 1005
    d = ChunkedDecoder()
    body = b"5\r\nhello\r\n3;ext\r\nabc\r\n0\r\n\r\n"
    assert b"".join(d.feed(body[i:i + 2]) for i in range(0, len(body), 2)) == b"helloabc" and d.done


def test_projection_gauss_kruger_and_utm():
    gk = LocalProjection(Projection(kind="gauss_kruger", central_meridian_deg=117.0,
                                    origin_lat_deg=31.9, origin_lon_deg=117.0))
    e, n, _ = gk.to_local(31.91, 117.0, 0.0)  # 0.01° north along the central meridian (scale 1)
    phi, e2 = math.radians(31.905), 0.00669437999014
    meridian_radius = 6378137.0 * (1 - e2) / (1 - e2 * math.sin(phi) ** 2) ** 1.5
    assert abs(e) < 1e-6 and n == pytest.approx(meridian_radius * math.radians(0.01), abs=1e-3)
    utm = LocalProjection(Projection())  # zone and origin from the first point
    x, y, _ = utm.to_local(48.1, 11.5, 0.0)
    assert (x, y) == (0.0, 0.0) and utm.crs.utm_zone == "32N"
    lat, lon, _ = utm.to_geodetic(*utm.to_local(48.1003, 11.5004, 0.0))
    assert (lat, lon) == pytest.approx((48.1003, 11.5004), abs=1e-9)


# ---------------------------------------------------------------- driver + emulator


def _fixes(n, rate=10, t0=0, quality=FixQuality.RTK_FIXED):
    out = []
    for k in range(n):
        t = t0 + int(k * NS_PER_S / rate)
        out.append(GnssSample(t, GnssFix(t, t, "truth", 31.9 + k * 1e-7, 117.2 + k * 2e-7, 40.0 + 0.01 * k, quality,
                            18, 0.6, (0.0001, 0, 0, 0, 0.0004, 0, 0, 0, 0.0009), 1.25,
                            math.radians(60.0), None, None),
                    GnssHeading(t, t, "truth", math.radians(30.0 + 0.1 * k))))
    return out


def _device(url="mem://gnss", **opts):
    return Device(driver="gnss", url=url, options={"rate_hz": 10, "heading": "dual_antenna", **opts})


def _lockstep(seconds, dev, src, seed=0):
    rt = Runtime("lockstep", seed=seed)
    drv, emu = build_pair("gnss", dev, src, "mem")
    rt.add(emu)
    rt.add(drv)
    fixes, heads = [], []
    rt.bus.subscribe("/gnss/fix", fixes.append)
    rt.bus.subscribe("/gnss/heading", heads.append)
    rt.run_for(seconds)
    rt.stop()
    return drv, emu, fixes, heads


def test_lockstep_fix_and_heading_follow_source():
    drv, emu, fixes, heads = _lockstep(2.05, _device(), SequenceSource(_fixes(30)))
    assert len(fixes) == 20 and len(heads) == 20
    for k, f in enumerate(fixes):
        assert f.lat_deg == pytest.approx(31.9 + (k + 1) * 1e-7, abs=2e-9)  # 7-decimal minutes
        assert f.lon_deg == pytest.approx(117.2 + (k + 1) * 2e-7, abs=2e-9)
        assert f.alt_m == pytest.approx(40.0 + 0.01 * (k + 1), abs=1e-3)
        assert f.quality == FixQuality.RTK_FIXED and f.num_sats == 18
        assert f.speed_mps == pytest.approx(1.25, abs=1e-3)
        assert f.track_rad == pytest.approx(math.radians(60.0), abs=1e-4)
        assert f.position_covariance[0] == pytest.approx(0.0001, rel=1e-2)
        assert f.stamp_ns == int((k + 1) * 0.1 * NS_PER_S)  # epoch arrival, gathered by UTC
    assert heads[0].heading_deg == pytest.approx(90 - 30.0 - 0.1, abs=1e-3)
    assert drv.errors.total() == 0


def test_rtk_state_changes_and_outage():
    dev = _device(quality_schedule=[[0.5, 5], [1.0, 1], [1.5, 0]], outages=[{"start_s": 2.0, "duration_s": 0.5}])
    drv, emu, fixes, heads = _lockstep(3.05, dev, SequenceSource(_fixes(40)))
    seq = [int(f.quality) for f in fixes]
    assert seq[:4] == [4, 4, 4, 4] and 5 in seq and 1 in seq and seq[-1] == 0
    # during the outage the receiver reports no position and no heading
    lost = [f for f in fixes if 2.0 * NS_PER_S < f.stamp_ns <= 2.5 * NS_PER_S]
    assert lost and all(math.isnan(f.lat_deg) for f in lost)
    assert not [h for h in heads if 1.5 * NS_PER_S < h.stamp_ns]


def test_a_lost_heading_is_not_repeated():
    """Epochs whose heading is gone (second antenna blocked) send none, not the last one."""
    samples = [s if k < 5 else GnssSample(s.stamp_ns, s.fix, None)
               for k, s in enumerate(_fixes(20))]
    drv, emu, fixes, heads = _lockstep(1.05, _device(), SequenceSource(samples))
    assert len(fixes) == 10 and len(heads) == 4  # epochs 1-4 carry samples 1-4; 5.. have none


def test_gga_without_a_position_says_no_fix():
    fix = GnssFix(0, 0, "gnss", math.nan, math.nan, math.nan, FixQuality.RTK_FIXED, 12, 0.8,
                  utc_time_s=3600.0)
    line = nmea.encode_gga(fix)
    assert b",,,,,0," in line  # empty lat/N/lon/E, then quality 0
    assert b"nan" not in line.lower()


def test_mem_url_keeps_big_baud_rates_readable():
    from agrihil.drivers.pairs import mem_url

    assert mem_url("gnss", baudrate=12e6) == "mem://gnss?baudrate=12000000"
    assert mem_url("gnss", latency_ms=0.5) == "mem://gnss?latency_ms=0.5"


@pytest.mark.parametrize("protocol", ["nmea", "ubx"])
def test_epoch_stamped_at_its_first_byte_on_a_115200_baud_wire(protocol):
    """The receiver sends epoch k at its time of fix, (k+1)·100 ms; at 115 200 Bd the bytes of
    an epoch take 10–30 ms, and the read holding them arrives when the last is in. The fix is
    stamped when its first byte began arriving: the time of fix, not the read's."""
    opts = {"nmea": {}, "ubx": {"protocol": "ubx", "sentences": [],
                                "ubx_messages": ["NAV-PVT", "NAV-RELPOSNED"]}}[protocol]
    dev = _device(url="serial:///dev/ttyUSB1?baudrate=115200", **opts)
    rt = Runtime("lockstep")
    drv, emu = build_pair("gnss", dev, SequenceSource(_fixes(30)), "mem",
                          url="mem://gnss?baudrate=115200")
    rt.add(emu)
    rt.add(drv)
    fixes, heads, reads = [], [], []
    rt.bus.subscribe("/gnss/fix", fixes.append)
    rt.bus.subscribe("/gnss/heading", heads.append)
    rt.bus.subscribe("/gnss/raw", lambda c: reads.append(c) if c.from_device else None)
    rt.run_for(2.05)
    rt.stop()
    truth = [int((k + 1) * 0.1 * NS_PER_S) for k in range(len(fixes))]
    err_ms = np.array([f.stamp_ns - t for f, t in zip(fixes, truth)]) / 1e6
    wire_ms = np.array([c.stamp_ns - t for c, t in zip(reads, truth)]) / 1e6
    print(f"\n{protocol}: read arrives {wire_ms.mean():.1f} ms after the epoch; "
          f"fix stamp error {err_ms.mean():+.3f} ms")
    assert len(fixes) == 20 and len(heads) == 20 and drv.errors.total() == 0
    assert wire_ms.min() > 8.0  # what stamping on the read's arrival would be off by
    assert np.abs(err_ms).max() < 0.2
    assert all(h.stamp_ns == f.stamp_ns for h, f in zip(heads, fixes))  # heading of the epoch
    assert all(f.recv_ns == f.stamp_ns for f in fixes)


def test_ubx_protocol_from_emulator():
    dev = _device(protocol="ubx", sentences=[], ubx_messages=["NAV-PVT", "NAV-RELPOSNED"])
    drv, emu, fixes, heads = _lockstep(1.05, dev, SequenceSource(_fixes(20)))
    assert len(fixes) == 10 and len(heads) == 10
    assert fixes[-1].lat_deg == pytest.approx(31.9 + 10e-7, abs=1e-7)
    assert heads[-1].heading_deg == pytest.approx(90 - 31.0, abs=1e-4)


def test_faults_counted_and_resync():
    dev = _device(faults={"corrupt_rate": 2e-3, "drop_rate": 1e-3})
    drv, emu, fixes, heads = _lockstep(10.05, dev, SequenceSource(_fixes(200)), seed=2)
    assert drv.errors["bad_checksum"] + drv.errors["truncated"] >= 10
    assert 60 <= len(fixes) <= 100  # most epochs survive the line noise
    good = [f for f in fixes if not math.isnan(f.lat_deg)]
    assert all(abs(f.lat_deg - 31.9) < 1e-4 for f in good)  # no corrupted value got through


def test_driver_over_a_real_pty():
    rt = Runtime("live")
    drv, emu = build_pair("gnss", _device(rate_hz=20), SequenceSource(_fixes(40, 20, rt.clock.now_ns())), "pty")
    rt.add(emu)
    rt.add(drv)
    fixes = []
    rt.bus.subscribe("/gnss/fix", fixes.append)
    rt.run_for(0.8)
    rt.stop()
    assert len(fixes) >= 10 and drv.errors.total() == 0
    assert all(f.quality == FixQuality.RTK_FIXED for f in fixes)


class TinyCaster:
    """An NTRIP caster on 127.0.0.1: v1 (ICY) or v2 (chunked), basic auth, one mountpoint."""

    def __init__(self, version, frames, drop_first=False):
        self.version = version
        self.frames = frames
        self.drop_first = drop_first
        self.requests = []
        self.ggas = []
        self.srv = socket.socket()
        self.srv.bind(("127.0.0.1", 0))
        self.srv.listen(4)
        self.port = self.srv.getsockname()[1]
        self.stop = False
        threading.Thread(target=self._serve, daemon=True).start()

    def _serve(self):
        self.srv.settimeout(0.2)
        n = 0
        while not self.stop:
            try:
                c, _ = self.srv.accept()
            except (TimeoutError, OSError):
                continue
            n += 1
            threading.Thread(target=self._client, args=(c, n), daemon=True).start()

    def _client(self, c, n):
        c.settimeout(0.2)
        req = b""
        while b"\r\n\r\n" not in req:
            req += c.recv(4096)
        self.requests.append(req.decode())
        auth = "Basic " + base64.b64encode(b"rover:s3cret").decode()
        if f"Authorization: {auth}" not in req.decode() or not req.startswith(b"GET /RTK1 "):
            c.sendall(b"HTTP/1.1 401 Unauthorized\r\n\r\n")
            c.close()
            return
        if self.version == 1:
            c.sendall(b"ICY 200 OK\r\n\r\n")
        else:
            c.sendall(b"HTTP/1.1 200 OK\r\nNtrip-Version: Ntrip/2.0\r\nTransfer-Encoding: chunked\r\n\r\n")
        for i, f in enumerate(self.frames):
            body = f if self.version == 1 else b"%x\r\n%s\r\n" % (len(f), f)
            try:
                c.sendall(body)
                data = c.recv(4096)
                self.ggas.append(data)
            except TimeoutError:
                pass
            except OSError:
                return
            if self.drop_first and n == 1 and i == 2:
                c.close()  # the caster drops us: the client must come back
                return
        c.close()


@pytest.mark.parametrize("version", [1, 2])
def test_ntrip_corrections_reach_the_receiver(version):
    frames = [ubx.rtcm_frame(bytes([0x3E, 0xD0]) + bytes([i]) * 17) for i in range(12)]
    caster = TinyCaster(version, frames, drop_first=True)
    rt = Runtime("live")
    t0 = rt.clock.now_ns()
    ntrip = {"url": f"ntrip://rover:s3cret@127.0.0.1:{caster.port}/RTK1", "version": version,
             "gga_interval_s": 0.1}
    drv, emu = build_pair("gnss", _device(rate_hz=10, ntrip=ntrip), SequenceSource(_fixes(40, 10, t0)), "pty")
    rt.add(emu)
    rt.add(drv)
    raw, diags = [], []
    rt.bus.subscribe("/gnss/raw", raw.append)
    rt.bus.subscribe("/diagnostics", diags.append)
    rt.run_for(2.5)
    rt.stop()
    caster.stop = True
    assert drv.ntrip.connects >= 2  # reconnected after the caster dropped the first session
    assert emu.rtcm_frames >= 12  # corrections went driver → wire → receiver, frames intact
    assert any(b"GGA" in g for g in caster.ggas)  # VRS: the receiver's own GGA went up
    assert ("HTTP/1.0" if version == 1 else "Ntrip-Version: Ntrip/2.0") in caster.requests[0]
    # credentials never reach the recording or a diagnostic
    assert not any(b"s3cret" in c.data or b"cm92ZXI6czNjcmV0" in c.data for c in raw)
    assert not any("s3cret" in d.message or any("s3cret" in v for _, v in d.values) for d in diags)


HEADING_LOGS = {"hemi.log", "rst39.log", "saab-r4.log", "skytraq-PX1172RH_DS.log"}


def test_every_gpsd_log_through_the_driver(realdata):
    """Each receiver capture replayed byte for byte through a (muted) emulator into the driver:
    no handler ever raises, NMEA/UBX logs give fixes, heading logs give headings, and the
    SiRF-binary log (bu303, whose bytes happen to contain '$') gives counted errors."""
    for log in sorted((realdata / "gpsd").glob("*.log")):
        rt = Runtime("lockstep")
        drv, emu = build_pair("gnss", _device(), None, "mem")
        rt.add(emu)
        rt.add(drv)
        rt.start()
        raw = log.read_bytes()
        emu.replay_raw(RawChunk(i * NS_PER_S // 100, "gnss", raw[i * 200:(i + 1) * 200])
                       for i in range(len(raw) // 200 + 1))
        rt.run_for(len(raw) / 200 / 100 + 1)
        rt.stop()
        assert rt.scheduler.error_count == 0, log.name
        if log.name != "bu303-moving.log":
            assert drv.fixes > 0, log.name
        else:
            assert drv.errors["bad_checksum"] >= 5 and drv.fixes == 0
        if log.name in HEADING_LOGS:
            assert drv.headings > 0, log.name
        assert drv.fixes <= drv.counts["nmea"] + drv.counts["ubx"]
