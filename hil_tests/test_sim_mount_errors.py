"""Scenario ``mount_errors``: the simulator measures through config mount + error while every
message the stack gets still carries the config's mount."""

from __future__ import annotations

import math

import numpy as np
import pytest

from agrihil.errors import UserError
from hil_tests.test_sim import flat, robot, sim


def _centre_range(src) -> float:
    scan = src.sample(0)
    i = int(round(-scan.angle_min / scan.angle_increment))  # the beam straight ahead
    return float(scan.ranges[i])


def test_lidar_measures_through_the_true_mount():
    _, _, base = sim(flat())
    _, _, hurt = sim(flat(mount_errors={"lidar": {"pitch_deg": 2.0, "z_m": 0.03}}))
    # the forward beam meets flat ground at range h / sin(pitch), whatever the roll
    assert _centre_range(base["lidar"]) == pytest.approx(1.22 / math.sin(math.radians(35.5)), abs=1e-3)
    assert _centre_range(hurt["lidar"]) == pytest.approx(1.25 / math.sin(math.radians(37.5)), abs=1e-3)


def test_camera_renders_through_the_true_mount_but_reports_the_configured_one():
    _, _, base = sim(flat())
    _, _, hurt = sim(flat(mount_errors={"cam": {"roll_deg": 1.5}}))
    cfg_pose = robot().devices["cam"].mount.pose()
    assert hurt["cam"].mount_pose == cfg_pose  # what RgbdFrame.mount tells the stack
    _, R0 = base["cam"].camera_pose(0.0)
    _, R1 = hurt["cam"].camera_pose(0.0)
    turned = math.degrees(math.acos(np.clip((np.trace(R0.T @ R1) - 1) / 2, -1, 1)))
    assert turned == pytest.approx(1.5, abs=1e-6)


def test_ahrs_time_offset_makes_its_data_late():
    drive = {"path__speed_mps": 1.0, "path__accel_mps2": 0.5, "path__wait_s": 1.0}
    _, v, base = sim(flat(**drive))
    _, _, late = sim(flat(**drive, mount_errors={"imu": {"time_offset_ms": 40}}))
    # standing still until wait_s, then the forward specific force of the acceleration
    assert v.pose(0.9).p[0, 0] == pytest.approx(v.pose(0.0).p[0, 0])
    f_base = base["imu"].truth(1.04)[2]
    f_late = late["imu"].truth(1.08)[2]
    assert f_base[0] > 0.4 and late["imu"].truth(1.02)[2][0] == pytest.approx(0.0, abs=1e-6)
    np.testing.assert_allclose(f_late, f_base, atol=1e-9)


def test_gnss_yaw_error_turns_the_antenna_baseline():
    _, _, hurt = sim(flat(mount_errors={"gnss": {"yaw_deg": 2.0, "y_m": 0.01}}))
    g = hurt["gnss"]
    d = g.secondary - g.lever
    assert g.lever[1] == pytest.approx(0.31)
    # configured baseline is -y (0, -0.8, 0): turned 2° counter-clockwise about the main antenna
    assert math.degrees(math.atan2(d[1], d[0])) == pytest.approx(-90.0 + 2.0)


def test_mount_error_for_an_unknown_device_is_refused():
    with pytest.raises(UserError, match="front_lidr"):
        sim(flat(mount_errors={"front_lidr": {"pitch_deg": 1.0}}))
