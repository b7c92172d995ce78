"""depthai (OAK) driver: conversions with arrays and host-made depthai objects, the component
with a fake device, and one hardware test that needs a real OAK."""

from __future__ import annotations

import datetime as dt
import time

import numpy as np
import pytest

from agrihil.config import ConfigError, Device, validate_options
from agrihil.drivers.camera.convert import depth_u16_to_m, normalise_distortion, scale_intrinsics
from agrihil.drivers.camera.depthai_camera import (DepthaiCamera, DepthaiOptions, OakDevice,
                                                   OakReading, distortion_from_dai,
                                                   imu_samples_from_packets,
                                                   intrinsics_from_calibration, parse_device_id,
                                                   rgbd_from_arrays, rgbd_from_dai, timedelta_ns)
from agrihil.messages import CameraIntrinsics, DiagnosticLevel, Pose
from agrihil.runtime import Runtime

dai = pytest.importorskip("depthai")


def _img(array, kind, t_s=0.0, dev_s=0.0, seq=0):
    f = dai.ImgFrame()
    if kind == "depth":
        f.setFrame(array)
        f.setWidth(array.shape[1])
        f.setHeight(array.shape[0])
        f.setType(dai.ImgFrame.Type.RAW16)
    else:
        f.setCvFrame(array, dai.ImgFrame.Type.BGR888i)
    f.setTimestamp(dt.timedelta(seconds=t_s))
    f.setTimestampDevice(dt.timedelta(seconds=dev_s))
    f.setSequenceNum(seq)
    return f


def test_timedelta_to_integer_ns():
    assert timedelta_ns(dt.timedelta(seconds=12, microseconds=345678)) == 12_345_678_000
    assert timedelta_ns(dt.timedelta(days=1, seconds=1)) == 86_401 * 10**9


def test_depth_mm_to_metres_nan_where_invalid():
    d = np.array([[0, 1, 1500], [20001, 65535, 200]], np.uint16)
    m = depth_u16_to_m(d, 0.001, max_depth_m=20.0, min_depth_m=0.2)
    assert m.dtype == np.float32
    np.testing.assert_array_equal(np.isnan(m), [[True, True, False], [True, True, False]])
    assert m[0, 2] == pytest.approx(1.5) and m[1, 2] == pytest.approx(0.2)


def test_distortion_models_map_to_the_stacks_names():
    k14 = [0.1, -0.05, 0.001, 0.002, 0.01] + [0.0] * 9
    assert distortion_from_dai("CameraModel.Perspective", k14)[0] == "plumb_bob"
    assert len(distortion_from_dai("CameraModel.Perspective", k14)[1]) == 5
    rat = [1.2, 0.3, 0.0, 0.0, 0.01, 1.5, 0.6, 0.05] + [0.0] * 6
    assert distortion_from_dai("Perspective", rat) == ("rational_polynomial", tuple(rat[:8]))
    prism = rat[:8] + [0.001, 0, 0, 0, 0, 0]
    assert len(distortion_from_dai("Perspective", prism)[1]) == 12
    assert distortion_from_dai("Fisheye", [0.01, 0.02, 0.0, 0.0]) == ("equidistant", (0.01, 0.02, 0.0, 0.0))
    assert distortion_from_dai("Perspective", [0.0] * 14) == ("none", ())
    with pytest.raises(ValueError):
        distortion_from_dai("Equirectangular", [0.1])
    with pytest.raises(ValueError):
        normalise_distortion("weird", [0.1])


def test_intrinsics_from_a_real_calibration_handler_at_output_size():
    cal = dai.CalibrationHandler()
    a = dai.CameraBoardSocket.CAM_A
    cal.setCameraIntrinsics(a, [[1500.0, 0, 960.0], [0, 1500.0, 540.0], [0, 0, 1]], 1920, 1080)
    cal.setDistortionCoefficients(a, [0.1, -0.05, 0.001, 0.002, 0.01] + [0.0] * 9)
    intr = intrinsics_from_calibration(cal, a, 1280, 720)
    assert (intr.width, intr.height) == (1280, 720)
    assert intr.fx == pytest.approx(1000.0, rel=1e-6) and intr.cx == pytest.approx(640.0, rel=1e-6)
    assert intr.distortion_model == "plumb_bob"
    assert intr.distortion == pytest.approx((0.1, -0.05, 0.001, 0.002, 0.01), rel=1e-6)
    # colour undistorted on the device: the same K, no distortion
    und = intrinsics_from_calibration(cal, a, 1280, 720, undistorted=True)
    assert und.distortion_model == "none" and und.fx == intr.fx
    # 640x400 is 16:10: depthai keeps the aspect ratio by scaling on height and cropping width
    small = intrinsics_from_calibration(cal, a, 640, 400)
    assert small.fy == pytest.approx(1500 * 400 / 1080, rel=1e-6)
    assert small.fx == pytest.approx(small.fy, rel=1e-6)


def test_scale_intrinsics_keeps_pixel_centres():
    i = CameraIntrinsics(1280, 720, 1000.0, 1000.0, 639.5, 359.5)
    s = scale_intrinsics(i, 640, 360)
    assert (s.fx, s.cx, s.cy) == (500.0, 319.5, 179.5)


def test_rgbd_from_host_made_depthai_frames():
    bgr = np.zeros((4, 6, 3), np.uint8)
    bgr[..., 0] = 250  # blue in BGR
    bgr[1, 2] = (1, 2, 3)
    depth = np.full((4, 6), 1234, np.uint16)
    depth[0, 0] = 0
    depth[3, 5] = 30000
    rgb_f = _img(bgr, "rgb", t_s=100.25, dev_s=7.5, seq=42)
    depth_f = _img(depth, "depth", t_s=100.25, dev_s=7.5, seq=42)
    calib = CameraIntrinsics(6, 4, 5.0, 5.0, 2.5, 1.5)
    mount = Pose(0.0, 0.0, 0.95, 0.0, 0.5236, 0.0)
    f = rgbd_from_dai("camera", rgb_f, depth_f, calib, mount, recv_ns=100_300_000_000,
                      opts=DepthaiOptions(max_depth_m=20.0))
    assert f.frame_id == "camera_optical_frame"
    assert f.stamp_ns == 100_250_000_000 and f.device_time == 7_500_000_000
    assert f.recv_ns == 100_300_000_000 and f.sequence == 42
    assert f.rgb.dtype == np.uint8 and tuple(f.rgb[0, 0]) == (0, 0, 250)  # now RGB order
    assert tuple(f.rgb[1, 2]) == (3, 2, 1)
    assert f.depth.dtype == np.float32 and f.depth[1, 1] == pytest.approx(1.234)
    assert np.isnan(f.depth[0, 0]) and np.isnan(f.depth[3, 5])
    assert f.intrinsics is calib and f.mount == mount
    # a frame carrying its own transformation (as the device's do) wins over the calibration
    tr = dai.ImgTransformation(6, 4, [[6.0, 0, 3.0], [0, 6.0, 2.0], [0, 0, 1]],
                               dai.CameraModel.Perspective, [0.0] * 14)
    rgb_f.setTransformation(tr)
    f2 = rgbd_from_dai("camera", rgb_f, depth_f, calib, mount, 0)
    assert (f2.intrinsics.fx, f2.intrinsics.cx, f2.intrinsics.distortion_model) == (6.0, 3.0, "none")


def test_rgbd_from_arrays_grey_image_becomes_rgb():
    f = rgbd_from_arrays("cam", np.full((2, 3), 9, np.uint8), np.ones((2, 3), np.uint16),
                         CameraIntrinsics(3, 2, 1, 1, 1, 1), Pose(), 1, 2)
    assert f.rgb.shape == (2, 3, 3) and np.all(f.rgb == 9)


def _imu_packet(t_s, acc, gyr, seq):
    ts = dai.Timestamp()
    ts.sec, ts.nsec = int(t_s), int(round((t_s % 1) * 1e9))
    p = dai.IMUPacket()
    a = dai.IMUReportAccelerometer()
    a.x, a.y, a.z = acc
    a.timestamp, a.tsDevice, a.sequence = ts, ts, seq
    g = dai.IMUReportGyroscope()
    g.x, g.y, g.z = gyr
    g.timestamp, g.tsDevice = ts, ts
    p.acceleroMeter, p.gyroscope = a, g
    return p


def test_imu_packets_rotated_into_the_camera_frame():
    # an IMU mounted with its x along the camera's y: R_cam_imu maps imu x → cam y
    r = np.array([[0, -1, 0], [1, 0, 0], [0, 0, 1]], float)
    pk = [_imu_packet(1.5, (9.81, 0.0, 0.0), (0.0, 0.0, 0.25), 3),
          _imu_packet(1.505, (9.80, 0.1, 0.0), (0.0, 0.0, 0.25), 4)]
    s = imu_samples_from_packets(pk, "camera_optical_frame", r, recv_ns=99)
    assert [x.stamp_ns for x in s] == [1_500_000_000, 1_505_000_000]
    assert s[0].linear_acceleration == pytest.approx((0.0, 9.81, 0.0), abs=1e-6)
    assert s[0].angular_velocity == pytest.approx((0.0, 0.0, 0.25), abs=1e-7)
    assert s[1].packet_counter == 4 and s[0].recv_ns == 99


def test_device_url_and_options():
    assert parse_device_id("depthai://") is None
    assert parse_device_id("depthai://14442C10D13EABCE00") == "14442C10D13EABCE00"
    assert parse_device_id("depthai://169.254.1.222") == "169.254.1.222"
    dev = Device(driver="depthai", url="depthai://", options={"fps": 15, "depth_preset": "ROBOTICS"})
    cam = DepthaiCamera("camera", dev)
    assert cam.opts.fps == 15 and cam.opts.depth_preset == "ROBOTICS" and cam.topic == "/camera/rgbd"
    with pytest.raises(ConfigError) as e:
        DepthaiCamera("camera", Device(driver="depthai", url="depthai://",
                                       options={"fps": 0, "depth_preset": "SHARP", "sub_pixel": True}))
    text = str(e.value)
    assert "devices.camera.options.fps" in text and "devices.camera.options.depth_preset" in text
    assert "devices.camera.options.sub_pixel" in text
    with pytest.raises(ConfigError, match="multiple of 16"):
        validate_options(DepthaiOptions, "camera", {"rgb_resolution": [1000, 562]})


class FakeOak:
    """Device stand-in: hands out host-made depthai frames stamped on the host clock."""

    opened = 0

    def __init__(self, opts, device_id, fail=False):
        self.opts, self.fail = opts, fail
        self.intrinsics = CameraIntrinsics(8, 6, 6.0, 6.0, 4.0, 3.0)
        self.r_cam_imu = None
        self.info = {"device_id": "FAKE"}
        self.n = 0

    def open(self):
        if self.fail:
            raise RuntimeError("X_LINK_DEVICE_NOT_FOUND")
        FakeOak.opened += 1

    def read(self, timeout_s):
        time.sleep(0.01)
        self.n += 1
        t = time.monotonic()
        bgr = np.full((6, 8, 3), 7, np.uint8)
        depth = np.full((6, 8), 2000, np.uint16)
        return OakReading(_img(bgr, "rgb", t, self.n * 0.033, self.n),
                          _img(depth, "depth", t, self.n * 0.033, self.n),
                          [_imu_packet(t, (0, 0, 9.8), (0, 0, 0), self.n)])

    def close(self):
        pass


def test_component_streams_from_a_fake_device_in_live_mode():
    dev = Device(driver="depthai", url="depthai://FAKE", mount={"z_m": 0.95, "pitch_deg": 30})
    cam = DepthaiCamera("camera", dev, device_factory=FakeOak)
    got = []
    with Runtime("live", strict=True) as rt:
        rt.add(cam)
        rt.bus.subscribe("/camera/rgbd", got.append)
        rt.run_for(0.4)
    assert len(got) >= 5
    f = got[-1]
    assert f.depth[0, 0] == pytest.approx(2.0) and f.mount.z == pytest.approx(0.95)
    assert len(f.imu) >= 1 and f.imu[0].linear_acceleration[2] == pytest.approx(9.8, rel=1e-6)
    # stamps are the frames' host-synchronised times: monotonic, and before they were received
    assert all(a.stamp_ns < b.stamp_ns for a, b in zip(got, got[1:]))
    assert all(x.stamp_ns <= x.recv_ns for x in got)
    assert cam.counts["frames"] == len(got) and cam.counts["bad_frames"] == 0


def test_component_reports_a_missing_device_and_keeps_running():
    dev = Device(driver="depthai", url="depthai://NOPE")
    cam = DepthaiCamera("camera", dev, device_factory=lambda o, i: FakeOak(o, i, fail=True))
    diags = []
    with Runtime("live") as rt:
        rt.add(cam)
        rt.bus.subscribe("/diagnostics", diags.append)
        rt.run_for(0.3)
    assert cam.counts["errors"] >= 1
    msg = [d.message for d in diags if d.level == DiagnosticLevel.ERROR][0]
    assert "cannot open OAK NOPE" in msg and "X_LINK_DEVICE_NOT_FOUND" in msg


def test_component_refuses_lockstep_with_one_clear_line():
    cam = DepthaiCamera("camera", Device(driver="depthai", url="depthai://"))
    diags = []
    with Runtime("lockstep") as rt:
        rt.add(cam)
        rt.bus.subscribe("/diagnostics", diags.append)
        rt.run_for(0.1)
    assert diags and diags[0].level == DiagnosticLevel.ERROR and "live mode" in diags[0].message


@pytest.mark.hardware
def test_oak_streams_aligned_rgbd_on_a_real_device():
    """Run on a machine with an OAK attached: pytest -m hardware hil_tests/test_camera_depthai.py"""
    ids = OakDevice.available()
    if not ids:
        pytest.skip("no OAK found by depthai (dai.Device.getAllAvailableDevices() is empty); "
                    "attach an OAK-D over USB3 to run this test")
    dev = Device(driver="depthai", url=f"depthai://{ids[0]}",
                 options={"rgb_resolution": [640, 400], "fps": 15})
    cam = DepthaiCamera("camera", dev)
    got = []
    with Runtime("live") as rt:
        rt.add(cam)
        rt.bus.subscribe("/camera/rgbd", got.append)
        rt.run_for(5.0)
    assert len(got) >= 30, f"only {len(got)} frames in 5 s at 15 fps; errors {cam.counts}"
    f = got[-1]
    assert f.rgb.shape == (400, 640, 3) and f.depth.shape == (400, 640)
    assert 0.1 < np.nanmean(np.isfinite(f.depth)) <= 1.0
    assert 100 < f.intrinsics.fx < 2000
    assert abs(f.recv_ns - f.stamp_ns) < 0.5e9  # host-synchronised stamps, not device uptime
    assert len(f.imu) > 0
