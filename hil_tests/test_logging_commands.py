"""agrihil info / export / view on a recording made by the recorder."""

from __future__ import annotations

import csv
import json
import subprocess
import sys
from pathlib import Path

import pytest
from inproc_cli import agrihil
from test_logging_recorder import record_lockstep

from agrihil.config import load_vehicle
from agrihil.logging.bagio import iter_messages

ROOT = Path(__file__).resolve().parents[1]


def cli(*args: str) -> subprocess.CompletedProcess:
    """In this process: these tests check what the commands do, and a fresh interpreter cost
    seconds of imports per call (the live pty recording and the missing viewer below keep a
    real process)."""
    return agrihil(*args)


def cli_process(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "agrihil", *args], cwd=ROOT, capture_output=True,
                          text=True, timeout=120)


@pytest.fixture(scope="module")
def run(tmp_path_factory, configs_dir):
    out = tmp_path_factory.mktemp("rec") / "run"
    traffic, _ = record_lockstep(out, seconds=3.0,
                                 vehicle=load_vehicle(configs_dir / "rice_weeder.yaml"))
    return out, traffic


def test_info_json_counts_rates_and_decode_errors(run):
    out, traffic = run
    r = cli("info", str(out), "--json")
    rep = json.loads(r.stdout)
    topics = {t["topic"]: t for t in rep["topics"]}
    assert topics["/ahrs/imu"]["count"] == traffic.sent["/ahrs/imu"]
    assert topics["/ahrs/imu"]["rate_hz"] == pytest.approx(100.0, rel=1e-6)
    assert topics["/front_lidar/scan"]["type"] == "sensor_msgs/msg/LaserScan"
    assert topics["/gnss/fix"]["gaps"] == []
    assert rep["decode_errors"]["front_lidar"]["bad_checksum_count"] == "2"
    # the traffic plays the rice weeder's LiDAR, AHRS and GNSS, not its camera and drives
    assert rep["verdict"] == "no data from camera, left_drive, right_drive"
    assert r.returncode == 1, r.stderr
    dev = {d["device"]: d for d in rep["devices"]}
    assert dev["ahrs"]["frames_count"] == traffic.sent["/ahrs/imu"]
    assert dev["front_lidar"]["verdict"] == "ok" and dev["camera"]["frames_count"] == 0
    assert rep["duration_s"] == pytest.approx(2.99, abs=0.02)


def test_info_finds_gaps(tmp_path):
    """A sensor silent for 0.5 s at 10 Hz is a gap of five periods."""
    from agrihil.logging import integrity
    from agrihil.logging.recorder import BagWriter
    from agrihil.logging import rosmsgs
    from agrihil.messages import LeaderEstimate

    w = BagWriter(tmp_path / "g")
    times = [i * 100_000_000 for i in range(10)] + [1_500_000_000 + i * 100_000_000 for i in range(5)]
    for t in times:
        _, typ, m = rosmsgs.encode(LeaderEstimate(t, True, (8.0, 0.0, 1.5)))[0]
        w.write("/leader", typ, t, rosmsgs.serialize(m, typ))
    w.close()
    tp = {t["topic"]: t for t in integrity.inspect(tmp_path / "g")["topics"]}["/leader"]
    assert len(tp["gaps"]) == 1
    assert tp["gaps"][0]["length_s"] == pytest.approx(0.6)
    assert tp["gaps"][0]["at_s"] == pytest.approx(0.9)


def test_export_csv(run, tmp_path):
    out, traffic = run
    f = tmp_path / "fix.csv"
    r = cli("export", str(out), "--topic", "/gnss/fix", "--csv", str(f))
    assert r.returncode == 0, r.stderr
    rows = list(csv.DictReader(f.open()))
    assert len(rows) == traffic.sent["/gnss/fix"]
    assert float(rows[1]["latitude"]) == pytest.approx(52.0 + 1e-7, abs=1e-12)
    assert "STATUS_FIX" not in rows[0]  # constants are not columns
    assert not any("__msgtype__" in c for c in rows[0])
    assert float(rows[0]["stamp_s"]) == pytest.approx(0.05)


def test_export_unknown_topic_is_one_line_exit_2(run, tmp_path):
    out, _ = run
    r = cli("export", str(out), "--topic", "/nope", "--csv", str(tmp_path / "x.csv"))
    assert r.returncode == 2
    assert "no topic '/nope'" in r.stderr and "Traceback" not in r.stderr


def test_info_of_missing_log_is_user_error(tmp_path):
    r = cli("info", str(tmp_path / "none"))
    assert r.returncode == 2 and "no such log" in r.stderr


def test_view_saves_rrd_with_expected_entities(run, tmp_path):
    from rerun.chunk import RrdReader

    out, traffic = run
    rrd = tmp_path / "run.rrd"
    r = cli("view", str(out), "--save", str(rrd))
    assert r.returncode == 0, r.stderr
    assert rrd.stat().st_size > 10_000
    rows: dict[str, int] = {}
    for chunk in RrdReader(rrd).stream():
        rows[chunk.entity_path] = rows.get(chunk.entity_path, 0) + chunk.num_rows
    assert rows["/world/vehicle/front_lidar/scan"] == traffic.sent["/front_lidar/scan"]
    assert rows["/world/cloud/front_lidar"] == traffic.sent["/front_lidar/scan"]
    assert rows["/plots/rows/lidar/lateral_offset_m"] == traffic.sent["/rows/lidar"]
    assert "/world/vehicle/rows/lidar" in rows
    assert "/world/vehicle/front_lidar" in rows  # the mount from /tf_static
    assert "/map/gnss" in rows


def test_replay_and_record_emulate_replay_commands(tmp_path, configs_dir):
    from test_logging_replay import N_SCANS, write_ros1

    bag = write_ros1(tmp_path / "f.bag")
    r = cli("export", str(bag), "--topic", "/imu/data", "--csv", str(tmp_path / "imu.csv"))
    assert r.returncode == 0, r.stderr
    head = (tmp_path / "imu.csv").read_text().splitlines()[0].split(",")
    assert "angular_velocity.z" in head and not any("__" in c for c in head)
    r = cli("replay", str(bag), "--out", str(tmp_path / "rp"), "--json")
    assert r.returncode == 0, r.stderr
    s = json.loads(r.stdout.strip().splitlines()[-1])
    assert s["topics"]["/front_lidar/scan"]["count"] == N_SCANS
    assert json.loads((tmp_path / "rp/summary.json").read_text())["figures"] == s["figures"]
    cal = tmp_path / "ahrs_cal.yaml"
    cal.write_text("gyro_bias_rad_s: [0.001, -0.002, 0.0]\n")
    # in this process: record closes its .rrd (footer written) before it returns, so a Python
    # caller can read it at once (it used to be whole only once the process exited)
    r = cli("record", "--config", str(configs_dir / "rice_weeder.yaml"), "--out",
                    str(tmp_path / "rec"), "--emulate", f"replay:{bag}", "--rrd",
                    str(tmp_path / "v.rrd"), "--calibration", str(cal))
    # the bag has no camera and no drives of the rice weeder: the run says so and exits 1
    assert r.returncode == 1, r.stderr
    assert "integrity: no data from camera, left_drive, right_drive" in r.stdout
    rep = json.loads(cli("info", str(tmp_path / "rec"), "--json").stdout)
    assert {t["topic"]: t["count"] for t in rep["topics"]}["/front_lidar/scan"] == N_SCANS
    assert rep["verdict"] == "no data from camera, left_drive, right_drive"
    from agrihil.logging import bagio

    meta = bagio.custom_data(tmp_path / "rec")
    assert meta["agrihil.calibration.ahrs_cal.yaml"] == cal.read_text()
    assert meta["agrihil.config_yaml"] == (configs_dir / "rice_weeder.yaml").read_text()
    import warnings

    from rerun.chunk import RrdReader  # the live view streamed the same scans
    from rerun.error_utils import RerunWarning

    with warnings.catch_warnings():
        warnings.simplefilter("error", RerunWarning)  # "RRD file has no footer": not closed
        reader = RrdReader(tmp_path / "v.rrd")
    rows: dict[str, int] = {}
    for chunk in reader.stream():
        rows[chunk.entity_path] = rows.get(chunk.entity_path, 0) + chunk.num_rows
    assert rows["/world/vehicle/front_lidar/scan"] >= N_SCANS


def test_record_sim_unknown_scenario_is_one_line(tmp_path, configs_dir):
    r = cli("record", "--config", str(configs_dir / "rice_weeder.yaml"), "--out",
            str(tmp_path / "x"), "--emulate", "sim:field")
    assert r.returncode == 2 and "built-in scenario" in r.stderr and "Traceback" not in r.stderr
    r = cli("replay", str(tmp_path / "none.bag"), "--out", str(tmp_path / "o"), "--speed", "2",
            "--max")
    assert r.returncode == 2 and "exclude" in r.stderr


def test_live_record_of_emulated_devices_over_pty(tmp_path):
    """Real-time HIL: emulators behind pseudo-terminals (and a CANopen drive on a virtual CAN
    bus), drivers on the serial ports, the recorder's writer thread; info reads it back."""
    cfg = tmp_path / "rig.yaml"
    cfg.write_text(f"""
name: rig
kind: differential
dimensions: {{length_m: 1.0, width_m: 1.0, track_m: 0.8, wheel_radius_m: 0.2}}
devices:
  front_lidar:
    driver: hokuyo
    url: pty://{tmp_path}/lidar
    emulate: true
  ahrs:
    driver: xsens
    url: pty://{tmp_path}/ahrs
    emulate: true
    options: {{rate_hz: 100}}
  left_drive:
    driver: cia402
    url: can://socketcan/can0?bitrate=500000
    emulate: true
    options: {{node_id: 2, eds: agrihil_cia402_servo.eds, gear_ratio: 50.0, encoder_cpr: 4096}}
recording: {{disk_floor_mb: 1}}
""")
    r = cli_process("record", "--config", str(cfg), "--out", str(tmp_path / "live"),
                    "--duration", "2")
    assert r.returncode == 0, r.stderr
    assert "DROPPED" not in r.stdout
    rep = json.loads(cli("info", str(tmp_path / "live"), "--json").stdout)
    # info's rate is over the recorder's log times, (n − 1) / (last − first): a sample that
    # reached the recorder L late at one end of this 2 s log moves it by L / span (75 ms, 4 %,
    # seen at idle), so it is checked loosely; the IMU's own clock and packet counter say
    # whether a sample was lost on the pty path
    rates = {t["topic"]: t["rate_hz"] for t in rep["topics"]}
    assert rates["/front_lidar/scan"] == pytest.approx(10.0, rel=0.1)
    assert rates["/ahrs/imu"] == pytest.approx(100.0, rel=0.1)
    extras = [m.msg for m in iter_messages(tmp_path / "live", ["/ahrs/imu_extras"])]
    counters = [e.packet_counter for e in extras]
    assert counters == list(range(counters[0], counters[0] + len(counters)))  # none lost
    span_s = (extras[-1].device_time - extras[0].device_time) / 10_000  # SampleTimeFine
    assert (len(extras) - 1) / span_s == pytest.approx(100.0, rel=0.01)
    counts = {t["topic"]: t["count"] for t in rep["topics"]}
    assert counts["/left_drive/state"] >= 100 and counts["/can0/raw"] >= 100  # CANopen twin
    assert rep["verdict"] == "ok"
    assert rep["parts"][0]["dropped"] == {}


def test_view_without_a_viewer_is_one_line(run):
    """No rerun viewer on this machine: one line pointing at --save, exit code 2."""
    import os

    out, _ = run
    env = dict(os.environ, PATH="/usr/bin:/bin")  # no venv bin: no `rerun` viewer to find
    r = subprocess.run([sys.executable, "-m", "agrihil", "view", str(out)], cwd=ROOT, env=env,
                       capture_output=True, text=True, timeout=120)
    assert r.returncode == 2 and "--save" in r.stderr and "Traceback" not in r.stderr


def test_record_emulate_sim_writes_one_whole_rrd(tmp_path, configs_dir):
    # the simulated run opens its own rerun stream; record opened a second one on the same
    # file beside it, never closed
    import warnings

    from rerun.chunk import RrdReader
    from rerun.error_utils import RerunWarning

    rrd = tmp_path / "v.rrd"
    r = cli("record", "--config", str(configs_dir / "rice_weeder.yaml"), "--out",
            str(tmp_path / "rec"), "--emulate", "sim:rice-paddy", "--duration", "0.6",
            "--rrd", str(rrd))
    assert r.returncode in (0, 1), r.stderr
    with warnings.catch_warnings():
        warnings.simplefilter("error", RerunWarning)
        reader = RrdReader(rrd)
    entities = {chunk.entity_path for chunk in reader.stream()}
    assert any(e.endswith("front_lidar/scan") for e in entities), sorted(entities)
