"""`agrihil emulate`: --url is checked before anything opens, a port that cannot be bound is an
error, relative pty paths are relative to the current directory, `emulate motor` takes --url."""

from __future__ import annotations

import contextlib
import socket
import subprocess
from pathlib import Path

import pytest
from inproc_cli import agrihil


def _emulate(tmp_path: Path, *args: str) -> subprocess.CompletedProcess:
    """In this process, from ``tmp_path`` (a fresh interpreter per call cost seconds of imports)."""
    with contextlib.chdir(tmp_path):
        return agrihil("emulate", *args, "--seconds", "0.3")


def _errors(r: subprocess.CompletedProcess) -> list[str]:
    return [ln for ln in r.stderr.splitlines() if ln.startswith("error:")]


def test_busy_tcp_port_is_an_error(tmp_path):
    with socket.socket() as busy:
        busy.bind(("127.0.0.1", 0))
        busy.listen()
        port = busy.getsockname()[1]
        r = _emulate(tmp_path, "gnss", "--url", f"tcp://127.0.0.1:{port}")
    assert r.returncode == 2, r.stdout + r.stderr
    assert "listening on" not in r.stdout
    assert "Traceback" not in r.stderr
    assert len(_errors(r)) == 1 and "Address already in use" in _errors(r)[0]


def test_relative_pty_path_is_relative_to_the_current_directory(tmp_path):
    (tmp_path / "dev").mkdir()
    r = _emulate(tmp_path, "gnss", "--url", "pty://dev/gnss")
    assert r.returncode == 0, r.stderr
    assert f"(symlink {tmp_path / 'dev' / 'gnss'})" in r.stdout


@pytest.mark.parametrize("url, why", [
    ("pty:///no/such/folder/gnss", "folder /no/such/folder does not exist"),
    ("bogus://x", "an emulator listens on"),
    ("tcp://127.0.0.1:99999", "port must be a number"),
    ("tcp://127.0.0.1", "expected tcp://HOST:PORT"),
])
def test_bad_url_is_one_line(tmp_path, url, why):
    r = _emulate(tmp_path, "xsens", "--url", url)
    assert r.returncode == 2 and "Traceback" not in r.stderr
    assert r.stderr.strip().splitlines() == _errors(r) and why in _errors(r)[0]


def test_non_loopback_address_warns_once(tmp_path):
    r = _emulate(tmp_path, "hokuyo", "--url", "tcp://0.0.0.0:0")
    assert r.returncode == 0, r.stderr
    warnings = [ln for ln in r.stderr.splitlines() if "not loopback" in ln]
    assert len(warnings) == 1 and warnings[0].startswith("warning:")
    assert _emulate(tmp_path, "hokuyo", "--url", "tcp://127.0.0.1:0").stderr.count("loopback") == 0


def test_motor_takes_url_like_the_others(tmp_path):
    r = _emulate(tmp_path, "motor", "--eds", "agrihil_cia402_servo.eds", "--node-id", "5", "--url", "pty://slcan0")
    assert r.returncode == 0, r.stderr
    assert f'can.Bus(interface="slcan", channel="{tmp_path / "slcan0"}")' in r.stdout
    assert not (tmp_path / "slcan0").exists()  # the symlink goes with the emulator
    r = _emulate(tmp_path, "motor", "--eds", "agrihil_cia402_servo.eds", "--node-id", "5", "--url", "tcp://0.0.0.0:1")
    assert r.returncode == 2 and "loopback only" in r.stderr and "Traceback" not in r.stderr
