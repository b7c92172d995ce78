"""Recorded camera: ROS image/camera-info decoding, colour/depth pairing, playback timing."""

from __future__ import annotations

import struct

import cv2
import numpy as np
import pytest
from rosbags.typesys import Stores, get_typestore

from agrihil.clock import NS_PER_MS, NS_PER_S
from agrihil.config import Device
from agrihil.drivers.camera.recorded_camera import (RecordedCamera, RgbdAssembler,
                                                    decode_depth, decode_rgb,
                                                    frames_from_messages,
                                                    intrinsics_from_camera_info,
                                                    read_bag_frames, stamp_ns)
from agrihil.messages import CameraIntrinsics, RgbdFrame
from agrihil.runtime import Runtime

TS = get_typestore(Stores.ROS2_HUMBLE)
T = TS.types
Time, Header = T["builtin_interfaces/msg/Time"], T["std_msgs/msg/Header"]


def _hdr(t_ns, frame="camera_color_optical_frame"):
    return Header(stamp=Time(sec=t_ns // NS_PER_S, nanosec=t_ns % NS_PER_S), frame_id=frame)


def image(arr, encoding, t_ns=0, step_pad=0, bigendian=False):
    h, w = arr.shape[:2]
    rows = arr.reshape(h, -1).view(np.uint8) if arr.dtype != np.uint8 else arr.reshape(h, -1)
    if bigendian:
        rows = arr.astype(arr.dtype.newbyteorder(">")).reshape(h, -1).view(np.uint8)
    rows = np.concatenate([rows, np.zeros((h, step_pad), np.uint8)], axis=1)
    return T["sensor_msgs/msg/Image"](header=_hdr(t_ns), height=h, width=w, encoding=encoding,
                                      is_bigendian=int(bigendian), step=rows.shape[1],
                                      data=np.ascontiguousarray(rows).ravel())


def compressed(buf, fmt, t_ns=0):
    return T["sensor_msgs/msg/CompressedImage"](header=_hdr(t_ns), format=fmt,
                                                data=np.frombuffer(buf, np.uint8))


def camera_info(w=8, h=6, model="plumb_bob", d=(0.1, -0.02, 0.0, 0.0, 0.0), t_ns=0):
    K = np.array([5.0, 0, 3.5, 0, 5.5, 2.5, 0, 0, 1])
    return T["sensor_msgs/msg/CameraInfo"](
        header=_hdr(t_ns), height=h, width=w, distortion_model=model, d=np.array(d, float),
        k=K, r=np.eye(3).ravel(), p=np.zeros(12), binning_x=0, binning_y=0,
        roi=T["sensor_msgs/msg/RegionOfInterest"](x_offset=0, y_offset=0, height=0, width=0,
                                                  do_rectify=False))


RGB = np.random.default_rng(1).integers(0, 255, (6, 8, 3), dtype=np.uint8)


@pytest.mark.parametrize("enc,conv", [("rgb8", lambda a: a), ("bgr8", lambda a: a[..., ::-1]),
                                      ("rgba8", lambda a: np.dstack([a, np.full(a.shape[:2], 255, np.uint8)])),
                                      ("bgra8", lambda a: np.dstack([a[..., ::-1], np.zeros(a.shape[:2], np.uint8)]))])
def test_colour_encodings_decode_to_rgb(enc, conv):
    msg = image(np.ascontiguousarray(conv(RGB)), enc, step_pad=3)  # padded rows, as some drivers send
    np.testing.assert_array_equal(decode_rgb(msg), RGB)


def test_mono8_becomes_grey_rgb():
    g = RGB[..., 0].copy()
    out = decode_rgb(image(g, "mono8"))
    assert out.shape == (6, 8, 3) and np.all(out[..., 2] == g)


def test_depth_encodings_mm_and_metres():
    mm = np.array([[0, 1000, 2500], [65535, 300, 7]], np.uint16)
    for msg in (image(mm, "16UC1"), image(mm, "mono16"), image(mm, "16UC1", bigendian=True)):
        d = decode_depth(msg, max_depth_m=20.0)
        assert d.dtype == np.float32
        np.testing.assert_array_equal(np.isnan(d), [[True, False, False], [True, False, False]])
        assert d[0, 2] == pytest.approx(2.5) and d[1, 2] == pytest.approx(0.007)
    m = np.array([[np.nan, 1.25, np.inf], [0.0, -1.0, 3.5]], np.float32)
    d = decode_depth(image(m, "32FC1"))
    np.testing.assert_array_equal(np.isnan(d), [[True, False, True], [True, True, False]])
    assert d[1, 2] == pytest.approx(3.5)
    with pytest.raises(ValueError, match="not a depth encoding"):
        decode_depth(image(RGB, "rgb8"))


def test_compressed_jpeg_png_and_compressed_depth():
    blocks = np.zeros((32, 32, 3), np.uint8)
    blocks[:, :16] = (230, 20, 10)  # red left, blue right (RGB)
    blocks[:, 16:] = (10, 20, 230)
    ok, jpg = cv2.imencode(".jpg", blocks[..., ::-1], [cv2.IMWRITE_JPEG_QUALITY, 95])
    out = decode_rgb(compressed(jpg.tobytes(), "rgb8; jpeg compressed bgr8"))
    assert np.abs(out[4:28, 2:12].astype(int) - (230, 20, 10)).max() < 12  # lossy, but red
    assert np.abs(out[4:28, 20:30].astype(int) - (10, 20, 230)).max() < 12
    ok, png = cv2.imencode(".png", RGB[..., ::-1])
    np.testing.assert_array_equal(decode_rgb(compressed(png.tobytes(), "png")), RGB)
    mm = np.array([[0, 1500], [2000, 40000]], np.uint16)
    ok, png16 = cv2.imencode(".png", mm)
    d = decode_depth(compressed(png16.tobytes(), "16UC1; png"), max_depth_m=20)
    assert np.isnan(d[0, 0]) and d[0, 1] == pytest.approx(1.5) and np.isnan(d[1, 1])
    # image_transport compressedDepth: 12-byte header then PNG
    d2 = decode_depth(compressed(struct.pack("<iff", 0, 0.0, 0.0) + png16.tobytes(),
                                 "16UC1; compressedDepth png"))
    assert d2[1, 0] == pytest.approx(2.0)
    # 32FC1 compressedDepth stores inverse depth: v = A / d + B
    a, b = 100.0, -10.0
    depth_m = np.array([[1.0, 2.0], [4.0, 5.0]])
    inv = np.round(a / depth_m + b).astype(np.uint16)
    inv[0, 0] = 0  # invalid
    ok, pinv = cv2.imencode(".png", inv)
    d3 = decode_depth(compressed(struct.pack("<iff", 0, a, b) + pinv.tobytes(),
                                 "32FC1; compressedDepth png"))
    assert np.isnan(d3[0, 0])
    np.testing.assert_allclose(d3[1], a / (inv[1] - b), rtol=1e-6)
    with pytest.raises(ValueError, match="could not decode"):
        decode_rgb(compressed(b"\x00garbage", "jpeg"))


def test_camera_info_to_intrinsics_ros2_and_ros1_field_names():
    intr = intrinsics_from_camera_info(camera_info())
    assert (intr.width, intr.height, intr.fx, intr.fy, intr.cx, intr.cy) == (8, 6, 5.0, 5.5, 3.5, 2.5)
    assert intr.distortion_model == "plumb_bob" and intr.distortion == (0.1, -0.02, 0.0, 0.0, 0.0)
    rat = intrinsics_from_camera_info(camera_info(model="rational_polynomial",
                                                  d=(0.5, 0.1, 0, 0, 0.01, 0.9, 0.2, 0.02)))
    assert rat.distortion_model == "rational_polynomial" and len(rat.distortion) == 8
    fish = intrinsics_from_camera_info(camera_info(model="equidistant", d=(0.01, 0.002, 0, 0)))
    assert fish.distortion_model == "equidistant"
    assert intrinsics_from_camera_info(camera_info(d=(0, 0, 0, 0, 0))).distortion_model == "none"

    class Ros1Info:  # ROS 1 spells them K and D
        width, height, distortion_model = 8, 6, "plumb_bob"
        K = (5.0, 0, 3.5, 0, 5.5, 2.5, 0, 0, 1)
        D = (0.1, 0, 0, 0, 0)
    assert intrinsics_from_camera_info(Ros1Info()).fx == 5.0
    with pytest.raises(ValueError, match="calibrated"):
        intrinsics_from_camera_info(T["sensor_msgs/msg/CameraInfo"](
            header=_hdr(0), height=6, width=8, distortion_model="", d=np.zeros(0), k=np.zeros(9),
            r=np.eye(3).ravel(), p=np.zeros(12), binning_x=0, binning_y=0,
            roi=camera_info().roi))


def _stream(n=10, period_ns=33_333_333, t0=5 * NS_PER_S, depth_lag_ns=2 * NS_PER_MS, latency_ns=40 * NS_PER_MS):
    msgs = [("info", camera_info(t_ns=t0), t0)]
    for k in range(n):
        t = t0 + k * period_ns
        msgs.append(("color", image(RGB, "rgb8", t), t + latency_ns))
        mm = np.full((6, 8), 1000 + k, np.uint16)
        msgs.append(("depth", image(mm, "16UC1", t + depth_lag_ns), t + latency_ns + 1000))
    return msgs


def test_assembler_pairs_by_stamp_and_counts_what_it_drops():
    msgs = _stream(10)
    del msgs[5]  # one colour image lost
    asm = RgbdAssembler("camera", tolerance_ns=5 * NS_PER_MS)
    frames = list(frames_from_messages(msgs, asm))
    assert len(frames) == 9 and asm.dropped["unpaired_depth"] == 1
    assert frames[0].stamp_ns == 5 * NS_PER_S and frames[0].recv_ns == 5 * NS_PER_S + 40 * NS_PER_MS
    assert frames[0].frame_id == "camera_optical_frame" and frames[0].intrinsics.fx == 5.0
    assert frames[3].depth[0, 0] == pytest.approx(1.004)  # pairs stay matched after the loss
    # depth without any CameraInfo yet, and a depth image of another size, are counted
    asm2 = RgbdAssembler("camera")
    assert asm2.add("color", image(RGB, "rgb8", 0)) == [] and asm2.add("depth", image(np.ones((6, 8), np.uint16), "16UC1", 0)) == []
    assert asm2.dropped["no_camera_info"] == 1
    asm2.add("info", camera_info())
    asm2.add("color", image(RGB, "rgb8", 10))
    assert asm2.add("depth", image(np.ones((3, 4), np.uint16), "16UC1", 10)) == []
    assert asm2.dropped["bad"] == 1 and "does not match the intrinsics' 8x6" in asm2.problems[0]


def _play(frames, options=None, seconds=2.0, start_ns=0):
    dev = Device(driver="recorded_camera", url="file:///dev/null", options=options or {})
    got = []
    with Runtime("lockstep", start_ns=start_ns, strict=True) as rt:
        cam = RecordedCamera("camera", dev, source=frames)
        rt.add(cam)
        rt.bus.subscribe("/camera/rgbd", lambda f: got.append((rt.clock.now_ns(), f)))
        rt.run_for(seconds)
    return cam, got


def test_playback_keeps_recorded_timing_and_latency():
    frames = list(frames_from_messages(_stream(10), RgbdAssembler("cam", tolerance_ns=5 * NS_PER_MS)))
    # irregular gaps: drop frames 3 and 4 so one gap is three periods long
    frames = frames[:3] + frames[5:]
    cam, got = _play(frames, start_ns=1_000 * NS_PER_S)
    assert len(got) == 8 and cam.finished
    rec = np.array([f.stamp_ns for f in frames]) - frames[0].stamp_ns
    played = np.array([f.stamp_ns for _, f in got]) - 1_000 * NS_PER_S
    np.testing.assert_array_equal(played, rec)  # same offsets, to the nanosecond
    for pub, f in got:
        assert f.recv_ns == pub and f.recv_ns - f.stamp_ns == 40 * NS_PER_MS
    assert [f.device_time for _, f in got] == [f.stamp_ns for f in frames]
    assert [f.sequence for _, f in got] == list(range(8))


def test_playback_rate_and_loop():
    frames = list(frames_from_messages(_stream(4, period_ns=100 * NS_PER_MS, latency_ns=0),
                                       RgbdAssembler("cam")))
    _, got = _play(frames, {"rate": 2.0}, seconds=1.0)
    assert [f.stamp_ns for _, f in got] == [0, 50 * NS_PER_MS, 100 * NS_PER_MS, 150 * NS_PER_MS]
    cam, looped = _play(lambda: iter(frames), {"loop": True, "fps": 10}, seconds=1.0)
    assert cam.counts["loops"] >= 1 and len(looped) >= 8
    assert all(b.stamp_ns > a.stamp_ns for (_, a), (_, b) in zip(looped, looped[1:]))


def test_bad_and_out_of_order_frames_are_counted():
    intr = CameraIntrinsics(8, 6, 5, 5, 3.5, 2.5)
    ok = lambda t: RgbdFrame(t, t, "", RGB, np.ones((6, 8), np.float32), intr)
    bad = RgbdFrame(30, 30, "", RGB, np.ones((6, 8), np.float64), intr)
    cam, got = _play([ok(0), ok(10 * NS_PER_MS), bad, ok(5 * NS_PER_MS), ok(40 * NS_PER_MS)])
    assert len(got) == 3 and cam.counts["bad_frames"] == 1 and cam.counts["out_of_order"] == 1


def test_reads_a_rosbag2_mcap_written_with_rosbags(tmp_path):
    from rosbags.rosbag2 import StoragePlugin, Writer

    bag = tmp_path / "cam"
    with Writer(bag, version=9, storage_plugin=StoragePlugin.MCAP) as w:
        topics = {"color": "/camera/color/image_raw", "depth": "/camera/aligned_depth_to_color/image_raw",
                  "info": "/camera/color/camera_info"}
        types = {"color": "sensor_msgs/msg/Image", "depth": "sensor_msgs/msg/Image",
                 "info": "sensor_msgs/msg/CameraInfo"}
        conns = {r: w.add_connection(topics[r], types[r], typestore=TS) for r in topics}
        for role, msg, t in _stream(6):
            w.write(conns[role], t, TS.serialize_cdr(msg, types[role]))
    frames = list(read_bag_frames(bag, topics["color"], topics["depth"], topics["info"],
                                  RgbdAssembler("camera", tolerance_ns=5 * NS_PER_MS)))
    assert len(frames) == 6 and frames[2].depth[0, 0] == pytest.approx(1.002)
    np.testing.assert_array_equal(frames[0].rgb, RGB)
    # the same bag as a device URL, played through the component
    dev = Device(driver="recorded_camera", url=f"file://{bag}", options={"pair_tolerance_ms": 5})
    got = []
    with Runtime("lockstep") as rt:
        rt.add(RecordedCamera("camera", dev))
        rt.bus.subscribe("/camera/rgbd", got.append)
        rt.run_for(1.0)
    assert len(got) == 6 and stamp_ns(_stream(1)[1][1]) == 5 * NS_PER_S


def test_real_field_jpegs_decode_and_non_metric_depth_is_refused(realdata):
    # CRDLD v1 (Univ. of Lincoln, sugar beet): real RGB JPEGs with 8-bit relative depth JPEGs
    root = realdata / "CRDLDv1_rgbd_test_subset"
    name = sorted((root / "image").glob("*.jpg"))[0].name
    rgb = decode_rgb(compressed((root / "image" / name).read_bytes(), "jpeg"))
    ref = cv2.imread(str(root / "image" / name), cv2.IMREAD_COLOR)[..., ::-1]
    assert rgb.shape == (512, 512, 3)
    np.testing.assert_array_equal(rgb, ref)
    # its depth has no unit: the recorded camera says so instead of inventing metres
    with pytest.raises(ValueError, match="expected 16-bit mono"):
        decode_depth(compressed((root / "depth" / name).read_bytes(), "jpeg"))


def test_a_sample_source_is_polled_at_fps():
    from agrihil.drivers.sources import SequenceSource

    intr = CameraIntrinsics(8, 6, 5, 5, 3.5, 2.5)
    frames = [RgbdFrame(t, t, "", RGB, np.ones((6, 8), np.float32), intr)
              for t in (0, 100 * NS_PER_MS, 250 * NS_PER_MS)]
    cam, got = _play(SequenceSource(frames), {"fps": 20}, seconds=0.5)
    # polled every 50 ms: each frame comes out at the first poll at or after its stamp
    assert [pub for pub, _ in got] == [50 * NS_PER_MS, 100 * NS_PER_MS, 250 * NS_PER_MS]
    assert all(f.frame_id == "camera_optical_frame" for _, f in got)
