"""The pipeline registry in agrihil.stack: perception pipelines bring fusion along, once."""

from __future__ import annotations

import pytest

from agrihil.config import load_vehicle
from agrihil.errors import UserError
from agrihil.perception.rows_gridmap import GridMapRowsComponent
from agrihil.perception.rows_lidar import LidarRowsComponent
from agrihil.stack import build_pipelines, configured


def test_rows_pipelines_pull_in_fusion_once(configs_dir):
    v = load_vehicle(configs_dir / "rice_weeder.yaml")
    comps = build_pipelines(["fusion", "rows_lidar", "rows_gridmap"], v)
    names = [c.name for c in comps]
    assert names.count("clock_sync") == 1 and names.count("pose") == 1
    assert sum(isinstance(c, LidarRowsComponent) for c in comps) == 1
    assert sum(isinstance(c, GridMapRowsComponent) for c in comps) == 1
    lidar = next(c for c in comps if isinstance(c, LidarRowsComponent))
    assert lidar.detector.t_lidar_steps == pytest.approx(23.54, abs=0.05)  # the seed's rig


def test_the_configs_pipelines_split_into_built_and_not_yet_built(configs_dir):
    built, missing = configured(load_vehicle(configs_dir / "strawberry_robot.yaml"))
    assert "rows_gridmap" in built and all(m not in built for m in missing)
    with pytest.raises(UserError, match="no such pipeline"):
        build_pipelines(["rows_lidarr"], load_vehicle(configs_dir / "rice_weeder.yaml"))


def test_rows_lidar_needs_a_lidar(configs_dir):
    with pytest.raises(UserError, match="no hokuyo"):
        build_pipelines(["rows_lidar"], load_vehicle(configs_dir / "strawberry_robot.yaml"))
