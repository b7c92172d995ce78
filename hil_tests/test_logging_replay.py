"""Replay: foreign ROS 2 (MCAP, sqlite3) and ROS 1 bags re-encoded into the devices' wire
protocols and decoded by the unmodified drivers; raw traffic replayed byte for byte."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest

from agrihil.config import Device, Vehicle
from agrihil.errors import UserError
from agrihil.logging import bag_import, bagio, rosmsgs
from agrihil.logging.recorder import Recorder, WriterOptions
from agrihil.logging.replay import ReplaySource, replay
from agrihil.messages import FixQuality
from agrihil.runtime import Runtime

T0 = 1_700_000_000 * 10**9  # foreign bags carry epoch stamps
STEP = 2 * math.pi / 1024  # URG-04LX angular resolution
N_SCANS, N_IMU, N_FIX = 20, 200, 40


def foreign_scans() -> list[tuple[int, np.ndarray]]:
    """10 Hz scans on a URG-04LX's grid (steps 44..725), ranges in whole millimetres."""
    out = []
    for k in range(N_SCANS):
        mm = 500 + (np.arange(682) * 7 + k * 13) % 4000
        r = (mm / 1000.0).astype(np.float32)
        r[100 + k] = np.nan
        out.append((T0 + k * 100_000_000, r))
    return out


def _ros_msgs(store, header_kw):
    """(topic, type, stamp, message) for a LaserScan + Imu + NavSatFix bag."""
    t = store.types
    hdr = lambda ns, frame: t["std_msgs/msg/Header"](  # noqa: E731
        stamp=t["builtin_interfaces/msg/Time"](sec=ns // 10**9, nanosec=ns % 10**9),
        frame_id=frame, **header_kw)
    v3 = lambda x, y, z: t["geometry_msgs/msg/Vector3"](x=x, y=y, z=z)  # noqa: E731
    msgs = []
    for ns, r in foreign_scans():
        msgs.append(("/scan", "sensor_msgs/msg/LaserScan", ns, t["sensor_msgs/msg/LaserScan"](
            header=hdr(ns, "laser"), angle_min=(44 - 384) * STEP, angle_max=(725 - 384) * STEP,
            angle_increment=STEP, time_increment=0.1 / 1024, scan_time=0.1, range_min=0.02,
            range_max=5.6, ranges=r, intensities=np.zeros(0, np.float32))))
    for k in range(N_IMU):
        ns = T0 + k * 10_000_000
        yaw = 0.01 * k
        msgs.append(("/imu/data", "sensor_msgs/msg/Imu", ns, t["sensor_msgs/msg/Imu"](
            header=hdr(ns, "imu"),
            orientation=t["geometry_msgs/msg/Quaternion"](x=0.0, y=0.0, z=math.sin(yaw / 2),
                                                          w=math.cos(yaw / 2)),
            orientation_covariance=np.zeros(9), angular_velocity=v3(0.0, 0.0, 1.0),
            angular_velocity_covariance=np.zeros(9), linear_acceleration=v3(0.1, -0.2, 9.81),
            linear_acceleration_covariance=np.zeros(9))))
    for k in range(N_FIX):
        ns = T0 + k * 50_000_000
        msgs.append(("/fix", "sensor_msgs/msg/NavSatFix", ns, t["sensor_msgs/msg/NavSatFix"](
            header=hdr(ns, "gps"),
            status=t["sensor_msgs/msg/NavSatStatus"](status=2, service=1),
            latitude=35.0 + k * 1e-6, longitude=139.0 + k * 1e-6, altitude=40.0 + 0.01 * k,
            position_covariance=np.zeros(9), position_covariance_type=0)))
    return sorted(msgs, key=lambda m: m[2])


def write_ros2(path: Path, storage: str) -> Path:
    from rosbags.rosbag2 import StoragePlugin, Writer
    from rosbags.typesys import Stores, get_typestore

    store = get_typestore(Stores.ROS2_HUMBLE)
    plugin = StoragePlugin.MCAP if storage == "mcap" else StoragePlugin.SQLITE3
    with Writer(path, version=9, storage_plugin=plugin) as w:
        conns = {}
        for topic, typ, ns, msg in _ros_msgs(store, {}):
            if topic not in conns:
                conns[topic] = w.add_connection(topic, typ, typestore=store)
            w.write(conns[topic], ns + 1_000_000, store.serialize_cdr(msg, typ))
    return path


def write_ros1(path: Path) -> Path:
    from rosbags.rosbag1 import Writer
    from rosbags.typesys import Stores, get_typestore

    store = get_typestore(Stores.ROS1_NOETIC)
    with Writer(path) as w:
        conns = {}
        for topic, typ, ns, msg in _ros_msgs(store, {"seq": 0}):
            if topic not in conns:
                conns[topic] = w.add_connection(topic, typ, typestore=store)
            w.write(conns[topic], ns + 1_000_000, store.serialize_ros1(msg, typ))
    return path


def replayed(out: Path, topic: str) -> list:
    """Decoded messages of a replay, joined with their _extras sibling where there is one."""
    msgs = list(bagio.iter_messages(out / "replay.mcap", [topic, topic + "_extras"]))
    extras = {rosmsgs.stamp_of(m.msg.header): m.msg for m in msgs if m.topic != topic}
    return [rosmsgs.decode(m.msgtype, m.msg, m.log_ns, extras.get(rosmsgs.stamp_of(m.msg.header)))
            if m.msgtype in ("sensor_msgs/msg/Imu", "sensor_msgs/msg/NavSatFix")
            else rosmsgs.decode(m.msgtype, m.msg, m.log_ns) for m in msgs if m.topic == topic]


@pytest.fixture(params=["mcap", "sqlite3", "ros1"])
def foreign_bag(request, tmp_path):
    if request.param == "ros1":
        return write_ros1(tmp_path / "foreign.bag")
    return write_ros2(tmp_path / f"foreign_{request.param}", request.param)


def test_foreign_bag_scans_come_back_through_scip(foreign_bag, tmp_path):
    out = tmp_path / "out"
    summary = replay(foreign_bag, out)
    assert summary["inputs"]["mapping"]["/scan"] == "front_lidar"
    assert summary["inputs"]["modes"]["front_lidar"] == "decoded"
    scans = replayed(out, "/front_lidar/scan")
    want = foreign_scans()
    assert len(scans) == N_SCANS
    for got, (ns, r) in zip(scans, want):
        assert len(got.ranges) == 682
        assert got.angle_min == pytest.approx((44 - 384) * STEP, abs=1e-6)
        np.testing.assert_array_equal(np.isnan(got.ranges), np.isnan(r))
        ok = ~np.isnan(r)
        assert np.max(np.abs(got.ranges[ok] - r[ok])) <= 0.0005 + 1e-6  # SCIP: 1 mm
        assert abs(got.stamp_ns - ns) <= 2_000_000  # device ms clock + TM sync
    assert summary["by_method"]["front_lidar"]["samples_used_count"] == N_SCANS
    assert summary["figures"]["decode_errors_count"] == 0
    assert (out / "summary.json").exists()
    assert json.loads((out / "summary.json").read_text())["command"] == "replay"


def test_foreign_bag_imu_comes_back_through_xbus(foreign_bag, tmp_path):
    out = tmp_path / "out"
    summary = replay(foreign_bag, out)
    assert summary["inputs"]["mapping"]["/imu/data"] == "ahrs"
    imus = replayed(out, "/ahrs/imu")
    assert len(imus) == N_IMU
    assert summary["by_method"]["ahrs"]["samples_used_count"] == N_IMU
    for k, got in enumerate(imus):
        want_ns = T0 + k * 10_000_000
        assert abs(got.stamp_ns - want_ns) <= 5_000_000  # the MTi's own sampling phase
        yaw = 0.01 * k
        q = got.orientation
        sign = 1.0 if q[3] >= 0 else -1.0  # q and -q are one rotation
        np.testing.assert_allclose(np.multiply(q, sign),
                                   [0, 0, math.sin(yaw / 2), math.cos(yaw / 2)], atol=1e-6)
        np.testing.assert_allclose(got.angular_velocity, [0, 0, 1.0], atol=1e-6)  # float32
        np.testing.assert_allclose(got.linear_acceleration, [0.1, -0.2, 9.81], atol=1e-5)


def test_foreign_bag_fixes_come_back_through_nmea(foreign_bag, tmp_path):
    out = tmp_path / "out"
    summary = replay(foreign_bag, out)
    assert summary["inputs"]["mapping"]["/fix"] == "gnss"
    fixes = replayed(out, "/gnss/fix")
    assert len(fixes) == N_FIX
    for k, got in enumerate(fixes):
        assert abs(got.stamp_ns - (T0 + k * 50_000_000)) <= 25_000_000
        assert got.lat_deg == pytest.approx(35.0 + k * 1e-6, abs=2e-8)  # GGA ddmm.mmmmm...
        assert got.lon_deg == pytest.approx(139.0 + k * 1e-6, abs=2e-8)
        assert got.alt_m == pytest.approx(40.0 + 0.01 * k, abs=0.006)  # GGA: 0.01 m
        assert got.quality == FixQuality.RTK_FIXED  # NavSatStatus GBAS_FIX


def test_foreign_replay_is_deterministic_and_speed_only_paces(tmp_path):
    bag = write_ros2(tmp_path / "foreign", "mcap")
    replay(bag, tmp_path / "a")
    s = replay(bag, tmp_path / "b", speed=10.0, progress=True)
    assert (tmp_path / "a/replay.mcap").read_bytes() == (tmp_path / "b/replay.mcap").read_bytes()
    # 3.5 s of log at ×10 takes at least 0.35 s of wall time, and not much more
    assert s["figures"]["wall_time_s"] >= 0.34
    assert s["figures"]["speed_up_x"] <= 10.5


def _vehicle() -> Vehicle:
    return Vehicle(name="t", kind="differential",
                   dimensions={"length_m": 1, "width_m": 1, "track_m": 1, "wheel_radius_m": 0.1},
                   devices={"front_lidar": Device(driver="hokuyo", url="mem://front_lidar",
                                                  options={"model": "URG-04LX"}),
                            "ahrs": Device(driver="xsens", url="mem://ahrs",
                                           options={"rate_hz": 200}),
                            "gnss": Device(driver="gnss", url="mem://gnss",
                                           options={"protocol": "nmea", "rate_hz": 10})})


def record_hil_run(out: Path, seconds: float = 2.0, lidar_faults: dict | None = None,
                   heading: bool = False) -> Path:
    """A lockstep HIL run: Hokuyo emulator fed by scans → real driver → recorder."""
    from agrihil.drivers.gnss.emulator import GnssSample
    from agrihil.drivers.pairs import build_pair
    from agrihil.drivers.sources import SequenceSource
    from agrihil.messages import GnssFix, GnssHeading, ImuSample, LaserScan

    v = _vehicle()
    if lidar_faults:
        lidar = v.devices["front_lidar"]
        v = v.model_copy(update={"devices": {**v.devices, "front_lidar": lidar.model_copy(
            update={"options": {**lidar.options, "faults": lidar_faults}})}})
    srcs = {
        "front_lidar": SequenceSource([LaserScan(k * 100_000_000, 0, "src", (44 - 384) * STEP,
                                                 STEP, 0, 0.1, 0.02, 5.6, r)
                                       for k, (_, r) in enumerate(foreign_scans())]),
        "ahrs": SequenceSource([ImuSample(k * 5_000_000, 0, "src", (0.0, 0.0, 0.0, 1.0),
                                          (0.0, 0.0, 0.001 * k), (0.0, 0.0, 9.81))
                                for k in range(400)]),
        "gnss": SequenceSource([GnssFix(k * 100_000_000, 0, "src", 52.0 + 1e-6 * k, 5.0, 10.0,
                                        FixQuality.RTK_FIXED, 12, 0.7) for k in range(20)]),
    }
    if heading:  # dual antenna pointing north, the way the fixes walk
        srcs["gnss"] = SequenceSource([GnssSample(
            k * 100_000_000, GnssFix(k * 100_000_000, 0, "src", 52.0 + 1e-6 * k, 5.0, 10.0,
                                     FixQuality.RTK_FIXED, 12, 0.7),
            GnssHeading(k * 100_000_000, 0, "src", yaw_rad=math.pi / 2)) for k in range(20)])
    rt = Runtime("lockstep", seed=5)
    rt.add(Recorder(out, vehicle=v, options=WriterOptions()))
    for name, src in srcs.items():
        drv, emu = build_pair(name, v.devices[name], src, "mem")
        rt.add(emu)
        rt.add(drv)
    rt.run_for(seconds)
    rt.stop()
    return out


def test_raw_replay_reproduces_decoded_topics_exactly(tmp_path):
    rec = record_hil_run(tmp_path / "rec")
    out = tmp_path / "out"
    summary = replay(rec, out)
    assert summary["inputs"]["modes"] == {"front_lidar": "raw", "ahrs": "raw", "gnss": "raw"}
    # every replayed device has its column in the figures, raw ones too
    assert set(summary["by_method"]) == {"front_lidar", "ahrs", "gnss"}
    assert summary["by_method"]["ahrs"]["output_messages_count"] >= 600
    for topic, least in (("/front_lidar/scan", 15), ("/ahrs/imu", 300), ("/ahrs/imu_extras", 300),
                         ("/gnss/fix", 15), ("/gnss/fix_extras", 15), ("/ahrs/raw", 100),
                         ("/gnss/raw", 15)):
        orig = list(bagio.iter_messages(rec, [topic], raw=True))
        back = list(bagio.iter_messages(out / "replay.mcap", [topic], raw=True))
        assert len(orig) >= least, topic
        assert [m.msg for m in back] == [m.msg for m in orig], topic  # same CDR bytes
        assert [m.log_ns for m in back] == [m.log_ns for m in orig], topic
    # and the wire itself: the driver's raw topic matches, both directions
    o_raw = [m.msg for m in bagio.iter_messages(rec, ["/front_lidar/raw"], raw=True)]
    b_raw = [m.msg for m in bagio.iter_messages(out / "replay.mcap", ["/front_lidar/raw"],
                                                raw=True)]
    assert b_raw == o_raw


def test_reencoded_replay_of_our_recording_matches_within_codec_precision(tmp_path):
    rec = record_hil_run(tmp_path / "rec")
    s = replay(rec, tmp_path / "out", reencode=True)
    assert set(s["inputs"]["modes"].values()) == {"decoded"}

    def decoded(log, topic):
        return [rosmsgs.decode(m.msgtype, m.msg, m.log_ns) for m in bagio.iter_messages(log, [topic])]

    a, b = decoded(rec, "/ahrs/imu"), decoded(tmp_path / "out/replay.mcap", "/ahrs/imu")
    assert len(b) == len(a) >= 300
    for x, y in zip(a, b):
        np.testing.assert_allclose(y.angular_velocity, x.angular_velocity, atol=1e-6)
        assert abs(y.stamp_ns - x.stamp_ns) <= 2_500_000  # within half an MTi period (200 Hz)
    sa, sb = decoded(rec, "/front_lidar/scan"), decoded(tmp_path / "out/replay.mcap",
                                                        "/front_lidar/scan")
    assert len(sb) == len(sa) >= 15
    for x, y in zip(sa, sb):
        np.testing.assert_array_equal(y.ranges, x.ranges)  # mm in, mm out: exact
    fa, fb = decoded(rec, "/gnss/fix"), decoded(tmp_path / "out/replay.mcap", "/gnss/fix")
    assert len(fb) == len(fa) >= 15
    for x, y in zip(fa, fb):
        assert abs(y.lat_deg - x.lat_deg) < 2e-8 and abs(y.lon_deg - x.lon_deg) < 2e-8


def test_corrupted_wire_is_counted_in_info_and_replays_identically(tmp_path):
    """Bit errors on the Hokuyo's wire: the driver counts them, info reports them per device,
    and a raw replay of those very bytes gives the same scans and the same counts."""
    from agrihil.logging import integrity

    rec = record_hil_run(tmp_path / "rec", lidar_faults={"corrupt_rate": 3e-4})
    rep = integrity.inspect(rec)
    errs = rep["decode_errors"]["front_lidar"]
    assert errs and all(int(v) > 0 for v in errs.values())
    s = replay(rec, tmp_path / "out")
    assert s["decode_errors"]["front_lidar"] == errs
    orig = [m.msg for m in bagio.iter_messages(rec, ["/front_lidar/scan"], raw=True)]
    back = [m.msg for m in bagio.iter_messages(tmp_path / "out/replay.mcap",
                                               ["/front_lidar/scan"], raw=True)]
    # 3e-4 per byte hits about half of the 2137-byte scans, so roughly 10 of 20 survive
    assert back == orig and len(orig) >= 5


def test_ambiguous_topics_need_map(tmp_path):
    from rosbags.rosbag2 import StoragePlugin, Writer
    from rosbags.typesys import Stores, get_typestore

    store = get_typestore(Stores.ROS2_HUMBLE)
    msgs = [m for m in _ros_msgs(store, {}) if m[0] == "/scan"]
    with Writer(tmp_path / "two", version=9, storage_plugin=StoragePlugin.MCAP) as w:
        for topic in ("/scan_front", "/scan_rear"):
            c = w.add_connection(topic, "sensor_msgs/msg/LaserScan", typestore=store)
            for _, typ, ns, m in msgs:
                w.write(c, ns, store.serialize_cdr(m, typ))
    with pytest.raises(UserError, match="--map"):
        bag_import.plan(tmp_path / "two")
    p = bag_import.plan(tmp_path / "two", mapping={"/scan_rear": "rear_lidar"})
    # the one left is no longer ambiguous: it takes the default name
    assert p.mapping == {"/scan_rear": "rear_lidar", "/scan_front": "front_lidar"}
    assert p.feeds["rear_lidar"].device.options["model"] == "URG-04LX"
    with pytest.raises(UserError, match="no topic /nope"):
        bag_import.plan(tmp_path / "two", mapping={"/nope": "x"})


def test_replay_source_hands_each_sample_out_once():
    from agrihil.messages import SafetyLevel, SafetyState

    s = [SafetyState(t, SafetyLevel.ACTIVE) for t in (100, 200, 300, 400)]
    src = ReplaySource(s, 100)
    got = [src.sample(t) for t in (99, 101, 205, 290, 450, 500)]
    assert [g.stamp_ns if g else None for g in got] == [100, None, 200, 300, 400, None]
    src2 = ReplaySource(s, 100)
    assert src2.sample(330).stamp_ns == 300 and src2.skipped == 2


def test_foreign_rgbd_topics_come_back_through_the_camera(tmp_path):
    """colour (rgb8) + depth (16UC1 mm) + CameraInfo at 10 Hz, as a RealSense ROS driver
    records them → the replayed camera's RgbdFrames carry the same pixels."""
    from rosbags.rosbag2 import StoragePlugin, Writer

    from agrihil.messages import CameraIntrinsics

    store = rosmsgs.typestore()
    rng = np.random.default_rng(4)
    k = CameraIntrinsics(32, 24, 30.0, 30.0, 16.0, 12.0)
    frames = []
    with Writer(tmp_path / "cam", version=9, storage_plugin=StoragePlugin.MCAP) as w:
        topics = {"/camera/color/image_raw": "sensor_msgs/msg/Image",
                  "/camera/depth/image_rect_raw": "sensor_msgs/msg/Image",
                  "/camera/color/camera_info": "sensor_msgs/msg/CameraInfo"}
        conns = {t: w.add_connection(t, ty, typestore=store) for t, ty in topics.items()}
        for i in range(12):
            ns = T0 + i * 100_000_000
            rgb = rng.integers(0, 255, (24, 32, 3), dtype=np.uint8)
            mm = rng.integers(300, 9000, (24, 32)).astype(np.uint16)
            mm[0, i] = 0
            frames.append((ns, rgb, mm))
            msgs = {"/camera/color/image_raw": rosmsgs.image_msg(ns, "cam_optical", rgb, "rgb8"),
                    "/camera/depth/image_rect_raw": rosmsgs.image_msg(ns, "cam_optical", mm,
                                                                      "16UC1"),
                    "/camera/color/camera_info": rosmsgs.camera_info(ns, "cam_optical", k)}
            for t, m in msgs.items():
                w.write(conns[t], ns, rosmsgs.serialize(m, topics[t]))
    out = tmp_path / "out"
    s = replay(tmp_path / "cam", out)
    assert s["inputs"]["mapping"] == {"/camera/color/image_raw": "camera"}
    got = [m for m in bagio.iter_messages(out / "replay.mcap")
           if m.topic.startswith("/camera/rgbd")]
    color = [m for m in got if m.topic == "/camera/rgbd/color"]
    depth = [m for m in got if m.topic == "/camera/rgbd/depth"]
    info = [m for m in got if m.topic == "/camera/rgbd/camera_info"]
    assert len(color) == len(depth) == len(info) == 12
    for (ns, rgb, mm), c, d, ci in zip(frames, color, depth, info):
        f = rosmsgs.rgbd_from_ros(c.msg, d.msg, ci.msg, c.log_ns)
        np.testing.assert_array_equal(f.rgb, rgb)
        want = mm.astype(np.float32) / 1000.0
        want[mm == 0] = np.nan
        np.testing.assert_allclose(f.depth, want, atol=1e-6)
        assert f.intrinsics.fx == 30.0 and abs(f.stamp_ns - ns) <= 50_000_000
    # and the view shows them as a pinhole camera with colour and depth
    from agrihil.logging.view import view_log

    counts = view_log(out / "replay.mcap", save=tmp_path / "cam.rrd")
    assert counts["world/vehicle/camera/image/rgb"] == 12
    assert counts["world/vehicle/camera/image/depth"] == 12
    assert counts["world/vehicle/camera/image"] == 1  # the pinhole, once


def test_real_receiver_bytes_replay_to_gpsd_positions(tmp_path, realdata):
    """A recording holding a real Trimble RTK receiver's bytes (gpsd's nmea-rtk.log) as raw
    traffic: the raw replay feeds them to the GNSS driver, whose fixes match gpsd's decode."""
    from agrihil.logging.recorder import BagWriter
    from agrihil.messages import RawChunk

    log = realdata / "gpsd" / "nmea-rtk.log"
    lines = [ln for ln in log.read_bytes().splitlines(keepends=True) if ln.startswith(b"$")]
    oracle = [json.loads(x) for x in (realdata / "gpsd" / "nmea-rtk.log.chk").read_text()
              .splitlines() if x.startswith('{"class":"TPV"') and '"time"' in x]
    # one chunk per receiver epoch, at the epoch's UTC time (field 1 of GGA/RMC)
    epochs: dict[str, list[bytes]] = {}
    for ln in lines:
        epochs.setdefault(ln.split(b",")[1].decode(), []).append(ln)
    t0 = None
    vehicle = Vehicle(name="t", kind="differential",
                      dimensions={"length_m": 1, "width_m": 1, "track_m": 1, "wheel_radius_m": 0.1},
                      devices={"gnss": Device(driver="gnss", url="mem://gnss",
                                              options={"protocol": "nmea", "rate_hz": 10})})
    w = BagWriter(tmp_path / "rec", metadata={"agrihil.vehicle": vehicle.model_dump_json(),
                                              "agrihil.start_ns": "0"})
    n_chunks = 0
    for hhmmss, group in epochs.items():
        if not hhmmss:
            continue
        s = int(hhmmss[:2]) * 3600 + int(hhmmss[2:4]) * 60 + float(hhmmss[4:])
        t0 = s if t0 is None else t0
        t = 1_000_000_000 + int(round((s - t0) * 1e9))
        _, typ, m = rosmsgs.encode(RawChunk(t, "gnss", b"".join(group)))[0]
        w.write("/gnss/raw", typ, t, rosmsgs.serialize(m, typ))
        n_chunks += 1
    w.close()
    s = replay(tmp_path / "rec", tmp_path / "out")
    assert s["inputs"]["modes"] == {"gnss": "raw"}
    fixes = replayed(tmp_path / "out", "/gnss/fix")
    assert len(fixes) >= 0.9 * n_chunks
    by_utc = {round(f.utc_time_s, 2): f for f in fixes if f.utc_time_s is not None}
    matched = 0
    for o in oracle:
        hh, mm, ss = o["time"][11:-1].split(":")
        f = by_utc.get(round(int(hh) * 3600 + int(mm) * 60 + float(ss), 2))
        if f is None:
            continue
        matched += 1
        assert f.lat_deg == pytest.approx(o["lat"], abs=2e-9)
        assert f.lon_deg == pytest.approx(o["lon"], abs=2e-9)
    assert matched >= 0.9 * len(oracle)
    assert {f.quality for f in fixes} >= {FixQuality.RTK_FIXED}  # the log goes to RTK fixed


def test_replay_runs_the_fusion_pipeline_on_the_replayed_drivers(tmp_path):
    """--pipeline rows_lidar: the replayed Hokuyo/MTi/GNSS drive clock sync, pose and the
    cloud (the fusion it pulls in), and the row detector answers every cloud from fusion's
    first trusted pose on (the scans before it are skipped: the start-up lane lock)."""
    from agrihil.stack import pipeline_factory

    rec = record_hil_run(tmp_path / "rec", heading=True)
    s = replay(rec, tmp_path / "out", pipeline=pipeline_factory("rows_lidar"))
    counts = s["topics"] if "topics" in s else s["output_counts"]
    poses = [rosmsgs.decode(m.msgtype, m.msg, m.log_ns)
             for m in bagio.iter_messages(tmp_path / "out/replay.mcap", ["/fusion/pose"])]
    clouds = list(bagio.iter_messages(tmp_path / "out/replay.mcap", ["/fusion/lidar_cloud"]))
    assert len(poses) > 50 and len(clouds) > 5, counts
    # the GNSS walked north 1e-6° (0.111 m) per 0.1 s, 1.1 m/s, with no wheel odometry on
    # the bus: the pose must follow it (the first pose comes 0.1 s after the first fix)
    dy = poses[-1].position[1] - poses[0].position[1]
    span_s = (poses[-1].stamp_ns - poses[0].stamp_ns) / 1e9
    assert dy / span_s == pytest.approx(1.11, rel=0.1)
    rows = list(bagio.iter_messages(tmp_path / "out/replay.mcap", ["/rows/lidar"]))
    assert len(rows) > 5 and [m.log_ns for m in rows] == [m.log_ns for m in clouds[-len(rows):]]
    with pytest.raises(UserError, match="no such pipeline"):
        pipeline_factory("rows_lidarr")
