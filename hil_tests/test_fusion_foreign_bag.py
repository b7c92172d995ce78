"""Fusion on another team's bag: LaserScan 10 Hz, Imu 100 Hz (orientation with yaw),
NavSatFix 10 Hz, stamps in 2023; no raw traffic, no dual-antenna heading, no wheel odometry.

The bag is written the way such a team writes it, straight through rosbags' writer (not our
recorder). The vehicle stands for 2 s, then drives straight at 1 m/s on a true yaw of 0.5 rad.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from agrihil.config import Vehicle
from agrihil.logging import bagio, rosmsgs
from agrihil.logging.replay import replay
from agrihil.messages import rpy_from_quat
from agrihil.stack import pipeline_factory

T0 = 1_686_000_000 * 10**9  # 2023-06-05T21:20:00Z
DAY = 86_400 * 10**9
DURATION_S, STILL_S, SPEED, YAW = 12.0, 2.0, 1.0, 0.5
LAT0, LON0 = 48.0, 9.0  # near UTM 32's central meridian: the grid's convergence is ~0
M_PER_DEG_LAT = 111_200.0
STEP = 2 * math.pi / 1024  # URG-04LX


def along(t_s: float) -> float:
    return max(0.0, t_s - STILL_S) * SPEED


def write_team_bag(path: Path, gnss_time_of_day: bool = False) -> Path:
    from rosbags.rosbag2 import StoragePlugin, Writer
    from rosbags.typesys import Stores, get_typestore

    ts = get_typestore(Stores.ROS2_HUMBLE)
    T = ts.types

    def hdr(ns: int, frame: str):
        return T["std_msgs/msg/Header"](
            stamp=T["builtin_interfaces/msg/Time"](sec=ns // 10**9, nanosec=ns % 10**9),
            frame_id=frame)

    v3 = lambda x, y, z: T["geometry_msgs/msg/Vector3"](x=x, y=y, z=z)  # noqa: E731
    msgs = []
    for k in range(int(DURATION_S * 10)):
        ns = T0 + k * 100_000_000
        r = (1.5 + 0.3 * np.sin(np.arange(682) * 0.05 + k)).astype(np.float32)
        msgs.append(("/scan", "sensor_msgs/msg/LaserScan", ns, T["sensor_msgs/msg/LaserScan"](
            header=hdr(ns, "laser"), angle_min=(44 - 384) * STEP, angle_max=(725 - 384) * STEP,
            angle_increment=STEP, time_increment=0.1 / 1024, scan_time=0.1, range_min=0.02,
            range_max=5.6, ranges=r, intensities=np.zeros(0, np.float32))))
        t_s = k / 10
        d = along(t_s)
        lat = LAT0 + d * math.sin(YAW) / M_PER_DEG_LAT
        lon = LON0 + d * math.cos(YAW) / (M_PER_DEG_LAT * math.cos(math.radians(LAT0)))
        stamp = ns % DAY if gnss_time_of_day else ns  # a driver that stamps receiver time
        cov = np.diag([0.0004, 0.0004, 0.0016]).ravel()
        msgs.append(("/gps/fix", "sensor_msgs/msg/NavSatFix", ns, T["sensor_msgs/msg/NavSatFix"](
            header=hdr(stamp, "gps"), status=T["sensor_msgs/msg/NavSatStatus"](status=2, service=1),
            latitude=lat, longitude=lon, altitude=300.0, position_covariance=cov,
            position_covariance_type=3)))
    for k in range(int(DURATION_S * 100)):
        ns = T0 + k * 10_000_000
        msgs.append(("/imu/data", "sensor_msgs/msg/Imu", ns, T["sensor_msgs/msg/Imu"](
            header=hdr(ns, "imu"),
            orientation=T["geometry_msgs/msg/Quaternion"](x=0.0, y=0.0, z=math.sin(YAW / 2),
                                                          w=math.cos(YAW / 2)),
            orientation_covariance=np.zeros(9), angular_velocity=v3(0.0, 0.0, 0.0),
            angular_velocity_covariance=np.zeros(9), linear_acceleration=v3(0.0, 0.0, 9.81),
            linear_acceleration_covariance=np.zeros(9))))
    msgs.sort(key=lambda m: m[2])
    with Writer(path, version=9, storage_plugin=StoragePlugin.MCAP) as w:
        conns = {}
        for topic, typ, ns, msg in msgs:
            if topic not in conns:
                conns[topic] = w.add_connection(topic, typ, typestore=ts)
            w.write(conns[topic], ns + 3_000_000, ts.serialize_cdr(msg, typ))
    return path


def team_vehicle(yaw_trusted: bool) -> Vehicle:
    return Vehicle.model_validate({
        "name": "other-team-robot", "kind": "differential",
        "dimensions": {"length_m": 1.0, "width_m": 0.8, "track_m": 0.6, "wheel_radius_m": 0.15},
        "devices": {
            "front_lidar": {"driver": "hokuyo", "url": "serial:///dev/ttyACM0",
                            "mount": {"x_m": 0.4, "z_m": 0.5},
                            "options": {"model": "URG-04LX", "first_step": 44, "last_step": 725}},
            "ahrs": {"driver": "xsens", "url": "serial:///dev/ttyUSB0",
                     "options": {"rate_hz": 100, **({"yaw_trusted": True} if yaw_trusted else {})}},
            "gnss": {"driver": "gnss", "url": "serial:///dev/ttyUSB1", "mount": {"z_m": 1.0},
                     "options": {"protocol": "nmea", "rate_hz": 10}},
        }})


def run(tmp_path: Path, *, yaw_trusted: bool, gnss_time_of_day: bool = False):
    bag = write_team_bag(tmp_path / "team_bag", gnss_time_of_day)
    s = replay(bag, tmp_path / "out", vehicle=team_vehicle(yaw_trusted), pipeline=pipeline_factory("fusion"),
               mapping={"/scan": "front_lidar", "/imu/data": "ahrs", "/gps/fix": "gnss"})
    mcap = tmp_path / "out" / "replay.mcap"
    poses = [rosmsgs.decode(m.msgtype, m.msg, m.log_ns)
             for m in bagio.iter_messages(mcap, ["/fusion/pose"])]
    clouds = list(bagio.iter_messages(mcap, ["/fusion/lidar_cloud"]))
    return s, poses, clouds


def check_clouds_and_counts(s, poses, clouds):
    assert poses, "no /fusion/pose from the bag"
    scans_after = DURATION_S * 10 - (poses[0].stamp_ns - T0) / 1e8
    assert len(clouds) >= 0.9 * scans_after - 1, (len(clouds), scans_after)
    assert s["figures"]["decode_errors_count"] == 0, s["decode_errors"]
    assert "lidar_cloud" not in s["decode_errors"]


def yaw_error_deg(p) -> float:
    return abs(math.degrees((rpy_from_quat(p.orientation)[2] - YAW + math.pi) % (2 * math.pi)
                            - math.pi))


def position_error_m(p) -> float:
    d = along((p.stamp_ns - T0) / 1e9)
    return math.hypot(p.position[0] - d * math.cos(YAW), p.position[1] - d * math.sin(YAW))


@pytest.mark.slow
def test_team_bag_gnss_track_gives_heading_once_moving(tmp_path):
    s, poses, clouds = run(tmp_path, yaw_trusted=False)
    check_clouds_and_counts(s, poses, clouds)
    still = [p for p in poses if p.stamp_ns < T0 + STILL_S * 1e9]
    assert still and all(p.degraded for p in still)  # GNSS only: a position, yaw unknown
    assert all(p.covariance[35] > 1.0 for p in still)
    late = [p for p in poses if p.stamp_ns > T0 + (STILL_S + 3) * 1e9]
    assert late and not any(p.degraded for p in late)
    assert max(yaw_error_deg(p) for p in late) < 3.0
    assert max(position_error_m(p) for p in late) < 0.2


@pytest.mark.slow
def test_team_bag_trusted_ahrs_yaw_gives_heading_at_standstill(tmp_path):
    s, poses, clouds = run(tmp_path, yaw_trusted=True)
    check_clouds_and_counts(s, poses, clouds)
    settled = [p for p in poses if p.stamp_ns > poses[0].stamp_ns + 1e9]
    assert settled and not any(p.degraded for p in settled)
    assert max(yaw_error_deg(p) for p in settled) < 1.0
    assert max(position_error_m(p) for p in settled) < 0.2


@pytest.mark.slow
def test_team_bag_with_gnss_stamped_by_time_of_day(tmp_path):
    """The GNSS driver stamped its fixes with the receiver's time of day: moved onto the bag's
    date, the fixes line up with the scans and the IMU, and the GNSS clock is one domain."""
    s, poses, clouds = run(tmp_path, yaw_trusted=True, gnss_time_of_day=True)
    check_clouds_and_counts(s, poses, clouds)
    assert abs(poses[0].stamp_ns - T0) < 3 * 10**9
    assert max(position_error_m(p) for p in poses[len(poses) // 2:]) < 0.2
