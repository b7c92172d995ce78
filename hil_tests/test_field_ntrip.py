"""`agrihil ntrip check` against a loopback caster: sourcetable, connection, RTCM types and
rates; a wrong password is refused; the password is never in anything the command prints."""

from __future__ import annotations

import base64
import json
import logging
import re
import socket

import pytest

from agrihil.drivers.gnss import ubx
from hil_tests.field_fixtures import run_cli
from hil_tests.test_gnss import TinyCaster

SOURCETABLE = (b"STR;RTK1;Munich;RTCM 3.3;1005(10),1077(1);2;GPS;agri;DEU;48.12;11.52;1;0;sNTRIP;none;B;N;9600;\r\n"
               b"STR;OTHER;Elsewhere;RTCM 3.2;1004(1);2;GPS;agri;DEU;50.0;10.0;0;0;sNTRIP;none;B;N;9600;\r\n"
               b"ENDSOURCETABLE\r\n")
SECRET = "s3cret"


class SourcetableCaster(TinyCaster):
    """The driver tests' caster, which also answers ``GET /`` with a sourcetable."""

    def _client(self, c, n):
        c.settimeout(0.5)
        req = c.recv(4096, socket.MSG_PEEK)
        if req.startswith(b"GET / "):
            c.recv(4096)
            c.sendall(b"SOURCETABLE 200 OK\r\nContent-Type: text/plain\r\n\r\n" + SOURCETABLE)
            c.close()
            return
        super()._client(c, n)


def _frames():
    # 1005 (station, 0x3ED) and 1077 (GPS MSM7, 0x435) alternating
    return [ubx.rtcm_frame(bytes([0x3E, 0xD0] if i % 2 else [0x43, 0x50]) + bytes([i]) * 17)
            for i in range(10)]


@pytest.fixture
def caster():
    c = SourcetableCaster(2, _frames())
    yield c
    c.stop = True


def _assert_no_secret(r, caplog, password=SECRET):
    everything = r.stdout + (r.stderr if r.stderr_bytes is not None else "") + caplog.text
    assert SECRET not in everything
    assert base64.b64encode(f"rover:{password}".encode()).decode()[:12] not in everything


def test_ntrip_check_reports_sourcetable_and_rtcm_types(caster, caplog):
    caplog.set_level(logging.DEBUG)
    url = f"ntrip://rover:{SECRET}@127.0.0.1:{caster.port}/RTK1"
    r = run_cli("ntrip", "check", url, "--gga", "48.117,11.517", "--seconds", "3")
    assert r.exit_code == 0, r.output
    assert "2 mountpoint(s); RTK1 listed, format RTCM 3.3, wants GGA" in r.stdout
    assert "connected to ntrip://***@127.0.0.1" in r.stdout
    counts = {int(t): int(n) for t, n in re.findall(r"(\d{4})×(\d+)", r.stdout)}
    assert set(counts) == {1005, 1077} and min(counts.values()) >= 5  # 5 of each per session
    assert any(b"GGA" in g for g in caster.ggas)
    _assert_no_secret(r, caplog)
    r = run_cli("ntrip", "check", url, "--seconds", "1.5", "--json")
    fig = json.loads(r.stdout)
    assert fig["by_method"]["rtcm_1077"]["messages_count"] >= 2
    assert fig["by_method"]["rtcm_1077"]["rate_hz"] > 0
    assert fig["figures"]["mountpoints_count"] == 2 and fig["inputs"]["url"].startswith("ntrip://***@")
    _assert_no_secret(r, caplog)


def test_ntrip_check_wrong_password_is_refused_without_printing_it(caster, caplog):
    caplog.set_level(logging.DEBUG)
    # (not SECRET + "x": the caster compares base64 prefixes, and 12 bytes encode whole)
    r = run_cli("ntrip", "check", f"ntrip://rover:x{SECRET}@127.0.0.1:{caster.port}/RTK1",
                "--seconds", "1.5")
    assert r.exit_code == 1
    assert "never connected" in r.stdout and "401" in r.stdout and "RTCM: nothing received" in r.stdout
    _assert_no_secret(r, caplog, "x" + SECRET)
    r = run_cli("ntrip", "check", f"ntrip://rover:{SECRET}@127.0.0.1:{caster.port}")
    assert r.exit_code != 0 and SECRET not in r.output
