"""Xsens Xbus/MTData2: codec against MT Manager's decodes and real MTi-300 frames; driver
against its emulator in lockstep and over a real pseudo-terminal; faults."""

from __future__ import annotations

import json
import math
import re

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from agrihil.clock import NS_PER_S
from agrihil.config import Device
from agrihil.drivers.pairs import build_pair
from agrihil.drivers.sources import SequenceSource
from agrihil.drivers.xsens import xbus
from agrihil.drivers.xsens.xbus import MID, XDI
from agrihil.messages import ImuSample, quat_from_rpy, rpy_from_quat
from agrihil.runtime import Runtime


def _num(s):
    return [float(v) for v in s]


def test_mtmanager_decodes(realdata):
    ex = json.loads((realdata / "xsens_mti" / "mtmanager_mtdata2_examples.json").read_text())["examples"]
    assert len(ex) == 6
    for e in ex:
        frame = bytes.fromhex(e["frame_hex_reconstructed"])
        dec = xbus.XbusDecoder()
        (f,) = dec.feed(frame)
        assert f.mid == MID.MTDATA2 and f.payload == bytes.fromhex(e["payload_hex"])
        d = xbus.decode_mtdata2(f.payload)
        assert d.bad_items == 0
        m = e["mtmanager_decoded"]
        assert d.get("packet_counter") == int(re.search(r"PacketCounter, 2 bytes, (\d+)", m)[1])
        if (st_ := re.search(r"SampleTimeFine, 4 bytes, (\d+)", m)):
            assert d.get("sample_time_fine") == int(st_[1])
        q = re.search(r"Quaternion\|Float\|ENU, 16 bytes, \(q0:\s*([-0-9.eE+]+), q1:\s*([-0-9.eE+]+), q2:\s*([-0-9.eE+]+), q3:\s*([-0-9.eE+]+)\)", m)
        np.testing.assert_allclose(d.get("quaternion"), _num(q.groups()), atol=1e-8)
        for key, name in (("acc", "acceleration"), ("freeAcc", "free_acceleration"),
                          ("gyr", "rate_of_turn"), ("mag", "magnetic_field")):
            g = re.search(rf"{key}X:\s*([-0-9.eE+]+), {key}Y:\s*([-0-9.eE+]+), {key}Z:\s*([-0-9.eE+]+)\)", m)
            if g:
                np.testing.assert_allclose(d.get(name), _num(g.groups()), atol=1e-8)
        if (sw := re.search(r"StatusWord, 4 bytes, ([01]+)", m)):
            assert d.get("status_word") == int(sw[1], 2)
        imu = xbus.to_imu_sample(d, stamp_ns=0, recv_ns=0, frame_id="ahrs")
        w, x, y, z = d.get("quaternion")
        np.testing.assert_allclose(imu.orientation, np.array([x, y, z, w]) * np.sign(w), atol=1e-6)


def test_real_mti300_frames_and_number_formats(realdata):
    frames = json.loads((realdata / "xsens_mti" / "xbus_frames_from_tests.json").read_text())["frames"]
    assert len(frames) == 16
    by_test = {}
    for fr in frames:
        raw = bytes.fromhex(fr["frame_hex"])
        dec = xbus.XbusDecoder()
        (f,) = dec.feed(raw)
        assert xbus.encode_frame(f.mid, f.payload) == raw  # checksum and length rebuilt
        by_test[fr["test"]] = f
    full = xbus.decode_mtdata2(by_test["test_parse_mdata2_full"].payload)
    assert full.get("temperature") == 37.625 and full.get("baro_pressure") == 100065
    nf = xbus.decode_mtdata2(by_test["test_parse_mdata2_number_formats"].payload)
    np.testing.assert_allclose(nf.get("euler_angles"), [-0.9826155, -0.1385441, 115.7006302], atol=2e-6)
    assert nf.get("temperature") == 27.4375
    nf2 = xbus.decode_mtdata2(by_test["test_parse_mdata2_number_formats_2"].payload)
    np.testing.assert_allclose(nf2.get("magnetic_field"), [0.9619465, -0.2602215, 1.7812529], atol=2e-6)
    golden = {"float": [-0.21940619, -0.97555816, 0.01214410],
              "fp1220": [-0.23230076, -0.97257423, 0.01154137],
              "fp1632": [-0.23666316, -0.97153002, 0.01097167]}
    for kind, g in golden.items():
        d = xbus.decode_mtdata2(by_test[f"test_parse_mdata2_rotmatrix_{kind}"].payload)
        np.testing.assert_allclose(d.get("rotation_matrix")[:3], g, atol=1e-6)
        m = np.array(d.get("rotation_matrix")).reshape(3, 3)
        np.testing.assert_allclose(m @ m.T, np.eye(3), atol=2e-3)  # a real rotation
    fw = by_test["test_parse_FirmwareRev"].payload
    assert tuple(fw[:3]) == (1, 8, 2)
    oc = xbus.decode_output_configuration(by_test["test_parse_OutputConfiguration"].payload)
    assert oc == [(0x1020, 0xFFFF), (0x1060, 0xFFFF)]


@pytest.mark.parametrize("precision", ["float32", "fp1220", "fp1632", "float64"])
@pytest.mark.parametrize("frame", ["ENU", "NED", "NWU"])
@pytest.mark.parametrize("orientation", ["quaternion", "euler", "matrix"])
def test_encode_decode_roundtrip_every_format(precision, frame, orientation):
    from agrihil.drivers.xsens.driver import XsensOptions

    cfg = XsensOptions(precision=precision, frame=frame, orientation=orientation).output_configuration()
    q = quat_from_rpy(0.1, -0.2, 2.5)
    s = ImuSample(0, 0, "a", orientation=q, angular_velocity=(0.1, -0.2, 0.3),
                  linear_acceleration=(0.5, 0.1, 9.8), free_acceleration=(1.0, 2.0, 0.5),
                  magnetic_field=(0.3, 0.2, -0.4))
    (f,) = xbus.XbusDecoder().feed(xbus.encode_imu_sample(s, cfg, packet_counter=7, sample_time_fine=1234))
    d = xbus.decode_mtdata2(f.payload)
    back = xbus.to_imu_sample(d, stamp_ns=0, recv_ns=0, frame_id="a")
    tol = 2e-6 if precision != "fp1220" else 3e-6
    np.testing.assert_allclose(rpy_from_quat(back.orientation), (0.1, -0.2, 2.5), atol=tol * 10)
    np.testing.assert_allclose(back.free_acceleration, (1.0, 2.0, 0.5), atol=tol)
    np.testing.assert_allclose(back.angular_velocity, (0.1, -0.2, 0.3), atol=tol)
    assert back.packet_counter == 7 and back.device_time == 1234
    if frame != "ENU":  # the local frame really changed on the wire
        raw = d.get({"quaternion": "quaternion", "euler": "euler_angles", "matrix": "rotation_matrix"}[orientation])
        assert d.frames[{"quaternion": "quaternion", "euler": "euler_angles", "matrix": "rotation_matrix"}[orientation]] == frame
        assert raw is not None


def test_ned_yaw_is_converted_to_enu():
    # heading north in NED = yaw 0; in ENU (counter-clockwise from east) it is +90°
    items = [(XDI.EULER_ANGLES | 0x4, (0.0, 0.0, 0.0))]
    d = xbus.decode_mtdata2(xbus.encode_mtdata2(items)[4:-1])
    assert math.degrees(rpy_from_quat(xbus.orientation_enu(d))[2]) == pytest.approx(90.0)


@settings(max_examples=300, deadline=None)
@given(st.lists(st.binary(max_size=300), max_size=8))
def test_fuzz_decoder_never_raises(chunks):
    dec = xbus.XbusDecoder()
    for c in chunks:
        for f in dec.feed(c):
            d = xbus.decode_mtdata2(f.payload)
            xbus.to_imu_sample(d, stamp_ns=0, recv_ns=0, frame_id="x")
    assert len(dec._buf) <= xbus.MAX_PAYLOAD + 7 + 300


def _imu_source(n, rate, t0=0):
    out = []
    for k in range(n):
        t = t0 + int(k * NS_PER_S / rate)
        yaw = 0.01 * k
        out.append(ImuSample(t, t, "truth", orientation=quat_from_rpy(0.05, -0.02, yaw),
                             angular_velocity=(0.0, 0.0, 0.01 * rate), linear_acceleration=(0, 0, 9.81),
                             magnetic_field=(0.2, 0.4, -0.5)))
    return out


def _device(url="mem://ahrs", **opts):
    return Device(driver="xsens", url=url, options={"rate_hz": 400, **opts})


def test_lockstep_driver_configures_and_follows_source():
    rt = Runtime("lockstep")
    drv, emu = build_pair("ahrs", _device(frame="NED", precision="fp1632"),
                          SequenceSource(_imu_source(800, 400)), "mem")
    rt.add(emu)
    rt.add(drv)
    got: list[ImuSample] = []
    rt.bus.subscribe("/ahrs/imu", got.append)
    rt.run_for(1.0)
    rt.stop()
    assert emu.received[:6] == [MID.GOTO_CONFIG, MID.REQ_DID, MID.REQ_PRODUCT_CODE, MID.REQ_FW_REV,
                                MID.SET_OUTPUT_CONFIGURATION, MID.GOTO_MEASUREMENT]
    assert drv.info["device_id"] == "037003F8" and drv.info["product_code"] == "MTi-300-2A5G4"
    assert drv.state == "measuring"
    measured = [s for s in got if s.angular_velocity is not None]
    assert 390 <= len(measured) <= 401  # 400 Hz after configuration
    for s in measured[10:]:
        k = round(s.stamp_ns / (NS_PER_S / 400))
        assert abs(s.stamp_ns - k * NS_PER_S / 400) <= 100_000  # SampleTimeFine resolution
        dyaw = (rpy_from_quat(s.orientation)[2] - 0.01 * k + math.pi) % (2 * math.pi) - math.pi
        assert abs(dyaw) < 1e-6  # converted back from NED to ENU
        assert s.angular_velocity[2] == pytest.approx(4.0)
    counters = [s.packet_counter for s in measured]
    assert np.all(np.diff(counters) % 65536 == 1) and drv.errors.total() == 0


def test_faults_dropped_bytes_counted_and_resync():
    rt = Runtime("lockstep", seed=5)
    dev = _device(faults={"drop_rate": 1e-3, "corrupt_rate": 1e-3})
    drv, emu = build_pair("ahrs", dev, SequenceSource(_imu_source(2000, 400)), "mem")
    rt.add(emu)
    rt.add(drv)
    got = []
    rt.bus.subscribe("/ahrs/imu", got.append)
    rt.run_for(3.0)
    rt.stop()
    lost = drv.errors["bad_checksum"] + drv.errors["dropped_packets"]
    assert drv.errors["bad_checksum"] > 10 and drv.errors["dropped_packets"] > 10
    assert len(got) + 0.7 * lost > 1000  # most packets survive; every loss is accounted for
    assert emu.faults.dropped > 0 and emu.faults.corrupted > 0


def test_driver_over_a_real_pty():
    rt = Runtime("live")
    drv, emu = build_pair("ahrs", _device(rate_hz=200), SequenceSource(_imu_source(400, 200, rt.clock.now_ns())), "pty")
    rt.add(emu)
    rt.add(drv)
    got = []
    rt.bus.subscribe("/ahrs/imu", got.append)
    rt.run_for(0.8)
    rt.stop()
    measured = [s for s in got if s.angular_velocity is not None]
    assert len(measured) >= 80 and drv.errors["bad_checksum"] == 0
    d = np.diff([s.device_time for s in measured])
    assert np.all(d == 50)  # 200 Hz in 10 kHz ticks


def test_status_diagnostic_carries_rates_and_clock_offset():
    rt = Runtime("lockstep")
    drv, emu = build_pair("ahrs", _device(), SequenceSource(_imu_source(1200, 400)), "mem")
    rt.add(emu)
    rt.add(drv)
    diags = []
    rt.bus.subscribe("/diagnostics", diags.append)
    rt.run_for(3.0)
    rt.stop()
    status = [d for d in diags if d.name == "ahrs" and d.message == "status"]
    last = status[-1]
    assert float(last.value("imu_hz")) == pytest.approx(400, abs=1)
    assert float(last.value("clock_offset_ms")) == pytest.approx(0.0, abs=0.1)  # no wire latency
    assert last.value("link") == "open"


def test_streaming_into_a_pty_nobody_reads_never_blocks():
    """A device streams from power-on; with no reader its bytes are lost (as on a UART), the
    emulator keeps its rate, and a driver that opens later starts from fresh bytes."""
    rt = Runtime("live")
    drv, emu = build_pair("ahrs", _device(), SequenceSource(_imu_source(2000, 400, rt.clock.now_ns())), "pty")
    rt.add(emu)
    emu_cfg = [(XDI.PACKET_COUNTER, 0xFFFF), (XDI.SAMPLE_TIME_FINE, 0xFFFF), (XDI.ACCELERATION, 400),
               (XDI.RATE_OF_TURN, 400), (XDI.MAGNETIC_FIELD, 400)]
    emu.config = emu_cfg
    rt.start()
    emu._restart_timer()
    rt.run_for(1.0)
    assert emu._tick >= 300 and emu.link.endpoint.dropped > 0  # kept its rate, lost the bytes
    got = []
    rt.bus.subscribe("/ahrs/imu", got.append)
    rt.add(drv)
    rt.run_for(0.5)
    rt.stop()
    assert got and got[0].device_time > 9000  # fresh, not the queue from 0.9 s ago


class _RecordingSource:
    """Says what the MTi measures at t and remembers every instant it was asked for: the
    samples' true times."""

    def __init__(self) -> None:
        self.stamps: list[int] = []

    def sample(self, t_ns: int) -> ImuSample:
        self.stamps.append(t_ns)
        return ImuSample(t_ns, t_ns, "truth", orientation=quat_from_rpy(0.0, 0.0, 1e-9 * t_ns),
                         angular_velocity=(0.0, 0.0, 1.0), linear_acceleration=(0, 0, 9.81),
                         magnetic_field=(0.2, 0.4, -0.5))


@pytest.mark.parametrize(("rate_hz", "baud"), [(100, 115200), (400, 921600)])
def test_sample_stamped_at_its_true_time_on_a_serial_wire(rate_hz, baud):
    """The MTi sends sample k when it is measured, at its SampleTimeFine instant t_k; its
    103-byte packet takes 8.9 ms at 115 200 Bd (1.1 ms at 921 600 Bd), and the read holding it
    arrives when the last byte is in. The driver stamps the sample at t_k, not at the read (at
    100 Hz the read lies 1.06 ms before t_{k+1}: matching to the nearest true time would show
    +8.9 ms as −1.06 ms, so each stamp and read is matched to its own sample by SampleTimeFine)."""
    rt = Runtime("lockstep")
    src = _RecordingSource()
    dev = _device(url=f"serial:///dev/ttyUSB0?baudrate={baud}", rate_hz=rate_hz)
    drv, emu = build_pair("ahrs", dev, src, "mem", url=f"mem://ahrs?baudrate={baud}")
    rt.add(emu)
    rt.add(drv)
    got, reads = [], []
    rt.bus.subscribe("/ahrs/imu", got.append)
    rt.bus.subscribe("/ahrs/raw", lambda c: reads.append(c) if c.from_device else None)
    rt.run_for(1.0)
    rt.stop()
    truth = {emu.sample_time_fine(t): t for t in src.stamps}
    measured = [s for s in got if s.angular_velocity is not None]
    assert len(measured) > 0.9 * rate_hz and drv.errors.total() == 0
    err_ms = np.array([s.stamp_ns - truth[s.device_time] for s in measured]) / 1e6
    late_ms = []
    for c in reads:  # each read here is one whole packet
        (f,) = xbus.XbusDecoder().feed(c.data)
        if f.mid == MID.MTDATA2:
            assert len(c.data) == 103
            late_ms.append((c.stamp_ns - truth[xbus.decode_mtdata2(f.payload).get("sample_time_fine")]) / 1e6)
    wire_ms = 103 * 10e3 / baud
    print(f"\n{rate_hz} Hz at {baud} Bd: read arrives {np.mean(late_ms):.3f} ms after the sample; "
          f"stamp error {err_ms.mean():+.4f} ms (max |{np.abs(err_ms).max():.4f}|)")
    assert len(late_ms) == len(measured)
    assert min(late_ms) > 0.95 * wire_ms  # what stamping on the read's arrival would be off by
    assert np.abs(err_ms).max() < 0.2
    assert all(abs(s.recv_ns - s.stamp_ns) < 200_000 for s in measured)  # recv_ns: first byte


def test_decoder_says_how_far_each_frame_began_before_the_read_end():
    a = xbus.encode_frame(MID.DEVICE_ID, b"\x03\x70\x03\xf8")  # 9 bytes
    b = xbus.encode_frame(MID.GOTO_CONFIG_ACK)  # 5 bytes
    dec = xbus.XbusDecoder()
    assert dec.feed(b"\x00" + a[:4]) == []
    (fa, fb) = dec.feed(a[4:] + b + b"\xfa")  # frame a began 4 bytes before this read
    assert (fa.pending, fb.pending) == (9 + 5 + 1, 5 + 1)
