"""Xsens MTi device side: the config/measurement state machine, the output configuration it
was sent (data identifiers, precision, frame, rates), a 10 kHz SampleTimeFine clock, and
MTData2 packets built from a ``SampleSource`` of ImuSamples (ENU, rad/s, m/s²).

Boots measuring with PacketCounter + SampleTimeFine + Quaternion at 100 Hz (a stored
configuration). In config mode it answers ReqDID, ReqProductCode, ReqFWRev and
SetOutputConfiguration (echoing the configuration it applied, rates clipped to the device
maximum); SetOutputConfiguration while measuring is refused with Error 0x04, as the MTi does.
Packets are clocked at the highest configured rate; slower items ride in every k-th packet.
"""

from __future__ import annotations

import struct

from agrihil.config import Device, validate_options
from agrihil.drivers.sources import SampleSource
from agrihil.drivers.stream import StreamEmulator
from agrihil.drivers.xsens import xbus
from agrihil.drivers.xsens.driver import XsensOptions
from agrihil.drivers.xsens.xbus import MID, XDI
from agrihil.messages import ImuSample

DEFAULT_CONFIG = [(XDI.PACKET_COUNTER, 0xFFFF), (XDI.SAMPLE_TIME_FINE, 0xFFFF), (XDI.QUATERNION, 100)]


class XsensEmulator(StreamEmulator):
    def __init__(self, name: str, device: Device, source: SampleSource | None) -> None:
        options = validate_options(XsensOptions, name, device.options)
        super().__init__(name, device, source, options.faults)
        self.options = options
        self.decoder = xbus.XbusDecoder()
        self.config: list[tuple[int, int]] = list(DEFAULT_CONFIG)
        self.measuring = True
        self.counter = 0
        self._tick = 0
        self._timer = None
        self._boot_ns = 0
        self._t0 = 0
        self._last: ImuSample | None = None
        self.received: list[int] = []

    def on_device_start(self) -> None:
        self._boot_ns = self.now_ns()
        self._restart_timer()

    def on_replug(self) -> None:
        self.config = list(DEFAULT_CONFIG)
        self.measuring = True
        self._boot_ns = self.now_ns()
        self._restart_timer()

    def sample_time_fine(self, t_ns: int | None = None) -> int:
        t = self.now_ns() if t_ns is None else t_ns
        return ((t - self._boot_ns) // 100_000) & 0xFFFFFFFF

    # -- rates -----------------------------------------------------------------------
    def _rates(self) -> list[int]:
        return [r for _, r in self.config if 0 < r < 0xFFFF]

    def base_rate(self) -> int:
        rates = self._rates()
        return min(max(rates), self.options.max_rate_hz) if rates else 0

    def _restart_timer(self) -> None:
        if self._timer is not None:
            self._timer.cancel()
            self._timer = None
        base = self.base_rate()
        if base and self.measuring:
            self._tick = 0
            self._t0 = self.now_ns()
            self._timer = self.every(1.0 / base, self._emit)

    # -- commands --------------------------------------------------------------------
    def on_command_bytes(self, data: bytes, recv_ns: int) -> None:
        for f in self.decoder.feed(data):
            self.received.append(f.mid)
            self._command(f)

    def _reply(self, mid: int, payload: bytes = b"") -> None:
        self.send(xbus.encode_frame(mid, payload))

    def _command(self, f: xbus.Frame) -> None:
        o = self.options
        if f.mid == MID.GOTO_CONFIG:
            self.measuring = False
            self._restart_timer()
            self._reply(MID.GOTO_CONFIG_ACK)
        elif f.mid == MID.GOTO_MEASUREMENT:
            self.measuring = True
            self._restart_timer()
            self._reply(MID.GOTO_MEASUREMENT_ACK)
        elif f.mid == MID.REQ_DID:
            self._reply(MID.DEVICE_ID, struct.pack(">I", o.device_id))
        elif f.mid == MID.REQ_PRODUCT_CODE:
            self._reply(MID.PRODUCT_CODE, o.product_code.encode().ljust(20, b" "))
        elif f.mid == MID.REQ_FW_REV:
            self._reply(MID.FIRMWARE_REV, bytes(o.firmware) + struct.pack(">II", 37, 70964))
        elif f.mid == MID.SET_OUTPUT_CONFIGURATION:
            if self.measuring:
                self._reply(MID.ERROR, b"\x04")
                return
            cfg = xbus.decode_output_configuration(f.payload)
            applied = [(x, r if r in (0, 0xFFFF) else min(r, o.max_rate_hz)) for x, r in cfg]
            self.config = applied or list(DEFAULT_CONFIG)
            self._reply(MID.OUTPUT_CONFIGURATION, xbus.encode_output_configuration(applied))
        elif f.mid == MID.RESET:
            self._reply(MID.RESET_ACK)
            self.on_replug()
        elif f.mid == MID.WAKEUP_ACK:
            pass
        else:
            self._reply(MID.ERROR, b"\x04")

    # -- measuring -------------------------------------------------------------------
    def _emit(self) -> None:
        ticks = self.due_periods(self._t0, 1.0 / self.base_rate(), self._tick)
        self.counter = (self.counter + ticks.start - self._tick - 1) & 0xFFFF  # lost: a gap
        for k in ticks:
            self._tick = k
            self._emit_tick(k - 1)

    def _emit_tick(self, tick: int) -> None:
        # the device's own oscillator: the ideal sample instant, not when a live timer fired
        base = self.base_rate()
        t = self._t0 + round((tick + 1) * 1e9 / base)
        s = self.sample(t)
        if isinstance(s, ImuSample):
            self._last = s
        due = []
        for xdi, rate in self.config:
            if rate in (0, 0xFFFF) or rate >= base or tick % max(1, round(base / rate)) == 0:
                due.append((xdi, rate))
        if not any(0 < r < 0xFFFF for _, r in due):
            return
        items = xbus.imu_items(self._last, due, packet_counter=self.counter,
                               sample_time_fine=self.sample_time_fine(t), status_word=0x3)
        self.counter = (self.counter + 1) & 0xFFFF
        self.send(xbus.encode_mtdata2(items))
