"""`agrihil monitor`: the field report end to end on a small synthetic recording whose plants,
rows and gaps are known, and its one-line errors."""

from __future__ import annotations

import csv
import json
import math
from pathlib import Path

import numpy as np
import pytest

from agrihil.config import load_vehicle
from agrihil.errors import UserError
from agrihil.logging.write_messages import write_messages
from agrihil.messages import LabelImage, Odometry, PointCloud, PoseEstimate, quat_from_rpy
from hil_tests.field_fixtures import run_cli
from hil_tests.monitoring_scene import K, Disc, base_pose, scene

ROOT = Path(__file__).resolve().parents[1]
ROWS_Y = (0.15, -0.15)
# row 0: six plants 25 cm apart; row 1: the same with the third missing (a 50 cm gap)
DISCS = [Disc(0.9 + 0.25 * i, y, 0.05 + 0.01 * (i % 2), 0.15) for y in ROWS_Y for i in range(6)]
DISCS.pop(8)
STEP_M, FRAMES, DT_NS = 0.04, 56, 100_000_000


# fusion's pose starts on an RTK float fix: 8 cm and 6° off, stated σ 10 cm; then σ 1 cm
FLOAT_FRAMES = 30
ODOM_YAW = math.radians(-30.0)
ODOM_R = np.array([[math.cos(ODOM_YAW), -math.sin(ODOM_YAW)],
                   [math.sin(ODOM_YAW), math.cos(ODOM_YAW)]])
ODOM_T = np.array([1.0, 2.0])


def _fusion_pose(t_ns: int, x: float, float_fix: bool) -> PoseEstimate:
    sd, dy, yaw = (0.10, 0.08, math.radians(6.0)) if float_fix else (0.01, 0.0, 0.0)
    cov = tuple(float(v) for v in np.diag([sd ** 2, sd ** 2, sd ** 2, 1e-4, 1e-4, 1e-4]).ravel())
    return PoseEstimate(t_ns, "world", "base_link", (x, dy, 0.0), quat_from_rpy(0.0, 0.0, yaw),
                        covariance=cov)


def _vehicle_json() -> str:
    v = load_vehicle(ROOT / "configs" / "rice_weeder.yaml")
    cam = v.devices["camera"]
    mount = cam.mount.model_copy(update={"x_m": 0.5, "y_m": 0.0, "z_m": 1.0, "pitch_deg": 90.0})
    proj = v.projection.model_copy(update={"origin_lat_deg": 50.72, "origin_lon_deg": 7.10})
    v = v.model_copy(update={"devices": {**v.devices, "camera": cam.model_copy(
        update={"mount": mount})}, "projection": proj})
    return v.model_dump_json()


def _messages(with_pose: bool = True, frames: int = FRAMES):  # noqa: ANN202 - (topic, msg)s
    stems = np.array([[d.x, d.y, 0.0] for d in DISCS], np.float32)
    yield "/truth/plants", PointCloud(0, "world", stems, intensities=np.full(len(DISCS), 0.15,
                                      np.float32), labels=np.ones(len(DISCS), np.int32))
    xs = np.linspace(-1.0, 4.0, 21)
    line_pts = np.array([[x, y, 0.0] for y in ROWS_Y for x in xs], np.float32)
    yield "/truth/row_lines", PointCloud(0, "world", line_pts,
                                         labels=np.repeat(np.arange(2), len(xs)).astype(np.int32))
    for n in range(frames):
        t = (n + 1) * DT_NS
        if with_pose:
            for j in range(4):  # 40 Hz pose, a quarter-frame ahead
                tp = t + j * DT_NS // 4
                x = STEP_M * (tp / DT_NS - 1)
                yield "/fusion/pose", _fusion_pose(tp, x, float_fix=n < FLOAT_FRAMES)
                ox, oy = ODOM_R @ (x, 0.0) + ODOM_T  # odometry in its own frame
                yield "/odom", Odometry(tp, float(ox), float(oy), ODOM_YAW, 0.4, 0.0)
        frame, inst = scene(base_pose(STEP_M * n), DISCS, t)
        ids = np.unique(inst[inst > 0]) - 1
        area = [float(np.sum(frame.depth[inst == i + 1].astype(float) ** 2) / (K.fx * K.fy))
                for i in ids]
        yield "/camera/rgbd", frame
        yield "/truth/camera/segmentation", LabelImage(t, t, "camera_optical",
                                                       (inst > 0).astype(np.uint8) * 3, inst, K)
        yield "/truth/camera/plants", PointCloud(t, "world", stems[ids], intensities=np.array(
            area, np.float32), labels=np.ones(len(ids), np.int32))


@pytest.fixture(scope="module")
def recording(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("mon") / "rec"
    write_messages(_messages(), out, metadata={"agrihil.vehicle": _vehicle_json()})
    return out


@pytest.fixture(scope="module")
def report(recording: Path) -> Path:
    out = recording.parent / "report"
    r = run_cli("monitor", str(recording), "--out", str(out), "--gap", "0.4", "--json",
                "--depth-range", "0.4,1.5")
    assert r.exit_code == 0, r.output
    return out


@pytest.mark.slow  # ~12 s idle: 56 frames rendered, then 16 trackers over them
def test_monitor_counts_every_plant_per_row_with_every_criterion(report: Path) -> None:
    s = json.loads((report / "summary.json").read_text())
    assert s["command"] == "monitor"
    assert set(s["by_method"]) == {"iou", "iou_reprojection", "dynamic_radius",
                                   "dynamic_radius_reprojection"}
    assert s["figures"]["truth_plants_count"] == 11 and s["figures"]["truth_rows_count"] == 2
    for name, m in s["by_method"].items():
        assert m["count_mu_nae_ratio"] == 0.0, name
        assert m["area_median_error_pct"] < 3.0, name
        assert {"count_r2_ratio", "count_mu_nae_skip_ratio",
                "count_mu_nae_no_depth_filter_ratio"} <= set(m)
    assert s["figures"]["subclass_accuracy_ratio"] == 1.0


@pytest.mark.slow
def test_monitor_writes_plants_rows_gaps_and_a_map(report: Path) -> None:
    # the positions hold although fusion's pose starts on a float fix 8 cm and 6° off (the
    # report places odometry by the precise fixes: perception/monitoring/anchor.py)
    plants = list(csv.DictReader(open(report / "plants.csv")))
    assert len(plants) == 11
    for p in plants:
        true = min(DISCS, key=lambda d: math.hypot(d.x - float(p["x_m"]), d.y - float(p["y_m"])))
        assert math.hypot(true.x - float(p["x_m"]), true.y - float(p["y_m"])) < 0.02
        assert float(p["area_cm2"]) == pytest.approx(math.pi * true.radius ** 2 * 1e4, rel=0.06)
        assert abs(float(p["lat_deg"]) - 50.72) < 1e-3 and p["class"] == "plant"
    rows = {int(r["row"]): r for r in csv.DictReader(open(report / "rows.csv"))}
    assert {r: int(v["count"]) for r, v in rows.items()} == {0: 6, 1: 5}
    assert int(rows[0]["gaps_count"]) == 0 and int(rows[1]["gaps_count"]) == 1
    assert float(rows[1]["gap_total_m"]) == pytest.approx(0.5, abs=0.03)
    assert (report / "map.png").stat().st_size > 10_000


def test_monitor_without_a_pose_says_so_in_one_line(tmp_path: Path) -> None:
    # a UserError: `agrihil` prints it as one line and exits 2 (cli.main)
    rec = tmp_path / "nopose"
    write_messages(_messages(with_pose=False, frames=3),
                   rec, metadata={"agrihil.vehicle": _vehicle_json()})
    r = run_cli("monitor", str(rec), "--out", str(tmp_path / "o"))
    assert isinstance(r.exception, UserError) and "no pose in this recording" in str(r.exception)
    r = run_cli("monitor", str(tmp_path / "missing"), "--out", str(tmp_path / "o"))
    assert isinstance(r.exception, UserError) and "no such recording" in str(r.exception)
    assert not (tmp_path / "o").exists()
