"""Stopping: SIGTERM (systemd) and SIGHUP (a closed terminal) stop `record` as Ctrl-C does —
the recording is finalised (summary and index written) and the exit code is 0."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
from mcap.reader import make_reader
from test_device_health import write_rig

ROOT = Path(__file__).resolve().parents[1]


def _agrihil(*args: str, **kw) -> subprocess.Popen:
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    return subprocess.Popen([sys.executable, "-m", "agrihil", *args], cwd=ROOT, text=True, env=env,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, **kw)


def _wait_for(proc: subprocess.Popen, text: str, timeout_s: float = 60.0) -> None:
    """Read stdout until ``text`` appears (the command is running)."""
    t0 = time.monotonic()
    while time.monotonic() - t0 < timeout_s:
        line = proc.stdout.readline()
        if text in line:
            return
        if not line and proc.poll() is not None:
            break
    raise AssertionError(f"{text!r} not printed; stderr: {proc.stderr.read()}")


def _counts_of_indexed_mcap(directory: Path) -> dict[str, int]:
    """Messages per topic, from the MCAP's summary: a file without its index has none."""
    files = sorted(directory.rglob("*.mcap"))
    assert files, f"no .mcap under {directory}"
    with open(files[0], "rb") as f:
        summary = make_reader(f).get_summary()
    assert summary is not None and summary.chunk_indexes, "MCAP without its index"
    topics = {cid: ch.topic for cid, ch in summary.channels.items()}
    return {topics[cid]: n for cid, n in summary.statistics.channel_message_counts.items()}


@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGHUP])
def test_record_stops_on_sigterm_and_sighup_with_a_finalised_bag(tmp_path, sig):
    cfg = write_rig(tmp_path, f"""
  ahrs:
    driver: xsens
    url: pty://{tmp_path}/ahrs
    emulate: true
    options: {{rate_hz: 100}}
""")
    out = tmp_path / "rec"
    proc = _agrihil("record", "--config", str(cfg), "--out", str(out))  # no --duration
    _wait_for(proc, "Ctrl-C to stop")
    t0 = time.monotonic()  # the first part is open: the graph has started (an emulated
    while not list(out.rglob("*.mcap")) and time.monotonic() - t0 < 30:  # device makes no
        time.sleep(0.05)  # pty link of its own, so waiting for one only ran out the 30 s)
    time.sleep(2.0)
    proc.send_signal(sig)
    stdout, stderr = proc.communicate(timeout=60)
    assert proc.returncode == 0, stderr
    assert f"{sig.name} received" in stdout
    counts = _counts_of_indexed_mcap(out)
    assert counts.get("/ahrs/imu", 0) > 20, counts
    assert (out / "metadata.yaml").is_file() or list(out.rglob("metadata.yaml"))
