"""Closed loop, row following: the stack steers the emulated motors on its own detections,
scored against the simulator's truth (lockstep, deterministic).

Short runs to keep the suite fast: strawberry 15 s (about 5.5 m), rice paddy 12 s (armed at
once, active when fusion's pose is up)."""

from __future__ import annotations

import pytest
from closed_loop_fixtures import (closed_loop, corrupted, event, paddy, paddy_camera_weeder,
                                   paddy_weeder)

SERIAL_LINKS = ("front_lidar", "ahrs", "gnss")


@pytest.fixture(scope="module")
def clean_paddy(tmp_path_factory):
    """The rice weeder on LiDAR rows, 12 s, clean wires: scored by two tests."""
    tmp = tmp_path_factory.mktemp("paddy")
    return closed_loop(tmp / "run", paddy(tmp), paddy_weeder(), 12.0)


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
def test_paddy_lidar_rows_keep_the_wheels_off_the_rows(clean_paddy):
    f = clean_paddy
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



@pytest.mark.slow
def test_one_byte_in_a_thousand_corrupted_on_every_serial_link(clean_paddy, tmp_path):
    # the issue: KPIs within 10 % of the clean run. Corrupted vs clean, RMS / p95 in cm:
    # 12 s 1.11 / 1.71 vs 1.15 / 1.67, 18 s 0.93 / 1.69 vs 0.96 / 1.66, 24 s 0.81 / 1.66 vs
    # 0.84 / 1.64. Before the SCIP decoder cut a scan's lines by position and repaired the echo
    # or status of the request sent, a flipped LF, echo or status byte dropped the scan and
    # p95 was 21-23 % above the clean run (12 s 2.05, 24 s 1.99 cm), from the 4-8 s hump where
    # the weeder rides the LiDAR rows' start-up bias
    f = closed_loop(tmp_path / "run", paddy(tmp_path),
                    corrupted(paddy_weeder(), SERIAL_LINKS, 1e-3), 12.0)
    lidar = f["devices"]["front_lidar"]
    assert lidar["decode_errors_count"] > 0  # the wire was corrupted
    # 93 of 119 scans (85 before the repairs; the rest have 4+ of their 32 blocks bad)
    assert lidar["frames_count"] >= 0.75 * clean_paddy["devices"]["front_lidar"]["frames_count"]
    assert event(f, "stopping") is None
    assert f["distance_driven_m"] >= 0.9 * clean_paddy["distance_driven_m"]
    rms, p95 = "lateral_offset_rms_m", "lateral_offset_p95_m"
    assert f[rms] <= 1.1 * clean_paddy[rms], (f[rms], clean_paddy[rms])
    assert f[p95] <= 1.1 * clean_paddy[p95], (f[p95], clean_paddy[p95])
    assert f["wheel_row_clearance_min_m"] >= 0.10
