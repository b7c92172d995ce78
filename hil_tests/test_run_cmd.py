"""`agrihil run`: a device missing at start is named and the supervisor stays idle; SIGTERM
stops the vehicle through the supervisor before the command exits 0."""

from __future__ import annotations

import signal
import time

import pytest
from test_stopping import _agrihil, _wait_for

RIG = """name: rig
kind: differential
dimensions: {{length_m: 1.0, width_m: 1.0, track_m: 0.8, wheel_radius_m: 0.2}}
devices:
  front_lidar:
    driver: hokuyo
    url: {lidar_url}
    emulate: {lidar_emulated}
    mount: {{x_m: 0.45, z_m: 1.22, pitch_deg: 54.5}}
  drive_controller:
    driver: roboteq
    url: can://socketcan/{channel}?bitrate=500000
    emulate: true
    # slow heartbeat and cycle: a loaded CI machine's real-time thread can be late by 200 ms,
    # and the supervisor rightly refuses to arm on a drive it takes for silent
    options: {{node_id: 1, eds: agrihil_roboteq_dual.eds, gear_ratio: 30.0, encoder_cpr: 1024,
              wheel_radius_m: 0.2, heartbeat_ms: 500, control_rate_hz: 10}}
drive: {{left: "drive_controller:1", right: "drive_controller:2"}}
pipelines: [rows_lidar]
control: {{mode: row_following, row_source: lidar}}
recording: {{disk_floor_mb: 1}}
"""


def _rig(tmp_path, lidar_url: str, emulated: bool) -> str:
    cfg = tmp_path / "rig.yaml"
    cfg.write_text(RIG.format(lidar_url=lidar_url, lidar_emulated=str(emulated).lower(),
                              channel=f"vcan_{tmp_path.name[-8:]}"))
    return str(cfg)


@pytest.mark.slow
def test_a_device_missing_at_start_is_named_and_the_supervisor_stays_idle(tmp_path):
    cfg = _rig(tmp_path, "serial:///dev/agrihil-no-such-port?baudrate=115200", False)
    proc = _agrihil("run", "--config", cfg, "--duration", "3", "--arm", "--startup", "1.5")
    out, err = proc.communicate(timeout=120)
    assert proc.returncode == 0, err
    lines = [ln for ln in out.splitlines() if ln.startswith("device ")]
    assert lines == ["device front_lidar: nothing received since start; supervisor stays idle "
                     "(check the cable, the URL, `agrihil doctor`)"]
    assert out.splitlines()[-1] == "safety: idle (started)"


@pytest.mark.slow
def test_sigterm_stops_the_vehicle_through_the_supervisor(tmp_path):
    cfg = _rig(tmp_path, f"pty://{tmp_path}/lidar", True)
    proc = _agrihil("run", "--config", cfg, "--arm", "--startup", "3.0", "--record",
                    str(tmp_path / "rec"))
    _wait_for(proc, "Ctrl-C stops the vehicle")
    time.sleep(6.0)  # started, devices up, armed
    proc.send_signal(signal.SIGTERM)
    out, err = proc.communicate(timeout=60)
    assert proc.returncode == 0, err
    assert "device " not in out  # every device delivered
    assert "SIGTERM received: vehicle stopped through the supervisor, recording finalised" in out
    # armed (no rows yet on an empty emulated scan), then stopped by the signal
    assert out.splitlines()[-1] == "safety: stopped (operator stop (SIGTERM))"
