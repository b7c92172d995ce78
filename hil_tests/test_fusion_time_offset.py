"""Sensor-to-sensor lag: an injected 40 ms lag found within 5 ms from the common yaw motion."""

from __future__ import annotations

import math

import numpy as np
import pytest

from agrihil.fusion.time_offset import estimate_lag, heading_rate


def yaw_rate_truth(t: np.ndarray) -> np.ndarray:
    """A weeder correcting its course between rows: several incommensurate swings."""
    return (0.15 * np.sin(2 * math.pi * 0.23 * t) + 0.08 * np.sin(2 * math.pi * 0.71 * t + 1)
            + 0.05 * np.sin(2 * math.pi * 1.37 * t + 2))


def yaw_truth(t: np.ndarray) -> np.ndarray:
    w = [(0.15, 0.23, 0), (0.08, 0.71, 1), (0.05, 1.37, 2)]
    return 0.4 + sum(-a / (2 * math.pi * f) * np.cos(2 * math.pi * f * t + p) for a, f, p in w)


LAG = 0.040


def test_camera_imu_lag_40ms_found_within_5ms():
    rng = np.random.default_rng(1)
    t_ahrs = np.arange(0, 40, 0.01)
    ahrs = yaw_rate_truth(t_ahrs) + rng.normal(0, math.radians(0.1), len(t_ahrs))
    # the camera stamps its IMU 40 ms late (its samples describe t − 40 ms); 200 Hz gyro
    t_cam = np.arange(0, 40, 0.005)
    cam = yaw_rate_truth(t_cam - LAG) + rng.normal(0, math.radians(0.3), len(t_cam))
    est = estimate_lag((t_ahrs * 1e9).astype(np.int64), ahrs, (t_cam * 1e9).astype(np.int64), cam)
    print(f"\ncamera IMU vs AHRS: lag {est.lag_s * 1000:.1f} ms (injected 40), r = {est.correlation:.3f}")
    assert est.valid
    assert abs(est.lag_s - LAG) < 0.005


def test_gnss_heading_rate_lag_found_within_5ms():
    rng = np.random.default_rng(2)
    t_ahrs = np.arange(0, 60, 0.01)
    ahrs = yaw_rate_truth(t_ahrs) + rng.normal(0, math.radians(0.1), len(t_ahrs))
    t_gnss = np.arange(0, 60, 0.1)  # 10 Hz dual-antenna heading, 0.1° noise, 40 ms late
    yaw = yaw_truth(t_gnss - LAG) + rng.normal(0, math.radians(0.1), len(t_gnss))
    tr, rate = heading_rate((t_gnss * 1e9).astype(np.int64), yaw)
    est = estimate_lag((t_ahrs * 1e9).astype(np.int64), ahrs, tr.astype(np.int64), rate)
    print(f"\nGNSS heading rate vs AHRS: lag {est.lag_s * 1000:.1f} ms (injected 40), "
          f"r = {est.correlation:.3f}")
    assert est.valid and abs(est.lag_s - LAG) < 0.005


def test_odometry_leads_negative_lag_and_no_motion_is_reported():
    rng = np.random.default_rng(3)
    t = np.arange(0, 30, 0.02)
    a = yaw_rate_truth(t)
    b = yaw_rate_truth(t + 0.025) + rng.normal(0, 0.01, len(t))  # b is 25 ms early
    est = estimate_lag((t * 1e9).astype(np.int64), a, (t * 1e9).astype(np.int64), b)
    assert est.lag_s == pytest.approx(-0.025, abs=0.003)
    still = estimate_lag((t * 1e9).astype(np.int64), np.zeros(len(t)),
                         (t * 1e9).astype(np.int64), rng.normal(0, 1e-4, len(t)))
    assert not still.valid and still.reason == "not enough motion"


def test_heading_rate_unwraps_across_pi():
    t = (np.arange(0, 2, 0.1) * 1e9).astype(np.int64)
    yaw = np.angle(np.exp(1j * (math.pi - 0.5 + 0.5 * np.arange(20) * 0.1)))  # crosses ±π
    _, rate = heading_rate(t, yaw)
    assert rate == pytest.approx(0.5)
