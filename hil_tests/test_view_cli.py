"""`agrihil view` and `record --view` on a machine without a display: one line pointing to the
option that saves an .rrd, exit 2, no hang; the viewer they start listens on loopback only."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

from hil_tests.field_fixtures import run_cli
from logging_fixtures import Traffic

from agrihil.logging.recorder import Recorder, WriterOptions
from agrihil.logging.view import viewer_command
from agrihil.runtime import Runtime

ROOT = Path(__file__).resolve().parents[1]


def _headless(*args: str, cwd: Path) -> subprocess.CompletedProcess:
    env = {k: v for k, v in os.environ.items() if k not in ("DISPLAY", "WAYLAND_DISPLAY")}
    return subprocess.run([sys.executable, "-m", "agrihil", *args], capture_output=True,
                          text=True, cwd=cwd, env=env, timeout=60)


def test_view_without_display_points_to_save(tmp_path):
    rt = Runtime("lockstep", seed=1)
    rt.add(Recorder(tmp_path / "log", options=WriterOptions()))
    rt.add(Traffic())
    rt.run_for(0.3)
    rt.stop()
    r = _headless("view", str(tmp_path / "log"), cwd=tmp_path)
    assert r.returncode == 2, r.stdout + r.stderr
    assert r.stderr.count("\n") == 1 and "no display" in r.stderr and "--save" in r.stderr
    saved = _headless("view", str(tmp_path / "log"), "--save", str(tmp_path / "v.rrd"), cwd=tmp_path)
    assert saved.returncode == 0 and (tmp_path / "v.rrd").stat().st_size > 0


def test_record_view_hint_names_an_option_record_has(tmp_path):
    r = _headless("record", "--config", str(ROOT / "configs" / "rice_weeder.yaml"), "--out",
                  str(tmp_path / "run"), "--view", "--duration", "1", cwd=tmp_path)
    assert r.returncode == 2, r.stdout + r.stderr
    assert "--rrd" in r.stderr and "--save" not in r.stderr
    help_text = run_cli("record", "--help").stdout  # in-process: no display is involved
    assert "--rrd" in help_text


def test_viewer_listens_on_loopback_unless_asked():
    cmd = viewer_command("rerun")
    assert cmd[cmd.index("--bind") + 1] == "127.0.0.1"
    cmd = viewer_command("rerun", bind="0.0.0.0")
    assert cmd[cmd.index("--bind") + 1] == "0.0.0.0"
