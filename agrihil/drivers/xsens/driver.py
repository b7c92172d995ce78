"""Xsens MTi host side: GoToConfig, ReqDID, ReqProductCode, ReqFWRev, SetOutputConfiguration,
GoToMeasurement, then MTData2 → ImuSample on ``/<name>/imu``.

Each configuration message waits for its acknowledgement (timeout → resend, 3 tries → start
over). MTData2 packets are decoded in any state, so a stream joined mid-way (replay, a device
already measuring) still yields samples. ``stamp_ns`` comes from the 10 kHz SampleTimeFine
counter (``device_time``) mapped onto the stack clock by the smallest observed transport delay
(``DeviceClock``); without SampleTimeFine the arrival time is used. The arrival (and the
ImuSample's ``recv_ns``) is when the packet's first byte began arriving: the read's time minus
the wire time of the bytes from the preamble to the read's end at the link's byte rate
(:func:`~agrihil.drivers.stream.byte_time_ns`), so a 103-byte packet at 115 200 Bd is not
stamped 8.9 ms late, whatever the packet size or the read chunking. Packet-counter gaps are
counted as ``dropped_packets``. No packet for 0.5 s (or 20 sample periods) → start over.
"""

from __future__ import annotations

import struct
from typing import Literal

from pydantic import Field

from agrihil.config import Device, validate_options
from agrihil.drivers.stream import DeviceClock, FaultConfig, Options, StreamDriver
from agrihil.drivers.xsens import xbus
from agrihil.drivers.xsens.xbus import MID, XDI
from agrihil.messages import DiagnosticLevel


class XsensOptions(Options):
    rate_hz: int = Field(100, ge=1, le=2000)
    precision: Literal["float32", "fp1220", "fp1632", "float64"] = "float32"
    frame: Literal["ENU", "NED", "NWU"] = "ENU"
    orientation: Literal["quaternion", "euler", "matrix", "none"] = "quaternion"
    outputs: list[Literal["acceleration", "free_acceleration", "rate_of_turn", "magnetic_field",
                          "status_word"]] = Field(
        default_factory=lambda: ["acceleration", "free_acceleration", "rate_of_turn",
                                 "magnetic_field", "status_word"])
    frame_id: str | None = None
    reply_timeout_s: float = Field(0.5, gt=0)
    # fusion: the orientation's yaw is a true heading good enough to steer by (a clean
    # magnetic field, declination applied); otherwise fusion takes yaw from GNSS only
    yaw_trusted: bool = False
    # emulator side
    device_id: int = 0x037003F8
    product_code: str = "MTi-300-2A5G4"
    firmware: tuple[int, int, int] = (1, 8, 2)
    max_rate_hz: int = 400
    faults: FaultConfig = FaultConfig()

    def output_configuration(self) -> list[tuple[int, int]]:
        fmt = xbus.PRECISIONS[self.precision]
        frame = xbus.FRAMES[self.frame]
        cfg = [(XDI.PACKET_COUNTER, 0xFFFF), (XDI.SAMPLE_TIME_FINE, 0xFFFF)]
        ori = {"quaternion": XDI.QUATERNION, "euler": XDI.EULER_ANGLES,
               "matrix": XDI.ROTATION_MATRIX}.get(self.orientation)
        if ori is not None:
            cfg.append((ori | fmt | frame, self.rate_hz))
        names = {"acceleration": XDI.ACCELERATION, "free_acceleration": XDI.FREE_ACCELERATION,
                 "rate_of_turn": XDI.RATE_OF_TURN, "magnetic_field": XDI.MAGNETIC_FIELD,
                 "status_word": XDI.STATUS_WORD}
        for name in self.outputs:
            xdi = names[name]
            if name == "free_acceleration":
                xdi |= frame
            cfg.append((xdi | (fmt if name != "status_word" else 0), self.rate_hz))
        return cfg


class XsensDriver(StreamDriver):
    """Host side of an Xsens MTi (MTi-300 of seed 001's rig)."""

    def __init__(self, name: str, device: Device) -> None:
        super().__init__(name, device)
        self.options = validate_options(XsensOptions, name, device.options)
        self.frame_id = self.options.frame_id or name
        self.decoder = xbus.XbusDecoder()
        self.clock = DeviceClock(100_000, 1 << 32, window=2000)
        self.info: dict[str, object] = {}
        self.state = "idle"
        self._queue: list[tuple[int, bytes, int]] = []
        self._tries = 0
        self._timeout = None
        self._last_counter: int | None = None
        self._last_packet_ns = 0
        self.samples = 0

    stream_kind = "MTData2"

    @property
    def topic(self) -> str:
        return f"/{self.name}/imu"

    def expected_hz(self) -> float | None:
        return float(self.options.rate_hz)

    def on_start(self) -> None:
        super().on_start()
        self.every(max(0.5, 20.0 / self.options.rate_hz), self._watchdog)

    def on_link_open(self) -> None:
        self.start_sequence()

    def start_sequence(self) -> None:
        cfg = xbus.encode_output_configuration(self.options.output_configuration())
        self._queue = [(MID.GOTO_CONFIG, b"", MID.GOTO_CONFIG_ACK),
                       (MID.REQ_DID, b"", MID.DEVICE_ID),
                       (MID.REQ_PRODUCT_CODE, b"", MID.PRODUCT_CODE),
                       (MID.REQ_FW_REV, b"", MID.FIRMWARE_REV),
                       (MID.SET_OUTPUT_CONFIGURATION, cfg, MID.OUTPUT_CONFIGURATION),
                       (MID.GOTO_MEASUREMENT, b"", MID.GOTO_MEASUREMENT_ACK)]
        self.state = "configuring"
        self._tries = 0
        self._last_packet_ns = self.now_ns()
        self._send_next()

    def _send_next(self) -> None:
        if self._timeout is not None:
            self._timeout.cancel()
            self._timeout = None
        if not self._queue:
            self.state = "measuring"
            self.report(DiagnosticLevel.OK, "measuring", product=self.info.get("product_code", ""))
            return
        mid, payload, _ = self._queue[0]
        self.write(xbus.encode_frame(mid, payload))
        self._timeout = self.after(self.options.reply_timeout_s, self._on_timeout)

    def _on_timeout(self) -> None:
        self._timeout = None
        self._tries += 1
        if self._tries >= 3:
            self.count_error("no_reply", f"Xbus MID 0x{self._queue[0][0]:02X} acknowledgement",
                             "restarting configuration")
            self.start_sequence()
            return
        mid, payload, _ = self._queue[0]
        self.write(xbus.encode_frame(mid, payload))
        self._timeout = self.after(self.options.reply_timeout_s, self._on_timeout)

    def _watchdog(self) -> None:
        if self.state != "measuring":
            return
        silent = (self.now_ns() - self._last_packet_ns) / 1e9
        if silent > max(0.5, 20.0 / self.options.rate_hz):
            self.count_error("timeout", "MTData2 stream", f"no packet for {silent:.2f} s; reconfiguring")
            self.start_sequence()

    # -- frames ----------------------------------------------------------------------
    def on_bytes(self, data: bytes, recv_ns: int) -> None:
        before = dict(self.decoder.counts)
        frames = self.decoder.feed(data)
        for k in ("bad_checksum", "truncated"):
            n = self.decoder.counts[k] - before[k]
            if n:
                self.errors[k] += n - 1
                self.count_error(k, "Xbus frame", f"{self.decoder.counts['skipped_bytes']} bytes skipped so far")
        for f in frames:
            # the frame began arriving its bytes' wire time before this read (a 103-byte
            # MTData2 packet: 8.9 ms at 115 200 Bd); the MTi sends a sample once it is
            # measured, so the first byte is the arrival that bounds the device clock's offset
            self._on_frame(f, self.first_byte_ns(recv_ns, f.pending))

    def _on_frame(self, f: xbus.Frame, recv_ns: int) -> None:
        if f.mid == MID.MTDATA2:
            self._on_mtdata2(f.payload, recv_ns)
            return
        if f.mid == MID.ERROR:
            self.count_error("device_error", "Xbus Error message",
                             f"code {f.payload[0] if f.payload else -1}")
        elif f.mid == MID.WAKEUP:
            self.write(xbus.encode_frame(MID.WAKEUP_ACK))
        if f.mid == MID.DEVICE_ID and len(f.payload) >= 4:
            self.info["device_id"] = f"{struct.unpack('>I', f.payload[:4])[0]:08X}"
        elif f.mid == MID.PRODUCT_CODE:
            self.info["product_code"] = f.payload.decode("ascii", "replace").strip("\x00 ")
        elif f.mid == MID.FIRMWARE_REV and len(f.payload) >= 3:
            self.info["firmware"] = ".".join(str(b) for b in f.payload[:3])
        elif f.mid == MID.OUTPUT_CONFIGURATION:
            self.info["output_configuration"] = xbus.decode_output_configuration(f.payload)
        if self._queue and f.mid == self._queue[0][2]:
            self._queue.pop(0)
            self._tries = 0
            self._send_next()

    def _on_mtdata2(self, payload: bytes, recv_ns: int) -> None:
        d = xbus.decode_mtdata2(payload)
        if d.bad_items:
            self.count_error("bad_item", "MTData2 item", f"{d.bad_items} malformed")
        self._last_packet_ns = self.now_ns()
        counter = d.get("packet_counter")
        if counter is not None and self._last_counter is not None:
            gap = (counter - self._last_counter - 1) & 0xFFFF
            if 0 < gap < 0x8000:
                self.errors["dropped_packets"] += gap - 1
                self.count_error("dropped_packets", "MTData2 PacketCounter", f"gap of {gap}")
        self._last_counter = counter
        stf = d.get("sample_time_fine")
        stamp = recv_ns
        if stf is not None:
            stamp = self.clock.stamp(self.clock.unwrap(stf), recv_ns)
        self.samples += 1
        self.counts["imu"] += 1
        self.publish(self.topic, xbus.to_imu_sample(d, stamp_ns=stamp, recv_ns=recv_ns,
                                                    frame_id=self.frame_id))
