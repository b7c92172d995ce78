"""`agrihil eval rows` on recordings with known errors."""

from __future__ import annotations

import json
import math
import subprocess
from pathlib import Path

import numpy as np
import pytest
from inproc_cli import agrihil

from agrihil.logging.recorder import Recorder, WriterOptions
from agrihil.messages import PointCloud, PoseEstimate, RowEstimate, RowLine, quat_from_rpy
from agrihil.runtime import Component, Runtime

ROOT = Path(__file__).resolve().parents[1]
ANGLE = math.radians(0.5)


def cli(*args: str) -> subprocess.CompletedProcess:
    """In this process (``inproc_cli``): a fresh interpreter per call cost seconds of imports."""
    return agrihil(*args)


class Field(Component):
    """A vehicle driving along x at 0.5 m/s between rows at y = ±0.15 (and, for the grid map, one at 0);
    LiDAR rows 10 mm left of the truth and 0.5° off; grid-map centre rows alternately
    ±2 cm off 2 m ahead, every tenth frame rejected."""

    def __init__(self, truth: bool = True) -> None:
        super().__init__("field")
        self.truth = truth
        self.k = 0

    def on_start(self) -> None:
        if self.truth:
            xs = np.arange(-5.0, 20.0, 0.25)
            lines = np.concatenate([np.column_stack([xs, np.full(len(xs), y), np.zeros(len(xs))])
                                    for y in (-0.15, 0.15, 0.0)]).astype(np.float32)
            labels = np.repeat(np.arange(3, dtype=np.int32), len(xs))
            self.publish("/truth/row_lines", PointCloud(0, "world", lines, labels=labels))
            px = np.arange(-5.0, 20.0, 0.14)
            plants = np.concatenate([np.column_stack([px, np.full(len(px), y), np.zeros(len(px))])
                                     for y in (-0.15, 0.15)]).astype(np.float32)
            self.publish("/truth/plants", PointCloud(0, "world", plants,
                                                     labels=np.ones(len(plants), np.int32)))
        self.every(0.02, self.pose)
        self.every(0.1, self.rows)

    def pose(self) -> None:
        t = self.now_ns()
        p = PoseEstimate(t, "world", "base_link", (0.5 * t / 1e9, 0.0, 0.0), quat_from_rpy(0, 0, 0))
        if self.truth:
            self.publish("/truth/pose", p)
        self.publish("/fusion/pose", p)

    def rows(self) -> None:
        t = self.now_ns()
        if t < 200_000_000:
            return  # the pose buffers hold poses before the first estimate
        d = (math.cos(ANGLE), math.sin(ANGLE), 0.0)
        lidar = (RowLine(0, (0.0, 0.16, 0.0), d), RowLine(-1, (0.0, -0.14, 0.0), d))
        self.publish("/rows/lidar", RowEstimate(t, "lidar", lidar, True, 0.01, ANGLE))
        self.k += 1
        off = 0.02 if self.k % 2 else -0.02
        valid = self.k % 10 != 0
        self.publish("/rows/gridmap", RowEstimate(t, "gridmap", (), valid, off if valid else math.nan,
                                                  0.0 if valid else math.nan))


def _record(out: Path, truth: bool = True) -> Path:
    rt = Runtime("lockstep")
    rt.add(Recorder(out, options=WriterOptions(split_size_mb=None, disk_floor_mb=0)))
    rt.add(Field(truth))
    rt.run_until(3_050_000_000)
    rt.stop()
    return out


@pytest.fixture(scope="module")
def rec(tmp_path_factory) -> Path:
    return _record(tmp_path_factory.mktemp("eval") / "rec")


def test_eval_rows_scores_recorded_estimates_as_the_seeds_tables(rec, tmp_path):
    png = tmp_path / "errors.png"
    r = cli("eval", "rows", str(rec), "--json", "--plot", str(png))
    assert r.returncode == 0, r.stderr
    out = json.loads(r.stdout)
    assert out["command"] == "eval rows" and out["inputs"]["truth_rows_count"] == 3
    lidar = out["by_method"]["lidar_recorded"]
    assert lidar["lateral_error_mean_mm"] == pytest.approx(10.0, abs=0.01)
    assert lidar["mean_angle_error_deg"] == pytest.approx(0.5, abs=1e-3)
    # plants 10 mm off a line 0.5° off, over x ∈ [−1, 1.5]: |10 + x·tan 0.5°| mm
    assert lidar["plant_error_min_mm"] == pytest.approx(10 - 8.7 * 1.0 + 0, abs=0.5)
    assert lidar["plant_error_max_mm"] == pytest.approx(10 + 8.73 * 1.5 / math.cos(ANGLE) * 1.0,
                                                        abs=0.5)
    grid = out["by_method"]["gridmap_recorded"]
    n = grid["frames_count"]
    dev = [2.0 if k % 2 else -2.0 for k in range(1, n + 1) if k % 10]
    assert n == 29 and grid["centre_deviation_sd_cm"] == pytest.approx(np.std(dev), abs=1e-3)
    assert grid["centre_deviation_mean_cm"] == pytest.approx(np.mean(dev), abs=1e-3)
    assert grid["rejected_frames_per_1000_count"] == pytest.approx(1000 * 2 / 29, abs=0.01)
    assert png.exists() and png.stat().st_size > 1000


def test_eval_rows_with_a_surveyed_truth_csv(rec, tmp_path):
    csv = tmp_path / "rows.csv"
    csv.write_text("row_id,x_m,y_m\n" + "".join(f"{i},{x},{y}\n" for i, y in ((0, -0.15), (1, 0.15))
                                                for x in (-5.0, 0.0, 5.0, 10.0)))
    r = cli("eval", "rows", str(rec), "--truth", str(csv), "--json")
    assert r.returncode == 0, r.stderr
    out = json.loads(r.stdout)
    assert out["inputs"]["truth"].startswith("survey")
    assert out["by_method"]["lidar_recorded"]["lateral_error_mean_mm"] == pytest.approx(10.0, abs=0.01)


def test_a_recording_without_truth_is_one_line_and_exit_2(tmp_path):
    rec = _record(tmp_path / "foreign", truth=False)
    r = cli("eval", "rows", str(rec))
    assert r.returncode == 2
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and "no row truth" in lines[0] and "--truth" in lines[0]
