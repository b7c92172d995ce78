"""Closed loop, row following: the stack steers the emulated motors on its own detections,
scored against the simulator's truth (lockstep, deterministic).

Short runs to keep the suite fast: strawberry 15 s (about 5.5 m), rice paddy 12 s (armed at
once, active when fusion's pose is up)."""

from __future__ import annotations

import pytest
from closed_loop_fixtures import closed_loop, event, paddy, paddy_camera_weeder, paddy_weeder

# The "1 in 1000 bytes corrupted on every serial link, KPIs within 10 % of clean" is
# not here yet. It was missed (8.8 cm RMS against 1.4 cm clean, and 7.5 cm clean at 5 Hz
# LiDAR) because the LiDAR row detector's start-up lane lock was luck; since that lock is
# robust the corrupted and the 5 Hz runs stay within the clean run's figures
# (benchmarks/bench_corruption.py, benchmarks/bench_lane_lock.py).


@pytest.mark.slow
def test_strawberry_gridmap_rows(tmp_path, configs_dir):
    from agrihil.config import load_vehicle

    v = load_vehicle(configs_dir / "strawberry_robot.yaml")
    f = closed_loop(tmp_path / "run", "strawberry", v, 15.0, render_scale=0.1)
    assert event(f, "active") is not None and event(f, "stopping") is None
    assert f["distance_driven_m"] > 5.0
    assert f["kpi_frames_count"] > 140
    # seed 003's robot: max 9 cm on its field; the issue's goal is p95 ≤ 3 cm, max ≤ 6 cm
    assert f["lateral_offset_p95_m"] <= 0.03
    assert f["lateral_offset_max_m"] <= 0.06


@pytest.mark.slow
def test_paddy_lidar_rows_keep_the_wheels_off_the_rows(tmp_path):
    f = closed_loop(tmp_path / "run", paddy(tmp_path), paddy_weeder(), 12.0)
    assert event(f, "active")["t_s"] < 4.0 and event(f, "stopping") is None
    assert f["distance_driven_m"] > 2.0
    assert f["lateral_offset_rms_m"] <= 0.02
    # plants are up to 12 cm wide (6 cm each side of the row line); a wheel's half width on
    # top of that is what "on a row" means — 10 cm of clearance keeps them apart
    assert f["wheel_row_clearance_min_m"] >= 0.10


@pytest.mark.slow
def test_paddy_camera_rows(tmp_path):
    # classical at render scale 0.15, camera 5 Hz: RMS 1.2 cm; before the guidance row had to
    # run parallel to the others, a line across the rows turned the weeder onto the next row
    # (RMS 6.3 cm, max 15 cm)
    f = closed_loop(tmp_path / "run", paddy(tmp_path, on_row=True),
                    paddy_camera_weeder("classical"), 10.0, render_scale=0.15)
    assert event(f, "active")["t_s"] < 1.0 and event(f, "stopping") is None
    assert f["distance_driven_m"] > 2.5
    assert f["kpi_frames_count"] > 90
    assert f["lateral_offset_rms_m"] <= 0.03
