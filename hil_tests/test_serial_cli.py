"""`agrihil decode` and `agrihil emulate` as a user runs them."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import time

import serial

from agrihil.drivers.gnss import nmea

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def _agrihil(*args, timeout=30):
    """The real command in a subprocess (exit codes and stderr exactly as a user sees them)."""
    return subprocess.run([sys.executable, "-m", "agrihil", *args], capture_output=True, text=True,
                          cwd=ROOT, timeout=timeout)


def _run(*args):
    """The same command in-process (fast): typer's test runner on the one `agrihil` app."""
    from typer.testing import CliRunner

    from agrihil.cli import app

    r = CliRunner().invoke(app, list(args))
    r.returncode = r.exit_code
    return r


def test_decode_nmea_json_lines(realdata):
    r = _run("decode", "nmea", str(realdata / "gpsd" / "skytraq-PX1172RH_DS.log"), "--json")
    assert r.returncode == 0, r.stderr
    objs = [json.loads(line) for line in r.stdout.splitlines()]
    fixes = [o for o in objs if o["kind"] == "fix" and o["lat"] is not None]
    assert fixes and {"utc", "lat", "lon", "alt_m", "quality", "sats", "hdop"} <= set(fixes[0])
    assert any(o["quality"] == 5 for o in fixes)  # RTK float in this log
    heads = [o for o in objs if o["kind"] == "heading"]
    assert heads and heads[0]["heading_deg"] == 244.28 and heads[0]["utc"] is not None
    assert any(o["kind"] == "velocity" and "speed_mps" in o and "track_deg" in o for o in objs)


def test_decode_reports_bad_sentences_and_goes_on(tmp_path):
    f = tmp_path / "bad.nmea"
    good = nmea.with_checksum("GPGGA,120000.00,4807.0380,N,01131.0000,E,4,12,0.9,545.4,M,46.9,M,1.0,0031")
    f.write_bytes(good.replace(b"4807", b"4808") + good + b"$GPGST,120000.00,0.1,,,,0.02,0.03,0.05\r\n")
    r = _run("decode", "nmea", str(f), "--json")
    objs = [json.loads(line) for line in r.stdout.splitlines()]
    assert [o["kind"] for o in objs] == ["error", "fix", "gst"]
    assert "checksum" in objs[0]["reason"] and objs[1]["quality"] == 4
    assert objs[2] == {"kind": "gst", "utc": "12:00:00.000", "lat_sigma_m": 0.02, "lon_sigma_m": 0.03,
                       "alt_sigma_m": 0.05}


def test_decode_scip_xbus_ubx(realdata, tmp_path):
    r = _run("decode", "scip", str(realdata / "hokuyo_scip2" / "urg04lx_ug01_GD0044072501.raw"), "--json")
    (scan,) = [json.loads(line) for line in r.stdout.splitlines()]
    assert scan["count"] == 682 and scan["timestamp_ms"] == 11149560
    frames = json.loads((realdata / "xsens_mti" / "xbus_frames_from_tests.json").read_text())["frames"]
    cap = tmp_path / "mti.bin"
    cap.write_bytes(b"\x00\x13garbage" + b"".join(bytes.fromhex(f["frame_hex"]) for f in frames))
    r = _run("decode", "xbus", str(cap), "--json")
    objs = [json.loads(line) for line in r.stdout.splitlines()]
    imus = [o for o in objs if o["kind"] == "imu"]
    assert len(objs) == 16 and len(imus) == 9 and imus[0]["packet_counter"] == 18050
    r = _run("decode", "ubx", str(realdata / "gpsd" / "ublox-zed-f9r.log"), "--json")
    kinds = {json.loads(line)["kind"] for line in r.stdout.splitlines()}
    assert {"fix", "rtcm", "ubx"} <= kinds


def test_decode_missing_file_is_one_line_exit_2():
    r = _agrihil("decode", "xbus", "/no/such/file")
    assert r.returncode == 2 and r.stderr.strip().count("\n") == 0 and "cannot read" in r.stderr


def test_emulate_gnss_on_a_pty_prints_where_and_talks_nmea(tmp_path):
    link = tmp_path / "gnss"
    p = subprocess.Popen([sys.executable, "-m", "agrihil", "emulate", "gnss", "--url", f"pty://{link}",
                          "--seconds", "3", "--rate-hz", "20"], cwd=ROOT, stdout=subprocess.PIPE,
                         stderr=subprocess.PIPE, text=True)
    try:
        first = p.stdout.readline()
        assert "listening on /dev/pts/" in first and str(link) in first
        port = serial.Serial(str(link), 115200, timeout=0.2)
        data = b""
        t0 = time.monotonic()
        while data.count(b"GGA") < 3 and time.monotonic() - t0 < 2.5:
            data += port.read(4096)
        port.close()
        ggas = [nmea.parse(line) for line in data.split(b"\n") if b"GGA" in line and line.startswith(b"$")]
        assert len(ggas) >= 2 and all(g.quality == 4 and abs(g.lat - 31.9) < 1e-9 for g in ggas[1:])
    finally:
        p.wait(timeout=10)
    assert p.returncode == 0


def test_help_texts():
    for cmd in (["decode", "--help"], ["emulate", "--help"], ["emulate", "hokuyo", "--help"]):
        r = _run(*cmd)
        assert r.returncode == 0 and "Usage" in r.stdout


def test_emulate_gnss_replays_a_capture(tmp_path, realdata):
    link = tmp_path / "gnss"
    log = realdata / "gpsd" / "nmea-rtk.log"
    p = subprocess.Popen([sys.executable, "-m", "agrihil", "emulate", "gnss", "--url", f"pty://{link}",
                          "--seconds", "3", "--replay", str(log), "--replay-baud", "460800"], cwd=ROOT,
                         stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        assert "listening on" in p.stdout.readline()
        port = serial.Serial(str(link), 115200, timeout=0.2)
        data = b""
        t0 = time.monotonic()
        while b"$GNGGA,132819.80" not in data and time.monotonic() - t0 < 2.5:
            data += port.read(4096)
        port.close()
        assert b"$GNGGA,132819.80,4134.49721169,N" in data  # the capture, byte for byte
    finally:
        p.wait(timeout=10)
