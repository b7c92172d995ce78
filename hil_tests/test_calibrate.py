"""`agrihil calibrate`: each command finds the mount errors a simulated recording was made
with (scenario ``mount_errors``), refuses a recording without the content it needs, and
writes a versioned calibration file that the vehicle config then applies."""

from __future__ import annotations

import datetime as dt
import json
import math
from pathlib import Path

import numpy as np
import pytest
import yaml

from agrihil.calibration import camera_ground, imu_alignment, lidar_mount
from agrihil.calibration.verdict import Refusal
from agrihil.calibration_file import CalibrationFile, DeviceCalibration, MountValues, staleness
from agrihil.config import Mount, load_vehicle
from agrihil.messages import CameraIntrinsics
from agrihil.sim.scenario import load_scenario
from hil_tests.field_fixtures import run_cli

ROOT = Path(__file__).resolve().parents[1]
ERR = load_scenario("calibration").mount_errors
CFG = load_vehicle(ROOT / "configs" / "rice_weeder.yaml")


@pytest.fixture(scope="module")
def log(tmp_path_factory) -> Path:
    """3.6 s of the calibration yard: 1.5 s standing, 2 s driving off, tiny camera images."""
    from agrihil.commands.sim_cmd import run_recorded

    d = tmp_path_factory.mktemp("cal")
    sc = d / "short.yaml"
    sc.write_text("name: short\nextends: calibration\npath: {wait_s: 1.5}\n")
    run_recorded(str(sc), None, 3.6, d / "rec", motion="script", seed=None, render_scale=0.05,
                 command="sim", rrd=False, view=False, progress=False)
    return d / "rec"


def _calibrate(log: Path, tmp: Path, command: str, *extra: str) -> dict:
    r = run_cli("calibrate", command, "--from", str(log), "--out", str(tmp / "cal.yaml"),
                "--json", *extra)
    assert r.exit_code == 0, r.output
    return json.loads(r.output.strip().splitlines()[-1])


def _true(device: str, field: str) -> float:
    return getattr(CFG.devices[device].mount, field) + getattr(ERR[device], field)


def test_lidar_mount_finds_the_injected_error(log, tmp_path):
    f = _calibrate(log, tmp_path, "lidar-mount")["figures"]
    # the config is off by 12 mm, 0.8° and -0.5°; the fit lands near the truth
    assert f["height_m"] == pytest.approx(_true("front_lidar", "z_m"), abs=0.005)
    assert f["pitch_deg"] == pytest.approx(_true("front_lidar", "pitch_deg"), abs=0.15)
    assert f["roll_deg"] == pytest.approx(_true("front_lidar", "roll_deg"), abs=0.1)
    cal = yaml.safe_load((tmp_path / "cal.yaml").read_text())
    entry = cal["devices"]["front_lidar"]
    assert cal["format"] == "agrihil-calibration" and entry["passed"] is True
    assert entry["mount"]["pitch_deg"] == pytest.approx(f["pitch_deg"], abs=1e-3)
    assert set(entry["thresholds"]) <= set(entry["residuals"])
    assert (tmp_path / "cal-lidar-mount-front_lidar.png").stat().st_size > 1000


def test_camera_ground_finds_the_injected_error(log, tmp_path):
    f = _calibrate(log, tmp_path, "camera-ground", "--every", "4")["figures"]
    assert f["height_m"] == pytest.approx(_true("camera", "z_m"), abs=0.005)
    assert f["pitch_deg"] == pytest.approx(_true("camera", "pitch_deg"), abs=0.1)
    assert f["roll_deg"] == pytest.approx(_true("camera", "roll_deg"), abs=0.1)


def test_imu_alignment_finds_the_injected_error(log, tmp_path):
    f = _calibrate(log, tmp_path, "imu-alignment")["figures"]
    for field in ("roll_deg", "pitch_deg", "yaw_deg"):
        assert f[field] == pytest.approx(_true("ahrs", field), abs=0.2), field


def test_a_second_command_keeps_the_first_ones_entry(log, tmp_path):
    _calibrate(log, tmp_path, "imu-alignment")
    _calibrate(log, tmp_path, "lidar-mount")
    assert set(yaml.safe_load((tmp_path / "cal.yaml").read_text())["devices"]) == {"ahrs", "front_lidar"}


# --------------------------------------------------------------------------- refusals


def _flat_scans(n: int, with_step: bool) -> list:
    """Synthetic scans of a LiDAR 1.2 m up pitched 50° over flat ground (and a 0.4 m step)."""
    rng = np.random.default_rng(1)
    a = np.linspace(-1.2, 1.2, 600)
    sp, cp = math.sin(math.radians(50)), math.cos(math.radians(50))
    dz = -sp * np.cos(a)
    out = []
    for _ in range(n):
        height = np.where(with_step & (np.abs(np.tan(a)) > 0.3) & (np.abs(np.tan(a)) < 0.6), 0.8, 1.2)
        r = height / -dz + rng.normal(0, 0.005, len(a))
        out.append((r.astype(np.float32), float(a[0]), float(a[1] - a[0])))
    del cp
    return out


def test_lidar_mount_without_a_step_is_refused_and_says_so():
    with pytest.raises(Refusal, match="no raised step"):
        lidar_mount.calibrate(_flat_scans(10, False), "lidar", Mount(z_m=1.2, pitch_deg=50))


def test_lidar_mount_on_a_synthetic_step_recovers_the_pose():
    r = lidar_mount.calibrate(_flat_scans(10, True), "lidar", Mount(z_m=1.0, pitch_deg=45))
    assert r.estimates["height_m"] == pytest.approx(1.2, abs=0.005)
    assert r.estimates["pitch_deg"] == pytest.approx(50.0, abs=0.1)


def test_lidar_mount_without_ground_is_refused():
    rng = np.random.default_rng(2)
    scans = [(rng.uniform(0.1, 4.0, 600).astype(np.float32), -1.2, 0.004) for _ in range(10)]
    with pytest.raises(Refusal, match="no flat ground"):
        lidar_mount.calibrate(scans, "lidar", Mount())


def test_camera_ground_without_ground_is_refused():
    rng = np.random.default_rng(3)
    k = CameraIntrinsics(64, 40, 50.0, 50.0, 31.5, 19.5)
    frames = [(rng.uniform(0.5, 3.5, (40, 64)).astype(np.float32), k) for _ in range(5)]
    with pytest.raises(Refusal, match="no flat ground in view"):
        camera_ground.calibrate(frames, "cam", Mount())


def test_imu_alignment_refuses_standing_still_and_constant_motion():
    t = np.arange(500) * 10_000_000
    rng = np.random.default_rng(4)
    still = np.array([0.0, 0.0, 9.80665]) + rng.normal(0, 0.01, (500, 3))
    gyro = np.zeros((500, 3))
    with pytest.raises(Refusal, match="needs a straight drive-off"):
        imu_alignment.calibrate(t, still, gyro, "imu", Mount())
    shaking = still + rng.normal(0, 1.0, (500, 3))
    with pytest.raises(Refusal, match="no level standstill"):
        imu_alignment.calibrate(t, shaking, gyro, "imu", Mount())


# --------------------------------------------------------------------------- files


def _entry(days_old: float, serial: str | None = None, **mount: float) -> DeviceCalibration:
    when = dt.datetime.now(dt.timezone.utc) - dt.timedelta(days=days_old)
    return DeviceCalibration(date=when.isoformat(), method="lidar-mount", serial=serial,
                             mount=MountValues(**mount), passed=True)


def test_vehicle_config_applies_its_calibration_file(tmp_path):
    cal = CalibrationFile(devices={"front_lidar": _entry(1, z_m=1.2345, pitch_deg=55.1)})
    (tmp_path / "cal").mkdir()
    (tmp_path / "cal" / "c.yaml").write_text(yaml.safe_dump(cal.model_dump(exclude_none=True)))
    text = (ROOT / "configs" / "rice_weeder.yaml").read_text()
    (tmp_path / "v.yaml").write_text(text + "calibration: cal/c.yaml\n")
    m = load_vehicle(tmp_path / "v.yaml").devices["front_lidar"].mount
    assert (m.z_m, m.pitch_deg, m.roll_deg, m.x_m) == (1.2345, 55.1, 1.744, 0.45)


def test_stale_or_foreign_calibration_is_warned_about():
    v = CFG.model_copy(update={"calibration_max_age_days": 30.0, "devices": {
        **CFG.devices, "front_lidar": CFG.devices["front_lidar"].model_copy(update={"serial": "H1"})}})
    cal = CalibrationFile(devices={"front_lidar": _entry(40, serial="H2", z_m=1.2),
                                   "ahrs": _entry(2, roll_deg=0.1)})
    w = staleness(v, cal)
    assert len(w) == 2 and "40 days old" in w[0] and "serial H2" in w[1]


def test_diff_names_changes_and_the_lateral_error_they_cause(tmp_path):
    a = CalibrationFile(devices={"front_lidar": _entry(1, z_m=1.2, roll_deg=1.0)})
    b = CalibrationFile(devices={"front_lidar": _entry(1, z_m=1.2, roll_deg=2.0)})
    for name, c in (("a", a), ("b", b)):
        (tmp_path / f"{name}.yaml").write_text(yaml.safe_dump(c.model_dump(exclude_none=True)))
    r = run_cli("calibrate", "diff", str(tmp_path / "a.yaml"), str(tmp_path / "b.yaml"), "--json")
    out = json.loads(r.output)
    assert out["inputs"]["changes"] == [{"device": "front_lidar", "field": "roll_deg", "old": 1.0, "new": 2.0}]
    # 1° of roll at 1.2 m height: 1.2·tan 1° = 2.1 cm across, above the 2 cm that matters
    assert out["by_method"]["front_lidar"]["lateral_error_2m_m"] == pytest.approx(0.0209, abs=1e-4)
    assert out["inputs"]["matters"] == ["front_lidar"]
