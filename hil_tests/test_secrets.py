"""NTRIP credentials never reach a recording, an export, a replay, a log or an error message;
a vehicle file can take the password from the environment or a file instead."""

from __future__ import annotations

import base64
import logging
import subprocess
import sys
from pathlib import Path

import pytest
from inproc_cli import agrihil

from agrihil.config import redact_secrets
from agrihil.drivers.gnss.ntrip import NtripOptions, build_request
from agrihil.errors import UserError

ROOT = Path(__file__).resolve().parents[1]
PASSWORD = "Hunter2pw"
URL = f"ntrip://rover:{PASSWORD}@127.0.0.1:9/RTK1"


def _cli(*args: str, cwd: Path) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "agrihil", *args], capture_output=True,
                          text=True, cwd=cwd, timeout=240)


def _leaks(root: Path) -> list[str]:
    needles = (PASSWORD.encode(), base64.b64encode(f"rover:{PASSWORD}".encode()))
    return [str(p) for p in root.rglob("*") if p.is_file()
            and any(n in p.read_bytes() for n in needles)]


def test_redaction_masks_only_the_password():
    assert redact_secrets(URL) == "ntrip://rover:***@127.0.0.1:9/RTK1"
    assert redact_secrets(f'{{"url": "{URL}"}}') == '{"url": "ntrip://rover:***@127.0.0.1:9/RTK1"}'
    for plain in ("ntrip://rover@caster:2101/M", "tcp://192.168.0.10:10940",
                  "serial:///dev/ttyUSB1?baudrate=115200"):
        assert redact_secrets(plain) == plain


def test_password_from_environment_or_file(tmp_path, monkeypatch):
    base = "ntrip://rover@caster.example:2101/RTK1"
    monkeypatch.setenv("AGRIHIL_TEST_NTRIP", PASSWORD)
    _, req = build_request(NtripOptions(url=base, password_env="AGRIHIL_TEST_NTRIP"))
    assert base64.b64encode(f"rover:{PASSWORD}".encode()) in req
    f = tmp_path / "ntrip.secret"
    f.write_text(PASSWORD + "\n")
    _, req = build_request(NtripOptions(url=base, password_file=str(f)))
    assert base64.b64encode(f"rover:{PASSWORD}".encode()) in req
    monkeypatch.delenv("AGRIHIL_TEST_NTRIP")
    with pytest.raises(UserError, match="AGRIHIL_TEST_NTRIP is not set"):
        build_request(NtripOptions(url=base, password_env="AGRIHIL_TEST_NTRIP"))
    with pytest.raises(ValueError, match="give it once"):
        NtripOptions(url=URL, password_env="AGRIHIL_TEST_NTRIP")


def test_config_error_does_not_print_the_password(tmp_path):
    cfg = tmp_path / "v.yaml"
    cfg.write_text("name: x\nkind: differential\ndimensions: {length_m: 1, width_m: 1, "
                   "track_m: 1, wheel_radius_m: 0.1}\ndevices:\n  gnss: {driver: gnss, "
                   f"url: 'tcpx://rover:{PASSWORD}@127.0.0.1', options: {{rate_hz: 0}}}}\n")
    r = agrihil("config", "check", str(cfg))
    assert r.returncode == 2 and "devices.gnss" in r.stderr
    assert PASSWORD not in r.stdout + r.stderr


def _vehicle(tmp_path: Path) -> Path:
    text = (ROOT / "configs" / "rice_weeder.yaml").read_text()
    text = text.replace("secondary_antenna: [0.0, -0.8, 1.5]}",
                        f'secondary_antenna: [0.0, -0.8, 1.5], ntrip: {{url: "{URL}"}}}}')
    # uncompressed, so that a password anywhere in the files would be found by a byte search
    text = text.replace("  out_dir: runs/rice", "  out_dir: runs/rice\n  compression: none\n"
                        "  disk_floor_mb: 0")
    assert PASSWORD in text and "compression: none" in text
    p = tmp_path / "vehicle.yaml"
    p.write_text(text)
    return p


@pytest.mark.slow
def test_no_password_in_recording_export_replay_or_log(tmp_path, caplog):
    from agrihil.logging import bagio

    caplog.set_level(logging.INFO)  # the in-process commands' log lines, as a shell shows them

    cfg = _vehicle(tmp_path)
    out = tmp_path / "out"
    live = tmp_path / "live.yaml"  # the live path also stores the YAML text itself
    live.write_text("name: secret-test\nkind: differential\ndimensions: {length_m: 1, width_m: 1,"
                    " track_m: 1, wheel_radius_m: 0.1}\ndevices:\n  gnss:\n    driver: gnss\n"
                    "    url: serial:///dev/ttyUSB1?baudrate=115200\n    emulate: true\n"
                    f"    options: {{ntrip: {{url: '{URL}'}}}}\n"
                    "recording: {compression: none, disk_floor_mb: 0}\n")
    # the simulated recording in a real process: its log goes to stderr through the handler
    # `agrihil` sets up; the rest in this process (a fresh interpreter each cost seconds of
    # imports), their log lines caught by caplog through the same redacting formatter
    runs = [
        _cli("record", "--config", str(cfg), "--out", str(out / "sim"), "--emulate",
             "sim:rice-paddy", "--duration", "1", cwd=tmp_path),
        agrihil("record", "--config", str(live), "--out", str(out / "live"), "--duration", "1.5"),
    ]
    runs += [
        agrihil("replay", str(out / "sim"), "--out", str(out / "replay"), "--no-progress"),
        agrihil("export", str(out / "sim"), "--topic", "/agrihil/metadata", "--csv",
                str(out / "meta.csv")),
        agrihil("export", str(out / "live"), "--topic", "/agrihil/metadata", "--csv",
                str(out / "live.csv")),
    ]
    for i, r in enumerate(runs):
        # the live run's emulated GNSS has no data source: its recording is whole but the
        # device delivered nothing, which `record` reports with exit code 1
        assert r.returncode == (1 if i == 1 else 0), r.stderr
        assert PASSWORD not in r.stdout + r.stderr
    # both log paths carried the lines that name the caster, masked
    assert "NTRIP ntrip://" in runs[0].stderr and "NTRIP ntrip://" in caplog.text
    assert PASSWORD not in caplog.text
    # the recordings did store the configs — masked
    for rec in ("sim", "live"):
        meta = bagio.custom_data(out / rec)
        assert "ntrip://rover:***@127.0.0.1:9/RTK1" in meta["agrihil.vehicle"]
    assert "rover:***@" in bagio.custom_data(out / "live")["agrihil.config_yaml"]
    assert "rover:***@" in (out / "meta.csv").read_text()
    assert _leaks(out) == []
    # replay.mcap is compressed: read back its metadata and metadata messages too
    texts = list(bagio.custom_data(out / "replay" / "replay.mcap").values())
    texts += [str(m.msg.data) for m in bagio.iter_messages(out / "replay" / "replay.mcap",
                                                           ["/agrihil/metadata"])]
    assert texts and not any(PASSWORD in t for t in texts)
