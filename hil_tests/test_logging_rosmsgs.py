"""Round trips of every stack message through its ROS 2 message and CDR bytes."""

from __future__ import annotations

import math

import numpy as np
import pytest

from agrihil.config import load_vehicle
from agrihil.logging import rosmsgs as R
from agrihil.messages import (
    CameraIntrinsics, CanFrame, Diagnostic, DiagnosticLevel, DriveState, FixQuality, GnssFix,
    GnssHeading, ImuSample, LaserScan, LeaderEstimate, MotorAction, MotorCommand, MotorControl,
    MotorMode, MotorState,
    Odometry, PointCloud, PoseEstimate, RawChunk, RgbdFrame, RowEstimate, RowLine, SafetyLevel,
    SafetyState, SteeringCommand, messages_equal,
)


def through_cdr(msg, **opts):
    """Encode, serialise, deserialise; returns {suffix: (type, ros message)}."""
    out = {}
    for suffix, msgtype, ros in R.encode(msg, **opts):
        out[suffix] = (msgtype, R.deserialize(R.serialize(ros, msgtype), msgtype))
    return out


def roundtrip(msg, log_ns=0):
    enc = through_cdr(msg)
    msgtype, ros = enc[""]
    extras = enc.get("_extras", (None, None))[1]
    return R.decode(msgtype, ros, log_ns, extras) if extras is not None else R.decode(
        msgtype, ros, log_ns)


EXACT = [
    RawChunk(123_456_789_012, "front_lidar", b"MD0044\n\x00\xff", from_device=False),
    CanFrame(5, 6, "can0", 0x181, b"\x01\x02\x03", is_extended_id=False, is_rx=True),
    CanFrame(5, 7, "can1", 0x1FFFFFFF, b"", is_extended_id=True, is_remote_frame=True,
             is_rx=False),
    MotorState(10, 11, "drive_controller", 2, DriveState.ENABLED, 3.25, -1.5, None, 48.1,
               ("overheat", "undervoltage")),
    MotorCommand(12, "drive_controller", 1, MotorMode.VELOCITY, -2.5),
    MotorControl(13, "left_drive", MotorAction.FAULT_RESET, 0),
    GnssHeading(20, 21, "gnss", 1.2345, None, 0.01, 0.002, 1.5, 45296.25, 1_300_000_000_000),
    PoseEstimate(30, "world", "base_link", (1.0, -2.0, 0.5), (0.0, 0.0, 0.38268343, 0.92387953),
                 tuple(float(i) for i in range(36)), (0.5, 0.0, 0.0), None, True, "ekf"),
    PoseEstimate(31, "world", "base_link", (1.0, 2.0, 3.0), (0.0, 0.0, 0.0, 1.0)),
    SafetyState(40, SafetyLevel.STOPPING, "leader lost for 1.2 s"),
    Diagnostic(50, "front_lidar", DiagnosticLevel.WARN, "checksum errors",
               (("bad_checksum_count", "3"), ("rate_hz", "9.98"))),
    SteeringCommand(60, "row_following", 0.4, 0.12, None, -0.35),
    SteeringCommand(61, "leader_following", 2.0, 0.0, 0.2, 0.5),
    Odometry(70, 1.5, -0.25, 0.5, 0.8, 0.1),
    ImuSample(80, 81, "ahrs", (0.1, 0.2, 0.3, 0.9273618495495703), (0.01, -0.02, 0.03),
              (0.1, 9.81, -0.2), (0.0, 0.01, 0.0), (0.9, 0.1, -0.4), 0x3, 65535, 123456789),
    ImuSample(82, 83, "ahrs", None, (0.01, -0.02, 0.03), None),
    GnssFix(90, 91, "gnss", 52.123456789, 5.987654321, 43.21, FixQuality.RTK_FLOAT, 17, 0.7,
            (0.01, 0.0, 0.0, 0.0, 0.01, 0.0, 0.0, 0.0, 0.04), 1.25, 0.3, 1.5, 1234, 45296.2, 99),
    GnssFix(92, 93, "gnss", -33.9, 151.2, 10.0, FixQuality.SINGLE, 8, 1.2),
]


@pytest.mark.parametrize("msg", EXACT, ids=lambda m: type(m).__name__)
def test_exact_roundtrip(msg):
    back = roundtrip(msg, log_ns=getattr(msg, "recv_ns", 0))
    if isinstance(msg, Diagnostic):
        assert back == [msg]
    elif isinstance(msg, Odometry):
        assert back.x == msg.x and back.y == msg.y
        assert back.yaw == pytest.approx(msg.yaw, abs=1e-12)
        assert (back.linear_mps, back.angular_rad_s) == (msg.linear_mps, msg.angular_rad_s)
    else:
        assert messages_equal(back, msg), (back, msg)


def test_scan_roundtrip_within_float32():
    ranges = np.array([0.02, 1.234, np.nan, 5.6], dtype=np.float32)
    s = LaserScan(1_000, 1_500, "front_lidar", math.radians(-119.885), math.radians(0.3515625),
                  1 / 10 / 1024, 0.1, 0.02, 5.6, ranges, np.array([10, 20, 30, 40], np.float32))
    b = roundtrip(s, log_ns=1_500)
    assert b.stamp_ns == 1_000 and b.recv_ns == 1_500 and b.frame_id == "front_lidar"
    np.testing.assert_array_equal(b.ranges, ranges)  # float32 both sides: exact, NaN kept
    np.testing.assert_array_equal(b.intensities, s.intensities)
    for f in ("angle_min", "angle_increment", "time_increment_s", "scan_time_s"):
        assert getattr(b, f) == R._f32(getattr(s, f))


def test_imu_without_extras_uses_rep145_marks():
    i = ImuSample(1, 2, "ahrs", None, (1.0, 2.0, 3.0), (0.0, 0.0, 9.8))
    _, imu = through_cdr(i)[""]
    assert imu.orientation_covariance[0] == -1.0
    b = R.decode("sensor_msgs/msg/Imu", imu, 2)
    assert b.orientation is None and b.angular_velocity == (1.0, 2.0, 3.0)


def test_navsatfix_alone_keeps_position_and_status():
    f = GnssFix(1, 2, "gnss", 48.1, 11.5, 500.0, FixQuality.RTK_FIXED, 20, 0.6)
    _, ros = through_cdr(f)[""]
    b = R.decode("sensor_msgs/msg/NavSatFix", ros, 2)
    assert (b.lat_deg, b.lon_deg, b.alt_m) == (48.1, 11.5, 500.0)
    assert b.quality == FixQuality.RTK_FIXED
    assert b.hdop == pytest.approx(0.6)


def _rgbd(h=6, w=8):
    rng = np.random.default_rng(1)
    rgb = rng.integers(0, 255, (h, w, 3), dtype=np.uint8)
    depth = rng.uniform(0.3, 9.0, (h, w)).astype(np.float32)
    depth[0, 0] = np.nan
    k = CameraIntrinsics(w, h, 500.0, 501.0, w / 2, h / 2, "plumb_bob", (0.1, -0.2, 0, 0, 0.01))
    return RgbdFrame(1_000, 1_100, "camera_optical", rgb, depth, k)


def test_rgbd_raw_roundtrip_exact():
    f = _rgbd()
    enc = through_cdr(f)
    assert set(enc) == {"/color", "/depth", "/camera_info"}
    b = R.rgbd_from_ros(enc["/color"][1], enc["/depth"][1], enc["/camera_info"][1], 1_100)
    np.testing.assert_array_equal(b.rgb, f.rgb)
    np.testing.assert_array_equal(b.depth, f.depth)
    assert b.intrinsics == f.intrinsics and b.stamp_ns == f.stamp_ns


def test_rgbd_png_and_16bit_depth_within_a_millimetre():
    f = _rgbd()
    enc = through_cdr(f, color_format="png", depth_encoding="16UC1")
    assert enc["/color"][0] == "sensor_msgs/msg/CompressedImage"
    b = R.rgbd_from_ros(enc["/color"][1], enc["/depth"][1], enc["/camera_info"][1], 1_100)
    np.testing.assert_array_equal(b.rgb, f.rgb)  # png is lossless
    assert np.isnan(b.depth[0, 0])
    assert np.nanmax(np.abs(b.depth - f.depth)) <= 0.0005 + 1e-6


def test_label_image_records_as_two_images_exactly():
    from agrihil.messages import LabelImage

    rng = np.random.default_rng(3)
    k = CameraIntrinsics(8, 6, 5.0, 5.0, 3.5, 2.5)
    m = LabelImage(7, 9, "cam_optical", rng.integers(0, 7, (6, 8), dtype=np.uint8),
                   rng.integers(0, 100_000, (6, 8)).astype(np.int32), k)
    out = {suffix: (t, msg) for suffix, t, msg in R.encode(m)}
    assert set(out) == {"/labels", "/instances", "/camera_info"}
    back = {s: R.deserialize(R.serialize(msg, t), t) for s, (t, msg) in out.items()}
    assert np.array_equal(R.image_array(back["/labels"]), m.labels)
    assert np.array_equal(R.image_array(back["/instances"]), m.instances)
    assert R.intrinsics_of(back["/camera_info"]) == k


def test_pointcloud_roundtrip_all_channels():
    rng = np.random.default_rng(2)
    n = 50
    c = PointCloud(10**12, "base_link", rng.normal(size=(n, 3)).astype(np.float32),
                   rng.random(n).astype(np.float32),
                   rng.integers(0, 255, (n, 3), dtype=np.uint8),
                   rng.integers(-1, 5, n).astype(np.int32),
                   10**12 + np.arange(n, dtype=np.int64) * 97_656)
    b = roundtrip(c)
    assert messages_equal(b, c)


def test_rows_and_leader_within_float32():
    r = RowEstimate(5, "lidar", (RowLine(3, (1.0, 0.35, 0.0), (1.0, 0.0, 0.0), 0.9),
                                 RowLine(-1, (1.0, -0.4, 0.0), (0.99, 0.14, 0.0), 0.5)),
                    True, 0.35, -0.05, 0.2)
    b = roundtrip(r)
    assert b.rows[0].id == 3 and b.rows[1].point == (1.0, -0.4, 0.0)
    assert b.rows[0].confidence == R._f32(0.9)
    assert b.lateral_offset_m == R._f32(0.35) and b.valid and b.source == "lidar"
    bad = roundtrip(RowEstimate(6, "camera", (), False))
    assert not bad.valid and math.isnan(bad.lateral_offset_m)
    le = LeaderEstimate(7, True, (10.5, -0.2, 1.8), 0.1, 2.5, 0.0)
    lb = roundtrip(le)
    assert lb.position == le.position and lb.speed_mps == R._f32(2.5) and lb.detected
    lost = roundtrip(LeaderEstimate(8, False))
    assert not lost.detected and math.isinf(lost.seconds_since_seen)


def test_mounts_tf_from_vehicle(configs_dir):
    v = load_vehicle(configs_dir / "strawberry_robot.yaml")
    tf = R.deserialize(R.serialize(R.mounts_tf(v), "tf2_msgs/msg/TFMessage"),
                       "tf2_msgs/msg/TFMessage")
    mounts = R.mounts_from_tf(tf)
    assert set(mounts) == set(v.devices)
    cam = mounts["camera"]
    assert cam.z == pytest.approx(0.95) and cam.pitch == pytest.approx(math.radians(30))


def test_custom_definitions_parse_in_a_fresh_typestore():
    """Any rosbags script can read them: the .msg text alone makes the types."""
    from rosbags.typesys import Stores, get_types_from_msg, get_typestore

    store = get_typestore(Stores.ROS2_HUMBLE)
    for name, text in R.AGRIHIL_MSGS.items():
        store.register(get_types_from_msg(text, name))
    assert set(R.AGRIHIL_MSGS) <= set(store.types)
    assert [f for f, _ in store.get_msgdef("agrihil_msgs/msg/RawChunk").fields] == [
        "header", "direction", "data"]


def _write_socketcan_bag(frames: list, out) -> None:
    """A bag as ros2_socketcan records it: can_msgs/msg/Frame with its definition in the file."""
    import numpy as np
    from rosbags.rosbag2 import StoragePlugin, Writer
    from rosbags.typesys import Stores, get_types_from_msg, get_typestore

    store = get_typestore(Stores.ROS2_HUMBLE)
    store.register(get_types_from_msg(R.CAN_MSGS_FRAME, "can_msgs/msg/Frame"))
    Frame, Header = store.types["can_msgs/msg/Frame"], store.types["std_msgs/msg/Header"]
    Time = store.types["builtin_interfaces/msg/Time"]
    with Writer(out, version=8, storage_plugin=StoragePlugin.MCAP) as w:
        conn = w.add_connection("/can0/raw", "can_msgs/msg/Frame", typestore=store)
        for f in frames:
            data = np.zeros(8, dtype=np.uint8)
            data[:len(f.data)] = np.frombuffer(f.data, dtype=np.uint8)
            msg = Frame(header=Header(stamp=Time(sec=f.stamp_ns // 10**9, nanosec=f.stamp_ns % 10**9),
                                      frame_id=f.channel), id=f.arbitration_id, is_rtr=False,
                        is_extended=False, is_error=False, dlc=len(f.data), data=data)
            w.write(conn, f.stamp_ns, store.serialize_cdr(msg, "can_msgs/msg/Frame"))


def test_can_msgs_frame_from_ros2_socketcan_decodes(tmp_path):
    """Foreign CAN bags (ros2_socketcan's can_msgs/Frame) read as CanFrame too."""
    from agrihil.logging import bagio

    frames = [CanFrame(1_000 * i, 1_000 * i, "can0", 0x181 + i, bytes([i, 2, 3])) for i in range(5)]
    _write_socketcan_bag(frames, tmp_path / "can")
    got = [R.decode(m.msgtype, m.msg, m.log_ns) for m in bagio.iter_messages(tmp_path / "can")]
    assert [(g.arbitration_id, g.data, g.stamp_ns) for g in got] == [
        (f.arbitration_id, f.data, f.stamp_ns) for f in frames]


def test_every_stack_message_type_has_a_ros_mapping():
    import dataclasses

    import agrihil.messages as M

    parts = {M.CameraIntrinsics, M.Pose, M.RowLine}  # carried inside other messages
    msgs = {c for c in vars(M).values() if isinstance(c, type) and dataclasses.is_dataclass(c)
            and c.__module__ == "agrihil.messages"} - parts
    assert msgs <= set(R.ENCODERS), msgs - set(R.ENCODERS)
