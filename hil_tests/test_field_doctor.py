"""`agrihil doctor` on emulated devices behind ptys and socketcand: a healthy vehicle exits 0;
a silent port, a receiver at another baud rate, a port that does not exist and a CANopen
node that does not answer each get their own verdict, and the exit code is 1."""

from __future__ import annotations

import json

import pytest
import yaml

from hil_tests.field_fixtures import (
    BAUD_LINK,
    GNSS_LINK,
    HOKUYO_LINK,
    MOTOR_OPTS,
    SILENT_LINK,
    XSENS_LINK,
    bench,  # noqa: F401 - the fixture
    run_cli,
)


def _vehicle(tmp_path, devices):
    f = tmp_path / "vehicle.yaml"
    f.write_text(yaml.safe_dump({
        "name": "bench", "kind": "differential",
        "dimensions": {"length_m": 1.0, "width_m": 0.8, "track_m": 0.6, "wheel_radius_m": 0.2},
        "devices": devices}))
    return f


def _serial(bench, link, baud):
    return f"serial://{bench.link(link)}?baudrate={baud}"


def test_doctor_healthy_vehicle_exits_0_with_figures(bench, tmp_path):
    cfg = _vehicle(tmp_path, {
        "front_lidar": {"driver": "hokuyo", "url": _serial(bench, HOKUYO_LINK, 115200),
                        "options": {"model": "URG-04LX"}},
        "ahrs": {"driver": "xsens", "url": _serial(bench, XSENS_LINK, 921600), "options": {"rate_hz": 25}},
        "gnss": {"driver": "gnss", "url": _serial(bench, GNSS_LINK, 115200), "options": {"rate_hz": 5}},
        "drive": {"driver": "cia402", "url": bench.can_url, "options": MOTOR_OPTS}})
    r = run_cli("doctor", str(cfg), "--seconds", "3", "--json")
    out = json.loads(r.stdout)
    by = {d["device"]: d for d in out["devices"]}
    assert r.exit_code == 0, [d["verdict"] for d in out["devices"]]
    assert out["healthy"] and all(d["healthy"] for d in by.values())
    assert by["front_lidar"]["expected_hz"] == pytest.approx(10.0)
    assert by["front_lidar"]["rate_hz"] == pytest.approx(10.0, rel=0.2)
    assert by["front_lidar"]["clock_offset_ms"] is not None  # the scanner's clock is mapped
    assert by["ahrs"]["rate_hz"] == pytest.approx(25.0, rel=0.2) and by["ahrs"]["bytes_count"] > 0
    assert by["gnss"]["fix_quality"] == "RTK_FIXED" and by["gnss"]["satellites_count"] == 14
    assert by["gnss"]["first_message"].startswith("fix RTK_FIXED 48.1173")
    assert by["drive"]["nmt_state"] == "operational" and by["drive"]["drive_state"] == "enabled"
    assert by["drive"]["heartbeat_age_ms"] is not None and by["drive"]["emcy_count"] == 0


def test_doctor_names_what_is_wrong_with_each_device_and_exits_1(bench, tmp_path):
    cfg = _vehicle(tmp_path, {
        "quiet": {"driver": "gnss", "url": _serial(bench, SILENT_LINK, 115200)},
        "wrong_baud": {"driver": "gnss", "url": _serial(bench, BAUD_LINK, 115200)},
        "unplugged": {"driver": "xsens", "url": f"serial://{tmp_path}/by-id/usb-Xsens_gone-if00"},
        "drive": {"driver": "cia402", "url": bench.can_url, "options": {**MOTOR_OPTS, "node_id": 6}}})
    r = run_cli("doctor", str(cfg), "--seconds", "4", "--json")
    assert r.exit_code == 1
    out = json.loads(r.stdout)
    by = {d["device"]: d for d in out["devices"]}
    assert not out["healthy"] and not any(d["healthy"] for d in by.values())
    assert by["quiet"]["verdict"].startswith("silent: no bytes")
    wrong = by["wrong_baud"]
    assert "wrong baud rate or protocol" in wrong["verdict"]
    # garbage at the wrong rate may frame a stray message; it must stay rare next to the errors
    assert wrong["bytes_count"] > 0
    assert wrong["messages_count"] * 10 <= max(wrong["decode_errors_count"], 1)
    assert by["unplugged"]["verdict"].startswith("cannot open")
    assert "node 6 did not boot" in by["drive"]["verdict"]


@pytest.mark.slow
def test_on_the_vehicle_order_devices_doctor_record_info(bench, tmp_path):
    """README "On the vehicle", end to end on the bench: devices --suggest writes the devices
    block, doctor passes it, record records it, info reads the recording back."""
    r = run_cli("devices", "--by-id-dir", str(bench.by_id), "--probe", "--baud", "115200",
                "--baud", "38400", "--can", bench.can_url, "--scan", "--no-cameras", "--suggest")
    devices = yaml.safe_load(r.stdout)["devices"]
    # what the engineer fills in: the drive maker's EDS, the receiver's configured rate; the
    # bench's 38400 Bd port repeats one GGA time (a stand-in, not a receiver) and goes
    devices["drive"]["options"].update(eds="agrihil_cia402_servo.eds", heartbeat_ms=500)
    devices["ahrs"]["options"] = {"rate_hz": 25}  # low: see field_fixtures
    gnss = [n for n, d in devices.items() if d["driver"] == "gnss"]
    for n in gnss:
        if "38400" in devices[n]["url"]:
            del devices[n]
        else:
            devices[n]["options"] = {"rate_hz": 5}
    cfg = _vehicle(tmp_path, devices)
    r = run_cli("doctor", str(cfg), "--seconds", "3", "--json")
    assert r.exit_code == 0, [d["verdict"] for d in json.loads(r.stdout)["devices"]]
    r = run_cli("record", "--config", str(cfg), "--out", str(tmp_path / "run"), "--duration", "2")
    assert r.exit_code == 0, r.output
    r = run_cli("info", str(tmp_path / "run"), "--json")
    assert r.exit_code == 0, r.output
    gnss_topic = next(f"/{n}/fix" for n in devices if devices[n]["driver"] == "gnss")
    for topic in ("/front_lidar/scan", "/ahrs/imu", gnss_topic, "/drive/state"):
        assert topic in r.stdout


def test_a_stray_message_among_garbage_still_reads_as_a_wrong_baud_rate():
    from types import SimpleNamespace

    from agrihil.commands.doctor import Watch, judge

    link = SimpleNamespace(bytes_in=4000, state=SimpleNamespace(value="open"), where="pty")
    garbage = SimpleNamespace(link=link, errors={"checksum": 40}, device=None, clock=None)
    out = judge(Watch(name="gnss", driver="gnss", expected_hz=None, messages=1), garbage, 4.0, 0)
    assert not out["healthy"]
    assert out["verdict"] == "4000 bytes but 40 decode errors for 1 messages: wrong baud rate or protocol?"
