"""Fuzz past the framing: random payloads inside valid frames (so checksums pass and the field
decoders really run), fed through the real drivers. Nothing may raise; bad input is counted."""

from __future__ import annotations

import struct

from hypothesis import given, settings
from hypothesis import strategies as st

from agrihil.config import Device
from agrihil.drivers.gnss import nmea, ubx
from agrihil.drivers.hokuyo import scip
from agrihil.drivers.pairs import build_pair
from agrihil.drivers.xsens import xbus
from agrihil.messages import RawChunk
from agrihil.runtime import Runtime


def _through_driver(device: Device, payload: bytes) -> None:
    rt = Runtime("lockstep", strict=True)  # strict: any handler exception fails the test
    drv, emu = build_pair(device.url.removeprefix("mem://"), device, None, "mem")
    rt.add(emu)
    rt.add(drv)
    rt.start()
    emu.replay_raw([RawChunk(1_000_000, "x", payload)])
    rt.run_for(0.2)
    rt.stop()


scip_lines = st.lists(st.binary(min_size=1, max_size=70).map(lambda b: bytes((x % 64) + 0x30 for x in b)),
                      max_size=40)


@settings(max_examples=150, deadline=None)
@given(st.sampled_from([b"MD0044072501000", b"GD0044072501", b"ME0000108001000", b"PP", b"TM1", b"MD00", b"GD9999000101"]),
       st.sampled_from(["00", "99", "0E"]), scip_lines)
def test_fuzz_scip_replies_through_driver(echo, status, lines):
    reply = scip.encode_reply(echo, status, lines)
    for r in scip.ScipDecoder().feed(reply):
        scip.decode_scan(r)
    _through_driver(Device(driver="hokuyo", url="mem://lidar", options={}), reply)


@settings(max_examples=150, deadline=None)
@given(st.lists(st.tuples(st.integers(0, 0xFFFF), st.binary(max_size=40)), max_size=8),
       st.binary(max_size=20))
def test_fuzz_mtdata2_items_through_driver(items, tail):
    payload = b"".join(struct.pack(">HB", x, len(d)) + d for x, d in items) + tail
    frame = xbus.encode_frame(xbus.MID.MTDATA2, payload[:2000])
    d = xbus.decode_mtdata2(payload[:2000])
    xbus.to_imu_sample(d, stamp_ns=0, recv_ns=0, frame_id="a")
    _through_driver(Device(driver="xsens", url="mem://ahrs", options={}),
                    frame + xbus.encode_frame(xbus.MID.DEVICE_ID, tail))


@settings(max_examples=150, deadline=None)
@given(st.sampled_from([(0x01, 0x07), (0x01, 0x14), (0x01, 0x3C)]), st.binary(max_size=100),
       st.lists(st.text(alphabet="0123456789.,-NSEWAVMT", max_size=60), max_size=4))
def test_fuzz_ubx_and_nmea_payloads_through_driver(cls_id, payload, bodies):
    data = ubx.ubx_frame(*cls_id, payload)
    for kind in ("GGA", "RMC", "HDT", "GST", "VTG", "THS"):
        for b in bodies:
            data += nmea.with_checksum(f"GN{kind},{b}")
    data += nmea.with_checksum("PASHR," + ",".join(bodies))
    _through_driver(Device(driver="gnss", url="mem://gnss", options={}), data)
