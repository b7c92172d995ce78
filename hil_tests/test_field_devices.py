"""`agrihil devices` against emulated devices on ptys with by-id-style links, a silent port,
a receiver at another baud rate, and a CANopen drive behind socketcand."""

from __future__ import annotations

import json

import yaml

from agrihil.config import Device
from hil_tests.field_fixtures import (
    BAUD_LINK,
    GNSS_LINK,
    HOKUYO_LINK,
    SILENT_LINK,
    XSENS_LINK,
    bench,  # noqa: F401 - the fixture
    run_cli,
    run_cli_input,
)


def test_devices_probe_names_every_port_and_scan_finds_the_drive(bench):
    r = run_cli("devices", "--by-id-dir", str(bench.by_id), "--probe", "--baud", "115200",
                "--baud", "38400", "--can", bench.can_url, "--scan", "--no-cameras", "--json")
    assert r.exit_code == 0, r.output
    out = json.loads(r.stdout)
    by_link = {p["by_id"].rsplit("/", 1)[-1]: p for p in out["serial"] if p["by_id"]}
    assert set(by_link) == {HOKUYO_LINK, XSENS_LINK, GNSS_LINK, SILENT_LINK, BAUD_LINK}
    probe = {k: v["probe"] for k, v in by_link.items()}
    assert probe[HOKUYO_LINK]["kind"] == "hokuyo" and probe[HOKUYO_LINK]["fields"]["PROT"].startswith("SCIP")
    assert probe[XSENS_LINK]["kind"] == "xsens"
    assert probe[GNSS_LINK]["kind"] == "gnss" and int(probe[GNSS_LINK]["fields"]["nmea"]) >= 2
    assert probe[SILENT_LINK]["kind"] == "silent" and probe[SILENT_LINK]["bytes_seen"] == 0
    # the receiver talks 38400 Bd: noise at 115200, NMEA once the port runs at its rate
    assert probe[BAUD_LINK]["kind"] == "gnss" and probe[BAUD_LINK]["baudrate"] == 38400
    assert by_link[HOKUYO_LINK]["device"].startswith("/dev/pts/")
    (can_if,) = [c for c in out["can"] if c["url"] == bench.can_url]
    (node,) = can_if["nodes"]  # node 5 answers; no other ID does
    assert node["node_id"] == 5 and node["profile"] == "CiA 402"
    assert node["vendor_id"] is not None


def test_devices_wrong_baud_rate_is_reported_as_such(bench):
    r = run_cli("devices", "--by-id-dir", str(bench.by_id), "--probe", "--baud", "115200",
                "--no-cameras", "--json")
    out = json.loads(r.stdout)
    (p,) = [p for p in out["serial"] if (p["by_id"] or "").endswith(BAUD_LINK)]
    assert p["probe"]["kind"] == "unknown" and p["probe"]["bytes_seen"] > 0
    assert "wrong baud rate" in p["probe"]["detail"]


def test_devices_scan_of_an_empty_bus_lists_no_node(bench):
    bench.motor.stop()  # the drive is powered off: nothing answers
    r = run_cli("devices", "--by-id-dir", str(bench.by_id), "--can", bench.can_url, "--scan",
                "--no-cameras", "--json")
    assert r.exit_code == 0, r.output
    (can_if,) = [c for c in json.loads(r.stdout)["can"] if c["url"] == bench.can_url]
    assert can_if["nodes"] == [] and can_if["error"] is None


def test_devices_suggest_is_a_devices_block_with_by_id_paths(bench):
    r = run_cli("devices", "--by-id-dir", str(bench.by_id), "--probe", "--baud", "115200",
                "--baud", "38400", "--can", bench.can_url, "--scan", "--no-cameras", "--suggest")
    assert r.exit_code == 0, r.output
    devices = yaml.safe_load(r.stdout)["devices"]
    assert {d["driver"] for d in devices.values()} == {"hokuyo", "xsens", "gnss", "cia402"}
    lidar = devices["front_lidar"]
    assert lidar["url"] == f"serial://{bench.link(HOKUYO_LINK)}?baudrate=115200"
    assert lidar["options"] == {"model": "URG-04LX"}  # from the VV product name
    gnss = sorted(d["url"] for d in devices.values() if d["driver"] == "gnss")
    assert gnss == sorted([f"serial://{bench.link(BAUD_LINK)}?baudrate=38400",
                           f"serial://{bench.link(GNSS_LINK)}?baudrate=115200"])
    assert devices["drive"]["options"]["node_id"] == 5
    for d in devices.values():
        Device.model_validate(d)  # each entry is a valid vehicle-file device


def test_decode_a_live_port_and_stdin(bench):
    url = f"serial://{bench.link(GNSS_LINK)}?baudrate=115200"
    r = run_cli("decode", "nmea", "--port", url, "--seconds", "1.5", "--json")
    assert r.exit_code == 0, r.output
    fixes = [json.loads(line) for line in r.stdout.splitlines() if '"fix"' in line]
    assert len(fixes) >= 3 and fixes[0]["quality"] == 4 and fixes[0]["sats"] == 14  # 5 Hz
    gga = b"$GPGGA,120000.00,4807.0380,N,01131.0000,E,1,08,0.9,545.4,M,46.9,M,,*"
    from agrihil.drivers.gnss import nmea

    r = run_cli_input(nmea.with_checksum(gga[1:-1].decode()), "decode", "nmea", "-", "--json")
    assert r.exit_code == 0, r.output
    assert json.loads(r.stdout.splitlines()[0])["sats"] == 8
    r = run_cli("decode", "nmea", "--port", f"serial://{bench.by_id}/usb-gone-if00", "--seconds", "0.5")
    assert r.exit_code != 0 and "cannot open" in str(r.exception)
