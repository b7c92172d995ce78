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


def _calibrate(log: Path, tmp: Path, command: str, *extra: str, passed: bool = True) -> dict:
    r = run_cli("calibrate", command, "--from", str(log), "--out", str(tmp / "cal.yaml"),
                "--json", *extra)
    assert r.exit_code == (0 if passed else 1), r.output
    return json.loads(r.output.strip().splitlines()[-1])


def _true(device: str, field: str) -> float:
    return getattr(CFG.devices[device].mount, field) + getattr(ERR[device], field)


def test_lidar_mount_finds_the_injected_error(log, tmp_path):
    # an earlier command's entry in the file is kept
    (tmp_path / "cal.yaml").write_text(yaml.safe_dump(CalibrationFile(
        devices={"ahrs": _entry(1, roll_deg=0.1)}).model_dump(exclude_none=True)))
    out = _calibrate(log, tmp_path, "lidar-mount", "--keep-failed", passed=False)
    f, value, limit = out["figures"], out["by_method"]["value"], out["by_method"]["limit"]
    # 1.5 s standing, then driving (GNSS speed): both give the pose, and they agree within
    # the tolerance plus their difference's noise
    assert f["standing_pitch_deg"] == pytest.approx(f["driving_pitch_deg"], abs=0.1)
    assert 5.0 < limit["standing_vs_driving_height_mm"] < 10.0
    # 35 scans: every figure is within its tolerance, but a 0.3° scatter per scan cannot
    # repeat the pitch within 0.05° (its halves' 95 % bound is ~0.2°): the verdict says so
    failed = {k for k in value if value[k] > limit[k]}
    assert failed == {"halves_95_pitch_deg"}, (value, limit)
    # the config is off by 12 mm, 0.8° and -0.5°; the fit lands near the truth
    assert f["height_m"] == pytest.approx(_true("front_lidar", "z_m"), abs=0.005)
    assert f["pitch_deg"] == pytest.approx(_true("front_lidar", "pitch_deg"), abs=0.15)
    assert f["roll_deg"] == pytest.approx(_true("front_lidar", "roll_deg"), abs=0.1)
    cal = yaml.safe_load((tmp_path / "cal.yaml").read_text())
    entry = cal["devices"]["front_lidar"]
    assert cal["format"] == "agrihil-calibration" and entry["passed"] is False
    assert set(cal["devices"]) == {"ahrs", "front_lidar"}
    assert entry["mount"]["pitch_deg"] == pytest.approx(f["pitch_deg"], abs=1e-3)
    assert set(entry["thresholds"]) <= set(entry["residuals"])
    assert (tmp_path / "cal-lidar-mount-front_lidar.png").stat().st_size > 1000


def test_camera_ground_finds_the_injected_error(log, tmp_path):
    f = _calibrate(log, tmp_path, "camera-ground", "--every", "4")["figures"]
    assert f["height_m"] == pytest.approx(_true("camera", "z_m"), abs=0.005)
    assert f["pitch_deg"] == pytest.approx(_true("camera", "pitch_deg"), abs=0.1)
    assert f["roll_deg"] == pytest.approx(_true("camera", "roll_deg"), abs=0.1)
    # the yaw (-1.5° injected) from the beds seen driving straight along them
    assert ERR["camera"].yaw_deg == -1.5 and f["yaw_frames_count"] >= 5
    assert f["yaw_deg"] == pytest.approx(_true("camera", "yaw_deg"), abs=0.2)
    entry = yaml.safe_load((tmp_path / "cal.yaml").read_text())["devices"]["camera"]
    assert entry["mount"]["yaw_deg"] == pytest.approx(f["yaw_deg"], abs=1e-3)


def test_camera_yaw_is_refused_without_a_row_or_a_straight_drive(log):
    from agrihil.calibration.logdata import depth_frames, motion_at

    frames, stamps = depth_frames(log, "camera", 4)
    speed, track = motion_at(log, CFG, stamps)
    assert (speed > 1).any()  # the recording does drive straight: each case below takes it away
    with pytest.raises(Refusal, match="no straight drive along a row"):
        camera_ground.calibrate(frames, "camera", CFG.devices["camera"].mount, yaw=True,
                                motion=(speed * 0, track))
    weaving = track + np.radians(3) * np.sin(np.arange(len(track)))
    with pytest.raises(Refusal, match="no straight drive along a row"):
        camera_ground.calibrate(frames, "camera", CFG.devices["camera"].mount, yaw=True,
                                motion=(speed, weaving))
    with pytest.raises(Refusal, match="no GNSS speed and track"):
        camera_ground.calibrate(frames, "camera", CFG.devices["camera"].mount, yaw=True)
    flat = [(np.where(np.isfinite(d), d, np.nan).astype(np.float32), k) for d, k in
            _flat_ground_depth(len(frames))]
    with pytest.raises(Refusal, match="no crop row in view"):
        camera_ground.calibrate(flat, "camera", Mount(z_m=1.0, pitch_deg=30.0), yaw=True,
                                motion=(speed, track))
    # without the yaw, the same bare ground calibrates
    assert "yaw_deg" not in camera_ground.calibrate(flat, "camera", Mount(z_m=1.0)).estimates


def _flat_ground_depth(n: int) -> list:
    """Depth images of bare flat ground from a camera 1 m up, pitched 30° down."""
    k = CameraIntrinsics(64, 40, 50.0, 50.0, 31.5, 19.5)
    u, v = np.meshgrid(np.arange(64) - 31.5, np.arange(40) - 19.5)
    # optical ray (x right, y down, z forward) → body (x fwd, z up), pitched down 30°
    p = math.radians(30)
    down = (v / 50.0) * math.cos(p) + math.sin(p)  # downward component per unit depth
    depth = np.where(down > 0.05, 1.0 / np.maximum(down, 1e-6), np.nan)
    rng = np.random.default_rng(5)
    return [((depth + rng.normal(0, 0.002, depth.shape)).astype(np.float32), k) for _ in range(n)]


def test_imu_alignment_finds_the_injected_error(log, tmp_path):
    f = _calibrate(log, tmp_path, "imu-alignment")["figures"]
    for field in ("roll_deg", "pitch_deg", "yaw_deg"):
        assert f[field] == pytest.approx(_true("ahrs", field), abs=0.2), field


@pytest.mark.realtime  # the emulators run live, over ptys, on the wall clock
def test_live_path_records_the_manoeuvre_then_calibrates_from_it(tmp_path):
    """--config alone: the vehicle's devices (here their emulators, --emulate sim:SCENARIO)
    are recorded beside --out for the manoeuvre, and the same estimator runs on it."""
    sc = tmp_path / "short.yaml"
    sc.write_text("name: short\nextends: calibration\npath: {wait_s: 1.5}\n"
                  "sensors: {camera: {render_scale: 0.05}}\n")
    r = run_cli("calibrate", "imu-alignment", "--config", str(ROOT / "configs" / "rice_weeder.yaml"),
                "--emulate", f"sim:{sc}", "--duration", "3.6", "--out", str(tmp_path / "cal.yaml"))
    assert r.exit_code == 0, r.output
    assert "Stand still on level ground" in r.output and "record it:" not in r.output
    recs = [p for p in tmp_path.iterdir() if p.name.startswith("cal-imu-alignment-")
            and p.is_dir()]
    assert len(recs) == 1 and f"recorded into {recs[0]}" in r.output
    f = _calibrate(recs[0], tmp_path, "imu-alignment")["figures"]  # the kept recording refits
    entry = yaml.safe_load((tmp_path / "cal.yaml").read_text())["devices"]["ahrs"]
    for field in ("roll_deg", "pitch_deg", "yaw_deg"):
        assert entry["mount"][field] == pytest.approx(_true("ahrs", field), abs=0.2), field
        assert f[field] == pytest.approx(entry["mount"][field], abs=1e-3)


def test_calibrate_needs_a_recording_or_a_vehicle():
    r = run_cli("calibrate", "camera-ground")
    assert str(r.exception).startswith("give --from LOG"), r.output  # cli.main: exit 2


# --------------------------------------------------------------------------- refusals


def _flat_scans(n: int, with_step: bool) -> list:
    """Synthetic scans of a LiDAR 1.2 m up pitched 50° over flat ground (and a 0.4 m step)."""
    rng = np.random.default_rng(1)
    a = np.linspace(-1.2, 1.2, 600)
    sp = math.sin(math.radians(50))
    dz = -sp * np.cos(a)
    out = []
    for _ in range(n):
        height = np.where(with_step & (np.abs(np.tan(a)) > 0.3) & (np.abs(np.tan(a)) < 0.6), 0.8, 1.2)
        r = height / -dz + rng.normal(0, 0.005, len(a))
        out.append((r.astype(np.float32), float(a[0]), float(a[1] - a[0])))
    return out


@pytest.fixture(scope="module")
def empty_log(tmp_path_factory) -> Path:
    """1 s of a vehicle whose sensors all stayed silent (only its drives recorded)."""
    from agrihil.commands.sim_cmd import run_recorded

    d = tmp_path_factory.mktemp("empty")
    drives = {k: v for k, v in CFG.devices.items() if k in ("left_drive", "right_drive")}
    run_recorded("maize", None, 1.0, d / "rec", motion="script", seed=None, render_scale=0.05,
                 command="sim", rrd=False, view=False, progress=False,
                 vehicle_cfg=CFG.model_copy(update={"devices": drives}))
    return d / "rec"


@pytest.mark.parametrize("command, says", [
    ("lidar-mount", "front_lidar: the recording has no scans of /front_lidar/scan"),
    ("camera-ground", "camera: the recording has no depth images of /camera/rgbd"),
    ("camera-intrinsics", "camera: the recording has no colour images of /camera/rgbd/color"),
    ("imu-alignment", "ahrs: the recording has no IMU samples of /ahrs/imu"),
    ("time-offsets", "ahrs: the recording has 0 IMU samples of /ahrs/imu"),
    ("gnss-antennas", "gnss: a recording has no fixes of /gnss/fix"),
])
def test_a_recording_without_the_device_is_one_refusal_line_and_exit_2(
        command, says, empty_log, tmp_path, monkeypatch, capsys):
    import sys

    from agrihil import cli

    twice = ["--from", str(empty_log)] if command == "gnss-antennas" else []
    monkeypatch.setattr(sys, "argv", [
        "agrihil", "calibrate", command, "--from", str(empty_log), *twice, "--config",
        str(ROOT / "configs" / "rice_weeder.yaml"), "--out", str(tmp_path / "cal.yaml"), "--json"])
    with pytest.raises(SystemExit) as exc:
        cli.main()
    err = capsys.readouterr().err
    lines = err.strip().splitlines()
    assert exc.value.code == 2 and len(lines) == 1 and lines[0].startswith(f"error: {says}"), err
    assert not (tmp_path / "cal.yaml").exists()


def test_lidar_mount_without_a_step_is_refused_and_says_so():
    with pytest.raises(Refusal, match="no raised step"):
        lidar_mount.calibrate(_flat_scans(10, False), "lidar", Mount(z_m=1.2, pitch_deg=50))


def test_lidar_mount_on_a_synthetic_step_recovers_the_pose():
    r = lidar_mount.calibrate(_flat_scans(10, True), "lidar", Mount(z_m=1.0, pitch_deg=45))
    assert r.estimates["height_m"] == pytest.approx(1.2, abs=0.005)
    assert r.estimates["pitch_deg"] == pytest.approx(50.0, abs=0.1)


def test_repeatability_check_takes_the_halves_95_bound_not_one_draw():
    """Seed 1002's lidar pitch: per-scan scatter 0.3°, its halves 0.15° apart by chance
    (3σ of their difference), the whole within 0.06° of the truth — a good calibration
    that the halves' one difference failed. Twice the scatter does fail."""
    from agrihil.calibration.verdict import height_pitch_roll

    rng = np.random.default_rng(7)
    n = 200
    h, r, rms = np.full(n, 1.23), np.full(n, 1.25), np.full(n, 12.0)
    p = 55.3 + rng.normal(0, 0.3, n) + np.where(np.arange(n) < n // 2, 0.075, -0.075)

    def check(pitch: np.ndarray) -> tuple[float, bool]:
        res = height_pitch_roll("lidar-mount", "lidar", Mount(z_m=1.2, pitch_deg=54.5), h, pitch,
                                r, rms, "line_rms", 25.0, "scan_lines_count")
        c = next(c for c in res.checks if c.name == "halves_95_pitch_deg")
        return res.residuals["halves_pitch_deg"], c.ok

    halves, ok = check(p)
    assert halves > 0.12 and ok
    assert not check(55.3 + 2 * (p - 55.3))[1]


def test_standing_vs_driving_allows_a_short_standstills_noise_not_a_moved_mount():
    """30 standing scans (3 s) average the pitch to ~0.055°: seeds 1002/1003 stood 0.10° and
    0.11° off a driving pitch within 0.02° of the truth. A bracket that sags 0.4° when
    driving still fails."""
    from agrihil.calibration.verdict import Result

    rng = np.random.default_rng(3)
    moving = np.arange(200) >= 30

    def check(shift_deg: float) -> bool:
        arr = {"height_m": 1.23 + rng.normal(0, 0.0036, 200), "roll_deg": 1.25 + rng.normal(0, 0.055, 200),
               "pitch_deg": 55.3 + rng.normal(0, 0.3, 200) + np.where(moving, shift_deg, 0.0)}
        arr["pitch_deg"][:30] += 0.11 - (arr["pitch_deg"][:30].mean() - 55.3)  # stood 0.11° off
        res = Result("lidar-mount", "lidar", {})
        lidar_mount._standing_vs_driving(res, arr, moving)
        return next(c for c in res.checks if c.name == "standing_vs_driving_pitch_deg").ok

    assert check(0.0)
    assert not check(-0.4)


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


def test_calibrated_intrinsics_and_time_offsets_reach_drivers_fusion_and_recordings(tmp_path):
    from agrihil.config import Vehicle
    from agrihil.drivers.camera.convert import with_calibrated_intrinsics
    from agrihil.fusion.components import fusion_components
    from agrihil.messages import RgbdFrame

    intr = {"width": 640, "height": 400, "fx": 401.5, "fy": 402.5, "cx": 321.0, "cy": 199.0,
            "distortion_model": "plumb_bob", "distortion": [0.1, -0.2, 0.0, 0.0, 0.01]}
    cal = CalibrationFile(devices={
        "camera": DeviceCalibration(date="2026-12-16T10:00:00Z", method="camera-intrinsics",
                                    extra={"intrinsics": intr}, passed=True),
        "gnss": DeviceCalibration(date="2026-12-16T10:00:00Z", method="time-offsets",
                                  time_offset_ms=42.5, passed=True)})
    (tmp_path / "c.yaml").write_text(yaml.safe_dump(cal.model_dump(exclude_none=True)))
    text = (ROOT / "configs" / "rice_weeder.yaml").read_text()
    (tmp_path / "v.yaml").write_text(text + "calibration: c.yaml\n")
    v = load_vehicle(tmp_path / "v.yaml")
    assert v.devices["gnss"].time_offset_ms == 42.5 and CFG.devices["gnss"].time_offset_ms == 0
    assert v.devices["camera"].intrinsics.fx == 401.5
    # fusion's clock sync takes the offset off the GNSS stamps
    clocks = next(c for c in fusion_components(v) if type(c).__name__ == "ClockSyncComponent")
    assert clocks.streams["/gnss/heading"].min_latency_ns == 42_500_000
    assert clocks.streams["/ahrs/imu"].min_latency_ns == 0
    # a camera driver publishes the calibrated intrinsics, scaled to its frame's size
    reported = CameraIntrinsics(320, 200, 150.0, 150.0, 160.0, 100.0)
    frame = RgbdFrame(0, 0, "camera", np.zeros((200, 320, 3), np.uint8),
                      np.zeros((200, 320), np.float32), reported)
    got = with_calibrated_intrinsics(frame, v.devices["camera"].intrinsics).intrinsics
    assert (got.fx, got.fy, got.cx, got.distortion_model) == (200.75, 201.25, 160.25, "plumb_bob")
    assert got.distortion == (0.1, -0.2, 0.0, 0.0, 0.01)
    assert with_calibrated_intrinsics(frame, None).intrinsics is reported
    # the vehicle a recording embeds (agrihil.vehicle) carries both
    back = Vehicle.model_validate_json(v.model_dump_json())
    assert back.devices["gnss"].time_offset_ms == 42.5
    assert back.devices["camera"].intrinsics == v.devices["camera"].intrinsics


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


# --------------------------------------------------------------------------- intrinsics

K_TRUE = np.array([[520.0, 0.0, 318.0], [0.0, 515.0, 243.0], [0.0, 0.0, 1.0]])
DIST_TRUE = np.array([-0.12, 0.05, 0.0, 0.0, 0.0])


def _poses(n: int, centre_m: np.ndarray, depth_m: tuple[float, float], edge: float = 0.2
           ) -> list[tuple]:
    """Board poses whose centres land on a 3 x 3 grid over the image (``edge`` in from its
    sides; then round again), tilted up to 0.45 rad: views near every edge and corner, as
    the instructions ask."""
    rng = np.random.default_rng(5)
    grid = [(u, v) for v in (edge, 0.5, 1 - edge) for u in (edge, 0.5, 1 - edge)]
    out = []
    for k in range(n):
        u, v = grid[k % len(grid)]
        rvec = rng.uniform(-0.45, 0.45, 3)
        import cv2

        R = cv2.Rodrigues(rvec)[0]
        z = rng.uniform(*depth_m)
        ray = np.linalg.solve(K_TRUE, [u * 640, v * 480, 1.0])
        out.append((rvec, ray * z - R @ centre_m))
    return out


def _render(flat: np.ndarray, px_per_m: float, poses: list[tuple]) -> list[np.ndarray]:
    """A flat board image (``px_per_m``, x right, y down) seen at known intrinsics from each
    pose: every image pixel's ray (undistorted by cv2.undistortPoints) meets the board's plane,
    and the board image is sampled there."""
    import cv2

    flat = cv2.GaussianBlur(flat, (0, 0), 1.5)
    uv = np.stack(np.meshgrid(np.arange(640.0), np.arange(480.0)), -1).reshape(-1, 1, 2)
    rays = np.concatenate([cv2.undistortPoints(uv, K_TRUE, DIST_TRUE).reshape(-1, 2),
                           np.ones((len(uv), 1))], 1)
    out = []
    for rvec, tvec in poses:
        R = cv2.Rodrigues(rvec)[0]
        scale = (R[:, 2] @ tvec) / (rays @ R[:, 2])  # ray · s meets the plane n·(p - t) = 0
        on_board = ((rays * scale[:, None]) - tvec) @ R  # board frame
        mx = (on_board[:, 0] * px_per_m).reshape(480, 640).astype(np.float32)
        my = (on_board[:, 1] * px_per_m).reshape(480, 640).astype(np.float32)
        img = cv2.remap(flat, mx, my, cv2.INTER_LINEAR, borderValue=255)
        out.append(cv2.cvtColor(img, cv2.COLOR_GRAY2RGB))
    return out


def _board_images(n: int) -> list[np.ndarray]:
    """Checkerboards (9x6 inner corners, 25 mm squares, a white margin) at known intrinsics."""
    px_per_m, sq = 4000.0, 0.025
    i, j = np.meshgrid(np.arange(int(12 * sq * px_per_m)), np.arange(int(9 * sq * px_per_m)))
    # squares from -1 to 9 (x) and -1 to 6 (y) around the inner corners, in a one-square margin
    cx, cy = i / (sq * px_per_m) - 2, j / (sq * px_per_m) - 2
    dark = ((np.floor(cx) + np.floor(cy)) % 2 == 0) & (cx >= -1) & (cx < 9) & (cy >= -1) & (cy < 6)
    flat = np.where(dark, 0, 255).astype(np.uint8)
    poses = [(r, t - _rotation(r) @ np.array([2 * sq, 2 * sq, 0.0]))
             for r, t in _poses(n, np.array([4 * sq, 2.5 * sq, 0.0]), (0.45, 0.55), edge=0.3)]
    return _render(flat, px_per_m, poses)


def _rotation(rvec: np.ndarray) -> np.ndarray:
    import cv2

    return cv2.Rodrigues(rvec)[0]


def _charuco_images(n: int, settings) -> list[np.ndarray]:
    """ChArUco boards (OpenCV's own image of the board) at known intrinsics."""
    from agrihil.calibration.camera_intrinsics import charuco_board

    px_per_m = 4000.0
    size_m = np.array([settings.columns, settings.rows]) * settings.square_m
    flat = charuco_board(settings).generateImage(tuple(int(v) for v in size_m * px_per_m))
    return _render(flat, px_per_m, _poses(n, np.array([*size_m / 2, 0.0]), (0.3, 0.4)))


def test_camera_intrinsics_recovers_known_intrinsics_from_rendered_boards():
    from agrihil.calibration import camera_intrinsics

    r = camera_intrinsics.calibrate(_board_images(12), "camera")
    e = r.estimates
    assert e["views_count"] >= 10
    assert e["fx_px"] == pytest.approx(520.0, rel=0.01) and e["fy_px"] == pytest.approx(515.0, rel=0.01)
    assert e["cx_px"] == pytest.approx(318.0, abs=3) and e["cy_px"] == pytest.approx(243.0, abs=3)
    assert e["k1_ratio"] == pytest.approx(-0.12, abs=0.03)
    assert r.residuals["reprojection_rms_px"] < 0.5
    # boards held all over the image: the coverage check passes, and so the verdict
    assert r.residuals["coverage_ratio"] >= 0.5 and r.passed, r.checks


CHARUCO = dict(columns=11, rows=8, square_m=0.02, pattern="charuco")


@pytest.fixture(scope="module")
def charuco_images() -> list[np.ndarray]:
    from agrihil.calibration import camera_intrinsics

    return _charuco_images(12, camera_intrinsics.Settings(**CHARUCO))


def test_camera_intrinsics_from_charuco_boards_partly_out_of_view(charuco_images):
    from agrihil.calibration import camera_intrinsics

    s = camera_intrinsics.Settings(**CHARUCO)
    r = camera_intrinsics.calibrate(charuco_images, "camera", s)
    e = r.estimates
    assert e["views_count"] >= 10
    # some views show only part of the board: a checkerboard detector would drop them
    assert e["corners_count"] < e["views_count"] * 10 * 7
    assert e["fx_px"] == pytest.approx(520.0, rel=0.01) and e["fy_px"] == pytest.approx(515.0, rel=0.01)
    assert e["cx_px"] == pytest.approx(318.0, abs=3) and e["cy_px"] == pytest.approx(243.0, abs=3)
    assert e["k1_ratio"] == pytest.approx(-0.12, abs=0.03)
    assert r.residuals["reprojection_rms_px"] < 0.5 and r.passed, r.checks
    with pytest.raises(Refusal, match="no 11x8 charuco found"):
        camera_intrinsics.calibrate([np.full((480, 640, 3), 128, np.uint8)] * 4, "camera", s)


def test_camera_intrinsics_without_a_board_is_refused():
    from agrihil.calibration import camera_intrinsics

    blank = [np.full((480, 640, 3), 128, np.uint8)] * 4
    with pytest.raises(Refusal, match="no 9x6 checkerboard"):
        camera_intrinsics.calibrate(blank, "camera")


class FakeOakCalibration:
    """What oak_factory reads of a ``dai.CalibrationHandler``: K at a size, the model and its
    coefficients (depthai's Perspective order, 14 of them), calibrated at 1280x960."""

    def __init__(self, k: np.ndarray, dist: np.ndarray) -> None:
        self.k, self.dist = k * [[2.0], [2.0], [1.0]], dist

    def getCameraIntrinsics(self, socket, width, height):  # noqa: N802 - depthai's names
        s = width / 1280.0
        return (self.k * [[s], [s], [1.0]]).tolist()

    def getDistortionModel(self, socket):  # noqa: N802
        return "CameraModel.Perspective"

    def getDistortionCoefficients(self, socket):  # noqa: N802
        return [*self.dist, *[0.0] * (14 - len(self.dist))]


def _fitted(k: np.ndarray, dist: np.ndarray):
    from agrihil.calibration.verdict import Result

    intr = {"width": 640, "height": 480, "fx": k[0, 0], "fy": k[1, 1], "cx": k[0, 2],
            "cy": k[1, 2], "distortion_model": "plumb_bob", "distortion": list(dist)}
    return Result("camera-intrinsics", "camera", {}, extra={"intrinsics": intr})


def test_oak_factory_comparison_agrees_with_the_same_lens_and_not_with_another():
    from agrihil.calibration import oak_factory

    same = oak_factory.factory_intrinsics(FakeOakCalibration(K_TRUE, DIST_TRUE), 640, 480, False)
    # 14 Perspective coefficients, zero beyond k3: plumb_bob (the stack's shortest name)
    assert (same.fx, same.cx, same.distortion_model) == (520.0, 318.0, "plumb_bob")
    r = oak_factory.compare(_fitted(K_TRUE * [[1.002], [1.0], [1.0]], DIST_TRUE), same)
    assert r.estimates["fx_vs_factory_ratio"] == pytest.approx(0.002, abs=1e-9)
    assert r.passed and 0.3 < r.checks[-1].value < oak_factory.MAX_SHIFT_PX  # 0.2 %: ~1 px at the corners
    # a focal length 2 % off moves the image's edges by ~6 px: the verdict fails
    other = oak_factory.factory_intrinsics(
        FakeOakCalibration(K_TRUE * [[1.02], [1.02], [1.0]], DIST_TRUE), 640, 480, False)
    r = oak_factory.compare(_fitted(K_TRUE, DIST_TRUE), other)
    assert not r.passed and r.checks[-1].name == "factory_max_shift_px"
    assert r.checks[-1].value > oak_factory.MAX_SHIFT_PX
    # an OAK that undistorts its colour output: its images carry the factory K, no distortion
    flat = oak_factory.factory_intrinsics(FakeOakCalibration(K_TRUE, DIST_TRUE), 640, 480, True)
    assert flat.distortion_model == "none"
    assert oak_factory.compare(_fitted(K_TRUE, np.zeros(5)), flat).passed


def test_camera_intrinsics_cli_compares_with_the_oak_factory_calibration(charuco_images, tmp_path,
                                                                          monkeypatch):
    import cv2

    from agrihil.calibration import oak_factory

    for k, img in enumerate(charuco_images):
        cv2.imwrite(str(tmp_path / f"{k:02d}.png"), cv2.cvtColor(img, cv2.COLOR_RGB2BGR))
    monkeypatch.setattr(oak_factory, "read_factory",
                        lambda device_id: FakeOakCalibration(K_TRUE, DIST_TRUE))
    text = (ROOT / "configs" / "rice_weeder.yaml").read_text()
    old = "options: {rgb_resolution: [1280, 720], fps: 15}"
    assert old in text
    (tmp_path / "raw.yaml").write_text(text.replace(old, old[:-1] + ", undistort_rgb: false}"))
    (tmp_path / "undistorting.yaml").write_text(text)

    def run(cfg: str):  # noqa: ANN202
        return run_cli("calibrate", "camera-intrinsics", "--images", str(tmp_path), "--config",
                       str(tmp_path / cfg), "--pattern", "charuco", "--board", "11x8",
                       "--square-m", "0.02", "--factory", "--out", str(tmp_path / "cal.yaml"),
                       "--json")

    r = run("raw.yaml")
    assert r.exit_code == 0, r.output
    out = json.loads(r.output.strip().splitlines()[-1])
    f = out["figures"]
    assert f["factory_fx_px"] == 520.0 and abs(f["fx_vs_factory_ratio"]) < 0.01
    assert out["by_method"]["value"]["factory_max_shift_px"] < 1.0
    assert out["by_method"]["limit"]["factory_max_shift_px"] == oak_factory.MAX_SHIFT_PX
    # an OAK that undistorts on the device publishes K alone, but these images were drawn
    # through a distorting lens: the comparison finds them apart and the verdict fails
    r = run("undistorting.yaml")
    assert r.exit_code == 1, r.output
    out = json.loads(r.output.strip().splitlines()[-1])
    assert out["by_method"]["value"]["factory_max_shift_px"] > oak_factory.MAX_SHIFT_PX
    # a camera that is not an OAK has no factory calibration to read
    text_rs = text.replace("driver: depthai\n    url: depthai://", "driver: realsense\n    url: realsense://")
    (tmp_path / "rs.yaml").write_text(text_rs)
    r = run("rs.yaml")
    assert str(r.exception).startswith("--factory: camera is a realsense camera"), r.output


# --------------------------------------------------------------------------- time offsets


def _weave(lag_s: float, n_s: float = 30.0) -> tuple:
    """An AHRS yaw rate at 100 Hz and a GNSS heading at 10 Hz ``lag_s`` behind it."""
    from agrihil.calibration import time_offsets  # noqa: F401  (imported by the tests below)

    t = np.arange(0, n_s, 0.01)
    yaw = 0.3 * np.sin(2 * np.pi * t / 5.0) + 0.1 * np.sin(2 * np.pi * t / 3.1)
    rate = np.gradient(yaw, t)
    th = np.arange(0, n_s, 0.1)
    heading = np.interp(th - lag_s, t, yaw)
    return (t * 1e9).astype(np.int64), rate, (th * 1e9).astype(np.int64), heading


def test_time_offsets_finds_a_late_gnss_heading():
    from agrihil.calibration import time_offsets

    r = time_offsets.calibrate(*_weave(0.060), "gnss")
    assert r.time_offset_ms == pytest.approx(60.0, abs=2.0)
    assert r.passed


def test_time_offsets_uses_only_rtk_fixed_headings_of_a_receiver_without_sigma():
    """NMEA HDT carries no σ: the fix quality picks the RTK-fixed stretch. The float
    heading before it (ten times noisier) set most of the lag's error (seeds 1001 and 1004
    failed their halves check on it, 5.6 and 9.3 ms)."""
    from agrihil.calibration import time_offsets
    from agrihil.messages import FixQuality

    t, rate, th, heading = _weave(0.060)
    float_ = th < 5e9
    rng = np.random.default_rng(4)
    noisy = heading + np.where(float_, rng.normal(0, 0.06, len(th)), rng.normal(0, 0.001, len(th)))
    quality = np.where(float_, int(FixQuality.RTK_FLOAT), int(FixQuality.RTK_FIXED))
    good = time_offsets.calibrate(t, rate, th, noisy, "gnss", np.full(len(th), np.nan),
                                  heading_quality=quality)
    every = time_offsets.calibrate(t, rate, th, noisy, "gnss", np.full(len(th), np.nan))
    assert abs(good.time_offset_ms - 60.0) < 1.0 < abs(every.time_offset_ms - 60.0)
    assert good.passed


def test_time_offsets_on_a_straight_drive_is_refused():
    from agrihil.calibration import time_offsets

    t, rate, th, _ = _weave(0.0)
    with pytest.raises(Refusal, match="not enough motion"):
        time_offsets.calibrate(t, rate * 0, th, np.zeros(len(th)), "gnss")


def test_recordings_embed_the_calibration_in_force(tmp_path):
    from agrihil.calibration_file import metadata

    (tmp_path / "c.yaml").write_text("format: agrihil-calibration\n")
    meta = metadata(tmp_path / "v.yaml", "c.yaml")
    assert meta == {"agrihil.calibration_in_force": str(tmp_path / "c.yaml"),
                    "agrihil.calibration.c.yaml": "format: agrihil-calibration\n"}
    assert metadata(tmp_path / "v.yaml", None) == {}


def test_config_check_warns_about_an_old_calibration(tmp_path):
    cal = CalibrationFile(devices={"front_lidar": _entry(400, z_m=1.2345)})
    (tmp_path / "c.yaml").write_text(yaml.safe_dump(cal.model_dump(exclude_none=True)))
    text = (ROOT / "configs" / "rice_weeder.yaml").read_text()
    (tmp_path / "v.yaml").write_text(text + "calibration: c.yaml\n")
    r = run_cli("config", "check", str(tmp_path / "v.yaml"))
    assert r.exit_code == 0, r.output
    assert "front_lidar (lidar-mount) is 400 days old" in r.output.replace("\n", " ")
    assert "1.234" in r.output  # the calibrated height is the one in force


# --------------------------------------------------------------------------- GNSS antennas


@pytest.fixture(scope="module")
def gnss_passes(tmp_path_factory) -> list[Path]:
    """7 s each over the same marker: 3 s standing, a ~6.5 m pass out, then one back (another
    day's seed); only the receiver (and the drives the config needs) is simulated."""
    from agrihil.commands.sim_cmd import run_recorded

    d = tmp_path_factory.mktemp("gnss")
    keep = {"gnss", "left_drive", "right_drive"}
    cfg = CFG.model_copy(update={"devices": {k: v for k, v in CFG.devices.items() if k in keep}})
    out = []
    for scenario, seed in (("calibration-gnss", 20), ("calibration-gnss-return", 21)):
        short = d / f"{scenario}.yaml"  # the scenarios stand 40 s; 3 s do for the test
        short.write_text(f"name: {scenario}\nextends: {scenario}\npath: {{wait_s: 3.0}}\n")
        run_recorded(str(short), None, 7.0, d / scenario, motion="script", seed=seed,
                     render_scale=0.05, command="sim", rrd=False, view=False, progress=False,
                     vehicle_cfg=cfg)
        out.append(d / scenario)
    return out


def test_gnss_antennas_finds_the_lever_arm_and_heading_offset(gnss_passes, tmp_path):
    err = load_scenario("calibration-gnss").mount_errors["gnss"]
    out = _calibrate(gnss_passes[0], tmp_path, "gnss-antennas", "--from", str(gnss_passes[1]))
    f = out["figures"]
    assert f["pass_b_heading_deg"] - f["pass_a_heading_deg"] == pytest.approx(180, abs=1)
    # the config has the main antenna at (0, 0); the truth is 3 cm forward, 2 cm right
    assert f["lever_x_m"] == pytest.approx(_true("gnss", "x_m"), abs=0.02)
    assert f["lever_y_m"] == pytest.approx(_true("gnss", "y_m"), abs=0.02)
    assert f["heading_offset_deg"] == pytest.approx(err.yaw_deg, abs=0.3)
    entry = yaml.safe_load((tmp_path / "cal.yaml").read_text())["devices"]["gnss"]
    # the file's secondary antenna makes fusion's baseline yaw the measured one
    cal = CalibrationFile.model_validate(yaml.safe_load((tmp_path / "cal.yaml").read_text()))
    from agrihil.calibration_file import apply

    d = apply(CFG, cal).devices["gnss"]
    sx, sy, _ = d.options["secondary_antenna"]
    base = math.degrees(math.atan2(sy - d.mount.y_m, sx - d.mount.x_m))
    assert base == pytest.approx(-90 + f["heading_offset_deg"], abs=0.01)
    assert entry["mount"]["x_m"] == pytest.approx(f["lever_x_m"], abs=1e-3)


def test_gnss_antennas_with_one_direction_is_refused(gnss_passes, tmp_path):
    for extra in ((), ("--from", str(gnss_passes[0]))):
        r = run_cli("calibrate", "gnss-antennas", "--from", str(gnss_passes[0]), *extra,
                    "--out", str(tmp_path / "cal.yaml"))
        # cli.main turns a Refusal (a UserError) into its one line and exit code 2
        assert isinstance(r.exception, Refusal), r.output
        assert str(r.exception).startswith("gnss: only one direction of travel")
        assert "\n" not in str(r.exception) and not (tmp_path / "cal.yaml").exists()
