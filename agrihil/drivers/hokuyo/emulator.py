"""Hokuyo device side: answers SCIP 2.0 commands and streams scans at the model's rate with its
own 24-bit millisecond clock, taking what it measures from a ``SampleSource`` of LaserScans.

Device model: boots in SCIP 1.1 (URG-04LX; it then only understands ``SCIP2.0``) or 2.0 (UST,
UTM); laser off until BM/MD; TM0/TM1/TM2 time-adjust mode; MD/MS/ME/HD/HE streams with scan
skipping and a finite or endless scan count; GD/GS/GE answered after the next full sweep; QT
and RS stop everything. The sweep ending at tick ``T`` started at ``T − scan_time``; its
timestamp is the device millisecond of that start (step 0), and it asks the source for the
sample at that start. A replug returns the protocol state to boot (SCIP mode, laser off,
no stream); the millisecond clock keeps counting.
"""

from __future__ import annotations

from typing import Any

from agrihil.clock import to_ns
from agrihil.config import Device, validate_options
from agrihil.drivers.hokuyo import scip
from agrihil.drivers.hokuyo.driver import HokuyoOptions
from agrihil.drivers.sources import SampleSource
from agrihil.drivers.stream import StreamEmulator
from agrihil.messages import LaserScan


class HokuyoEmulator(StreamEmulator):
    def __init__(self, name: str, device: Device, source: SampleSource | None) -> None:
        options = validate_options(HokuyoOptions, name, device.options)
        super().__init__(name, device, source, options.faults)
        self.options = options
        self.params = options.params()
        self._cmd_buf = bytearray()
        self._boot_ns = 0
        self._last: LaserScan | None = None
        self.commands: list[bytes] = []
        self._reset_state()

    def _reset_state(self) -> None:
        self.scip2 = not self.params.model.startswith("URG-04LX")
        self.laser_on = False
        self.tm_mode = False
        self.stream: scip.ScanRequest | None = None
        self._remaining = 0
        self._skip = 0
        self._single: list[scip.ScanRequest] = []

    # -- clock -----------------------------------------------------------------------
    def device_ms(self, t_ns: int | None = None) -> int:
        t = self.now_ns() if t_ns is None else t_ns
        elapsed = (t - self._boot_ns) * (1.0 + self.options.drift_ppm * 1e-6)
        return (int(elapsed // 1_000_000) + self.options.clock_start_ms) % scip.TIMESTAMP_MODULUS

    def on_device_start(self) -> None:
        self._boot_ns = self.now_ns()
        self._sweeps = 0
        self.every(self.params.scan_time_s, self._sweep)

    def on_replug(self) -> None:
        self._reset_state()

    # -- commands --------------------------------------------------------------------
    def on_command_bytes(self, data: bytes, recv_ns: int) -> None:
        self._cmd_buf += data
        while True:
            i = min((j for j in (self._cmd_buf.find(b"\n"), self._cmd_buf.find(b"\r")) if j >= 0),
                    default=-1)
            if i < 0:
                if len(self._cmd_buf) > 256:
                    self._cmd_buf.clear()
                return
            cmd = bytes(self._cmd_buf[:i])
            del self._cmd_buf[: i + 1]
            if cmd:
                self.commands.append(cmd)
                self._command(cmd)

    def _ok(self, echo: bytes, status: str = "00") -> None:
        self.send(scip.encode_reply(echo, status))

    def _command(self, cmd: bytes) -> None:
        if cmd == b"SCIP2.0":
            if self.scip2:
                self._ok(cmd, "0E")  # already speaking 2.0, as a URG-04LX-UG01 says
            else:
                self.send(cmd + b"\n0\n\n")  # the SCIP 1.1 reply, then 2.0 from here on
            self.scip2 = True
            return
        if not self.scip2:
            return  # SCIP 1.1 firmware ignores what it does not know
        head = cmd[:2]
        p = self.params
        if cmd == b"VV":
            self.send(scip.encode_info(cmd, p.vv_fields()))
        elif cmd == b"PP":
            self.send(scip.encode_info(cmd, p.pp_fields()))
        elif cmd == b"II":
            self.send(scip.encode_info(cmd, [
                ("MODL", p.model), ("LASR", "ON" if self.laser_on else "OFF"),
                ("SCSP", "Initial(600)[rpm]" if p.scan_rpm == 600 else f"{p.scan_rpm}[rpm]"),
                ("MESM", "Measuring" if self.stream else "Idle"),
                ("SBPS", "USB only"), ("TIME", scip.encode_int(self.device_ms(), 4).decode()),
                ("STAT", "Stable 000 no error.")]))
        elif cmd == b"BM":
            self._ok(cmd, "02" if self.laser_on else "00")
            self.laser_on = True
        elif cmd in (b"QT", b"RS", b"RT"):
            self.stream = None
            self._single.clear()
            self.laser_on = False
            self.tm_mode = False
            self._ok(cmd)
        elif head == b"TM" and len(cmd) >= 3:
            self._time_adjust(cmd)
        elif head in (b"MD", b"MS", b"ME", b"HD", b"HE", b"GD", b"GS", b"GE"):
            self._scan_command(cmd)
        else:
            self._ok(cmd, "0E")

    def _time_adjust(self, cmd: bytes) -> None:
        arg = cmd[2:3]
        if arg == b"0":
            self.tm_mode = True
            self._ok(cmd)
        elif arg == b"1":
            if not self.tm_mode:
                self._ok(cmd, "01")
                return
            self.send(scip.encode_reply(cmd, "00", [scip.encode_int(self.device_ms(), 4)]))
        elif arg == b"2":
            self.tm_mode = False
            self._ok(cmd)
        else:
            self._ok(cmd, "0E")

    def _scan_command(self, cmd: bytes) -> None:
        req = scip.parse_scan_request(cmd)
        p = self.params
        if req is None:
            self._ok(cmd, "01")
            return
        if req.command in ("ME", "GE", "HE") and not p.intensity:
            self._ok(cmd, "0E")
            return
        if req.last > p.amax:
            self._ok(cmd, "04")
            return
        if req.first > req.last:
            self._ok(cmd, "05")
            return
        if self.tm_mode:
            self._ok(cmd, "0F")
            return
        self.laser_on = True
        if req.command in scip.CONTINUOUS:
            self.stream = req
            self._remaining = req.remaining
            self._skip = 0
            self._ok(cmd)
        else:
            self._single.append(req)

    # -- measuring -------------------------------------------------------------------
    def _sweep(self) -> None:
        # the motor turns at a steady rate: sweep k starts at boot + k·scan_time and is sent
        # when it ends (period k + 1), whenever a live timer happens to fire
        for k in self.due_periods(self._boot_ns, self.params.scan_time_s, self._sweeps):
            self._sweeps = k
            self._send_sweep(self._boot_ns + to_ns((k - 1) * self.params.scan_time_s))

    def _send_sweep(self, start_ns: int) -> None:
        sample: Any = self.sample(start_ns)
        if isinstance(sample, LaserScan):
            self._last = sample
        if not self.laser_on or self.frozen:
            return
        ts = self.device_ms(max(start_ns, self._boot_ns))
        for req in self._single:
            self.send(self._encode(req, ts, "00"))
        self._single.clear()
        req = self.stream
        if req is None:
            return
        if self._skip > 0:
            self._skip -= 1
            return
        self._skip = req.interval
        left = 0
        if req.remaining:
            self._remaining -= 1
            left = self._remaining
        echo_req = scip.ScanRequest(req.command, req.first, req.last, req.cluster, req.interval, left)
        self.send(self._encode(echo_req, ts, "99"))
        if req.remaining and self._remaining <= 0:
            self.stream = None

    def _encode(self, req: scip.ScanRequest, ts: int, status: str) -> bytes:
        if self._last is None:  # nothing measured yet: every step reports no return
            mm, inten = scip.laserscan_to_steps(None, self.params, req)
            return scip.encode_scan(req, status, ts, mm, inten)
        return scip.encode_laserscan(self._last, self.params, req, ts, status)
