"""`agrihil install udev|service` write what a vehicle computer needs (to a test folder), and
`agrihil record` — what the service runs — closes its recording when systemd sends SIGTERM."""

from __future__ import annotations

import os
import shutil
import signal
import subprocess
import sys
import time

import pytest
import yaml

from hil_tests.field_fixtures import HOKUYO_LINK, run_cli

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
DIMS = {"length_m": 1.0, "width_m": 0.8, "track_m": 0.6, "wheel_radius_m": 0.2}


def _vehicle(tmp_path, devices, name="field robot"):
    f = tmp_path / "vehicle.yaml"
    f.write_text(yaml.safe_dump({"name": name, "kind": "differential", "dimensions": DIMS,
                                 "devices": devices, "recording": {"out_dir": "runs"}}))
    return f


def test_udev_rules_name_the_configs_devices(tmp_path):
    cfg = _vehicle(tmp_path, {
        "front_lidar": {"driver": "hokuyo", "url": f"serial:///dev/serial/by-id/{HOKUYO_LINK}"},
        "gnss": {"driver": "gnss", "url": "serial:///dev/ttyUSB9?baudrate=115200"},
        "drive": {"driver": "cia402", "url": "can://socketcan/can0?bitrate=250000",
                  "options": {"node_id": 1, "eds": "agrihil_cia402_servo.eds"}}})
    r = run_cli("install", "udev", "--config", str(cfg), "--print")
    assert r.exit_code == 0, r.output
    rules = r.stdout
    assert ('ENV{ID_SERIAL}=="Hokuyo_Data_Flex_for_USB_URG-Series_USB_Driver", '
            'ENV{ID_USB_INTERFACE_NUM}=="00"') in rules
    assert 'SYMLINK+="agrihil/front_lidar"' in rules
    assert "# gnss: /dev/ttyUSB9 is not a /dev/serial/by-id path and is not plugged in" in rules
    assert 'KERNEL=="can0"' in rules and "bitrate 250000" in rules
    for vid in ("15d1", "2639", "1546", "03e7", "0403"):  # Hokuyo, Xsens, u-blox, OAK, FTDI
        assert f'ATTRS{{idVendor}}=="{vid}"' in rules
    r = run_cli("install", "udev", "--out", str(tmp_path / "rules.d"))
    assert r.exit_code == 0 and (tmp_path / "rules.d" / "99-agrihil.rules").read_text().startswith("# agrihil")


def test_service_unit_records_on_boot_and_restarts(tmp_path):
    cfg = _vehicle(tmp_path, {"gnss": {"driver": "gnss", "url": "serial:///dev/agrihil/gnss"}})
    r = run_cli("install", "service", str(cfg), "--out", str(tmp_path / "system"), "--user", "field",
                "--runs", str(tmp_path / "runs"))
    assert r.exit_code == 0, r.output
    unit = (tmp_path / "system" / "agrihil-field-robot.service").read_text()
    for line in ("Restart=on-failure", "KillSignal=SIGTERM", "StandardOutput=journal",
                 "User=field", "WantedBy=multi-user.target", f"ExecStartPre=/bin/mkdir -p {tmp_path}/runs"):
        assert line in unit
    assert f"-m agrihil record --config {cfg}" in unit and f"--out {tmp_path}/runs/$(date -u +%%Y" in unit
    if shutil.which("systemd-analyze"):
        v = subprocess.run(["systemd-analyze", "verify", "--man=no",
                            str(tmp_path / "system" / "agrihil-field-robot.service")],
                           capture_output=True, text=True)
        assert "agrihil-field-robot.service:" not in v.stderr, v.stderr  # no complaint about the unit


@pytest.mark.slow
def test_record_closes_the_bag_on_sigterm(tmp_path):
    cfg = _vehicle(tmp_path, {"front_lidar": {"driver": "hokuyo", "url": "serial:///dev/ttyACM9",
                                              "emulate": True, "options": {"model": "UST-10LX"}}})
    out = tmp_path / "run"
    env = {**os.environ, "PYTHONPATH": ROOT}
    p = subprocess.Popen([sys.executable, "-m", "agrihil", "record", "--config", str(cfg), "--out", str(out)],
                         cwd=ROOT, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    assert "recording" in p.stdout.readline()
    deadline = time.monotonic() + 30
    while not list(out.glob("**/*.mcap")) and time.monotonic() < deadline:
        time.sleep(0.2)  # the first scans are being written
    time.sleep(1.0)
    p.send_signal(signal.SIGTERM)
    stdout, stderr = p.communicate(timeout=30)
    assert p.returncode == 0, (stdout, stderr)
    assert "recorded" in stdout
    r = run_cli("info", str(out), "--json")
    assert r.exit_code == 0, r.output
    assert "/front_lidar/scan" in r.stdout
