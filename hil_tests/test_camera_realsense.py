"""RealSense backend: conversions without pyrealsense2, the install hint, a fake device."""

from __future__ import annotations

import importlib.util
import time
from types import SimpleNamespace

import numpy as np
import pytest

from agrihil.clock import NS_PER_MS, NS_PER_S
from agrihil.config import Device
from agrihil.drivers.camera.realsense_camera import (INSTALL_HINT, RealsenseCamera, RsReading,
                                                     distortion_from_rs, intrinsics_from_rs,
                                                     parse_realsense_url, rgbd_from_rs_arrays,
                                                     rs_stamp_ns)
from agrihil.fusion.depth_cloud import backproject
from agrihil.messages import CameraIntrinsics, DiagnosticLevel, Pose
from agrihil.runtime import Runtime


def test_intrinsics_and_distortion_names():
    ri = SimpleNamespace(width=1280, height=720, fx=910.2, fy=909.8, ppx=641.3, ppy=362.1,
                         model="distortion.inverse_brown_conrady", coeffs=[0.0] * 5)
    i = intrinsics_from_rs(ri)
    assert (i.width, i.fx, i.cy, i.distortion_model) == (1280, 910.2, 362.1, "none")
    assert distortion_from_rs("brown_conrady", [0.1, 0, 0, 0, 0]) == ("plumb_bob", (0.1, 0.0, 0.0, 0.0, 0.0))
    assert distortion_from_rs("distortion.kannala_brandt4", [0.01, 0, 0, 0.001, 0])[0] == "equidistant"
    assert distortion_from_rs("inverse_brown_conrady", [0.1, 0.02, 0, 0, 0])[0] == "inverse_brown_conrady"
    with pytest.raises(ValueError):
        distortion_from_rs("ftheta", [0.1])


def test_inverse_brown_conrady_deprojects_like_librealsense():
    c = (0.12, -0.05, 0.001, -0.002, 0.01)
    intr = CameraIntrinsics(64, 48, 60.0, 61.0, 31.0, 23.5, "inverse_brown_conrady", c)
    pts, idx = backproject(np.full((48, 64), 2.0, np.float32), intr)
    # rs2_deproject_pixel_to_point for RS2_DISTORTION_INVERSE_BROWN_CONRADY, written out
    u, v = idx % 64, idx // 64
    x, y = (u - 31.0) / 60.0, (v - 23.5) / 61.0
    r2 = x * x + y * y
    f = 1 + c[0] * r2 + c[1] * r2 * r2 + c[4] * r2 * r2 * r2
    ux = x * f + 2 * c[2] * x * y + c[3] * (r2 + 2 * x * x)
    uy = y * f + 2 * c[3] * x * y + c[2] * (r2 + 2 * y * y)
    np.testing.assert_allclose(pts[:, 0], ux * 2.0, atol=1e-6)
    np.testing.assert_allclose(pts[:, 1], uy * 2.0, atol=1e-6)


def test_timestamps_move_from_system_time_to_the_monotonic_clock():
    unix_now, mono_now = 1_765_000_000 * NS_PER_S, 50_000 * NS_PER_S
    frame_ms = (unix_now - 35 * NS_PER_MS) / 1e6  # exposed 35 ms before it arrived
    t, mapped = rs_stamp_ns(frame_ms, "timestamp_domain.global_time", unix_now, mono_now)
    assert mapped and abs(t - (mono_now - 35 * NS_PER_MS)) < 1000  # ms doubles: sub-µs
    t2, mapped2 = rs_stamp_ns(123456.7, "hardware_clock", unix_now, mono_now)
    assert not mapped2 and t2 == mono_now


def test_frame_conversion_colour_orders_and_depth_scale():
    bgr = np.zeros((2, 3, 3), np.uint8)
    bgr[..., 0] = 200
    z16 = np.array([[0, 1000, 4000], [100, 65535, 2500]], np.uint16)
    intr = CameraIntrinsics(3, 2, 2, 2, 1, 0.5)
    f = rgbd_from_rs_arrays("rs", bgr, "format.bgr8", z16, 0.00025, intr, Pose(), 10, 11, 5, 7,
                            max_depth_m=10.0)
    assert tuple(f.rgb[0, 0]) == (0, 0, 200) and f.frame_id == "rs_optical_frame"
    assert f.depth[0, 1] == pytest.approx(0.25) and f.depth[0, 2] == pytest.approx(1.0)
    assert np.isnan(f.depth[0, 0]) and np.isnan(f.depth[1, 1])  # 16.4 m is beyond max_depth_m
    assert tuple(rgbd_from_rs_arrays("rs", bgr, "rgb8", z16, 0.001, intr, Pose(), 0, 0, 0, 0).rgb[0, 0]) == (200, 0, 0)
    with pytest.raises(ValueError, match="colour format"):
        rgbd_from_rs_arrays("rs", bgr, "yuyv", z16, 0.001, intr, Pose(), 0, 0, 0, 0)


def test_urls():
    assert parse_realsense_url("realsense://") == (None, None)
    assert parse_realsense_url("realsense://923322071234") == ("923322071234", None)
    assert parse_realsense_url("file:///data/field%20run.bag") == (None, "/data/field run.bag")


@pytest.mark.skipif(importlib.util.find_spec("pyrealsense2") is not None,
                    reason="pyrealsense2 is installed here, so there is no install hint to show")
def test_without_pyrealsense2_the_component_says_what_to_install():
    cam = RealsenseCamera("rs", Device(driver="realsense", url="realsense://"))
    diags = []
    with Runtime("live") as rt:
        rt.add(cam)
        rt.bus.subscribe("/diagnostics", diags.append)
        rt.run_for(0.2)
    errs = [d.message for d in diags if d.level == DiagnosticLevel.ERROR]
    assert errs == [f"cannot open RealSense: {INSTALL_HINT}"]  # once: retrying cannot help


class FakeRs:
    def __init__(self, opts, serial, bag):
        self.intrinsics = CameraIntrinsics(4, 3, 3, 3, 1.5, 1.0)
        self.depth_scale_m = 0.001
        self.n = 0

    def open(self):
        pass

    def read(self, timeout_s):
        time.sleep(0.01)
        self.n += 1
        ts = time.time_ns() / 1e6 - 20.0  # global time, 20 ms old
        return RsReading(np.zeros((3, 4, 3), np.uint8), "bgr8", np.full((3, 4), 1500, np.uint16),
                         ts, "global_time", self.n, [(ts, "gyro", (0.0, 0.0, 0.5))])

    def close(self):
        pass


def test_component_with_a_fake_device_stamps_on_the_monotonic_clock():
    cam = RealsenseCamera("rs", Device(driver="realsense", url="realsense://"), device_factory=FakeRs)
    got = []
    with Runtime("live", strict=True) as rt:
        rt.add(cam)
        rt.bus.subscribe("/rs/rgbd", got.append)
        rt.run_for(0.3)
    assert len(got) >= 5
    lag = np.array([f.recv_ns - f.stamp_ns for f in got]) / NS_PER_MS
    assert np.all((lag > 15) & (lag < 60))  # 20 ms old frames, plus thread hand-off
    assert got[0].depth[0, 0] == pytest.approx(1.5) and got[0].imu[0].angular_velocity == (0.0, 0.0, 0.5)
