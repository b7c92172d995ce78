"""Hokuyo host side: SCIP 2.0 start-up (SCIP2.0, VV, PP, II, TM time adjust), continuous MD/ME
streaming (or GD polling), LaserScan on ``/<name>/scan`` stamped from the 24-bit device clock.

Start-up sequence, each command waiting for its reply (timeout → resend, 3 tries → start over):
``SCIP2.0`` (a URG-04LX boots in SCIP 1.1; one already in 2.0 answers ``0E``), ``QT``, ``VV``,
``PP`` (DMIN/DMAX/ARES/AMIN/AMAX/AFRT/SCAN override the model defaults), ``II``, ``TM0``,
``TM1`` × N (the round trip with the shortest duration gives the device-clock offset:
``offset = (t_send + t_recv)/2 − device_ms``), ``TM2``, then ``MD``/``ME``/``HD``/``HE``.

Time: the SCIP timestamp is the device millisecond at the start of the sweep (step 0); the
LaserScan's ``stamp_ns`` is the stack time of the first *reported* step,
``device_ms·1e6 + offset + first_step·(scan_time/ARES)``, and step i follows at
``time_increment_s``. The device sends a scan when its sweep ends, so a reply's first byte
arrives at the earliest ``scan_time`` after the timestamp; the LaserScan's ``recv_ns`` is that
first byte's arrival (the read's time minus the reply's wire time at the link's byte rate).
Without a TM exchange (a replayed stream joined mid-way) the offset is the smallest
``recv − device − scan_time`` seen (``DeviceClock``). A silent device (no scan for
5 scan periods) is restarted from ``SCIP2.0``; one whose scans arrive but are dropped for bit
errors is streaming, and is left streaming (a restart would only lose more scans: at 1e-3
errors per byte it halved the 12 % of URG-04LX scans that survive the wire).

Bit errors blank a block, not the scan: a 64-character data line that fails its checksum (or
holds a byte SCIP never sends) turns the steps it carries into "no return" (NaN), counted as
``bad_block``, and the scan is published while at most ``max_bad_block_ratio`` of its data
lines failed (``scip`` module doc). The decoder knows the scan command this driver sent, so a
flipped LF, a corrupted echo or a corrupted status line of a stream reply is repaired rather
than the scan dropped, each repair counted (``reframed``, ``repaired_echo``,
``repaired_status``); a corrupted timestamp, or more bad blocks, drops the scan.
"""

from __future__ import annotations

from typing import Literal

from pydantic import Field, model_validator

from agrihil.clock import NS_PER_MS, to_ns
from agrihil.config import Device, validate_options
from agrihil.drivers.hokuyo import scip
from agrihil.drivers.stream import DeviceClock, FaultConfig, Options, StreamDriver
from agrihil.messages import DiagnosticLevel


REPAIRS = {"reframed": "a flipped LF: lines cut where the request puts them; scan kept",
           "repaired_echo": "echo taken as the command sent; scan kept",
           "repaired_status": "status taken as the data status; scan kept"}


class HokuyoOptions(Options):
    model: str = Field("URG-04LX", description="one of " + ", ".join(scip.MODELS))
    first_step: int | None = Field(None, ge=0)
    last_step: int | None = Field(None, ge=0)
    cluster: int = Field(1, ge=1, le=99)
    interval: int = Field(0, ge=0, le=9, description="scans skipped between two sent")
    command: Literal["MD", "MS", "ME", "HD", "HE", "GD"] = "MD"
    time_sync: bool = True
    tm_samples: int = Field(5, ge=1, le=50)
    frame_id: str | None = None
    reply_timeout_s: float = Field(0.5, gt=0)
    max_bad_block_ratio: float = Field(
        scip.MAX_BAD_BLOCK_RATIO, ge=0, le=1,
        description="share of a scan's 64-character data blocks that may fail their checksum "
                    "(their steps become no-return) before the whole scan is dropped")
    # emulator side
    clock_start_ms: int = Field(0, ge=0)
    drift_ppm: float = 0.0
    faults: FaultConfig = FaultConfig()

    @model_validator(mode="after")
    def _known_model(self) -> HokuyoOptions:
        if self.model not in scip.MODELS:
            raise ValueError(f"model {self.model!r} is not one of {', '.join(scip.MODELS)}")
        p = scip.MODELS[self.model]
        first = p.amin if self.first_step is None else self.first_step
        last = p.amax if self.last_step is None else self.last_step
        if not first <= last <= p.amax:
            raise ValueError(f"steps must satisfy first_step <= last_step <= {p.amax} (AMAX of "
                             f"{self.model}); got {first}..{last}")
        return self

    def params(self) -> scip.ScannerParams:
        return scip.MODELS[self.model]

    def request(self, params: scip.ScannerParams | None = None) -> scip.ScanRequest:
        p = params or self.params()
        first = p.amin if self.first_step is None else self.first_step
        last = p.amax if self.last_step is None else self.last_step
        return scip.ScanRequest(self.command, first, last, self.cluster, self.interval, 0)


class HokuyoDriver(StreamDriver):
    """Host side of a Hokuyo scanner (URG-04LX over USB-ACM, UST-10LX over TCP)."""

    def __init__(self, name: str, device: Device) -> None:
        super().__init__(name, device)
        self.options = validate_options(HokuyoOptions, name, device.options)
        self.params = self.options.params()
        self.frame_id = self.options.frame_id or name
        self.decoder = scip.ScipDecoder(self.options.max_bad_block_ratio)
        # 50 scans (5 s at 10 Hz): the window's lag behind a drifting oscillator stays tiny
        self.clock = DeviceClock(NS_PER_MS, scip.TIMESTAMP_MODULUS, window=50)
        self.info: dict[str, dict[str, str]] = {}
        self.state = "idle"
        self._queue: list[bytes] = []
        self._pending: bytes | None = None
        self._sent_ns = 0
        self._tries = 0
        self._timeout = None
        self._tm: list[tuple[int, int]] = []  # (round trip ns, offset ns)
        self._last_scan_ns = 0
        self.scans = 0

    stream_kind = "SCIP scans"

    @property
    def topic(self) -> str:
        return f"/{self.name}/scan"

    def expected_hz(self) -> float | None:
        return 1.0 / (self.params.scan_time_s * (1 + self.options.interval))

    # -- start-up --------------------------------------------------------------------
    def on_start(self) -> None:
        super().on_start()
        period = self.params.scan_time_s
        self.every(period * 5, self._watchdog)
        if self.options.command == "GD":
            self.every(period, self._poll)

    def on_link_open(self) -> None:
        self.start_sequence()

    def start_sequence(self) -> None:
        cmds = [b"SCIP2.0", b"QT", b"VV", b"PP", b"II"]
        if self.options.time_sync:
            cmds += [b"TM0"] + [b"TM1"] * self.options.tm_samples + [b"TM2"]
        if self.options.command != "GD":
            cmds.append(self.options.request(self.params).echo())
        self._queue = cmds
        self._tm.clear()
        self._tries = 0
        self.state = "configuring"
        self._last_scan_ns = self.now_ns()
        self._send_next()

    def _send_next(self) -> None:
        if self._timeout is not None:
            self._timeout.cancel()
            self._timeout = None
        if not self._queue:
            self._pending = None
            self.state = "streaming"
            self._finish_time_sync()
            self.report(DiagnosticLevel.OK, "streaming", model=self.info.get("PP", {}).get("MODL", ""))
            return
        self._pending = self._queue[0]
        self._expect(self._pending)
        self._sent_ns = self.now_ns()
        self.write(self._pending + b"\n")
        self._timeout = self.after(self.options.reply_timeout_s, self._on_timeout)

    def _on_timeout(self) -> None:
        self._timeout = None
        self._tries += 1
        if self._tries >= 3:
            self.count_error("no_reply", f"{self._pending!r} reply", "restarting start-up")
            self._tries = 0
            self.start_sequence()
            return
        if self._pending is not None:
            self._sent_ns = self.now_ns()
            self.write(self._pending + b"\n")
            self._timeout = self.after(self.options.reply_timeout_s, self._on_timeout)

    def _finish_time_sync(self) -> None:
        if self._tm:
            rtt, offset = min(self._tm)
            self.clock.set_offset(offset)
            self.report(DiagnosticLevel.OK, "clock synchronised", offset_ms=f"{offset / 1e6:.3f}",
                        round_trip_ms=f"{rtt / 1e6:.3f}")

    def _watchdog(self) -> None:
        if self.state == "streaming" and self.options.command != "GD":
            silent_s = (self.now_ns() - self._last_scan_ns) / 1e9
            if silent_s > 4 * self.params.scan_time_s:
                self.count_error("timeout", "scan stream", f"no scan for {silent_s:.2f} s; restarting")
                self.start_sequence()

    def _poll(self) -> None:
        if self.state == "streaming":
            self._expect(self.options.request(self.params).echo())
            self.write(self.decoder.expected_echo + b"\n")

    def _expect(self, command: bytes) -> None:
        """The scan replies to come echo ``command``: the decoder may repair theirs to it."""
        if command[:2].decode("ascii", "replace") in scip.SCAN_COMMANDS:
            self.decoder.expected_echo = command

    # -- replies ---------------------------------------------------------------------
    def on_bytes(self, data: bytes, recv_ns: int) -> None:
        before = dict(self.decoder.counts)
        replies = self.decoder.feed(data)
        if self.decoder.dropped_echo[:2] == self.options.command.encode() and \
                self.state == "streaming":
            self._last_scan_ns = self.now_ns()  # a scan arrived, corrupted: the stream is alive
        self.decoder.dropped_echo = b""
        for k, v in self.decoder.counts.items():
            if v > before[k] and k != "skipped_bytes":
                self.errors[k] += v - before[k] - 1
                if k == "bad_block":
                    self.count_error(k, "SCIP scan data line", "its steps published as no return")
                elif k in REPAIRS:
                    self.count_error(k, "SCIP scan reply", REPAIRS[k])
                else:
                    self.count_error(k, "SCIP reply line",
                                     f"{self.decoder.counts['skipped_bytes']} bytes skipped so far")
        for r in replies:
            # the reply began arriving its bytes' wire time before this read (2137 bytes of an
            # MD reply: 1.8 ms on USB full speed, 186 ms on a real 115 200 Bd UART): its scan
            # ended then, whatever the size of the reply or of the reads
            self._on_reply(r, self.first_byte_ns(recv_ns, r.pending))

    def _on_reply(self, r: scip.Reply, recv_ns: int) -> None:
        pending = self._pending
        if r.command in scip.SCAN_COMMANDS and r.status in ("99", "00"):
            scan = scip.decode_scan(r)
            if scan is not None:
                self._publish(scan, recv_ns)
            elif r.command not in scip.CONTINUOUS or r.status == "99":
                self.count_error("truncated", f"{r.command} data block", "wrong number of values")
        if pending is None or not r.echo.startswith(pending[:2]):
            return
        if pending.startswith(b"TM1") and r.body and len(r.body[0]) == 4:
            # the counter shows whole ms: the true device time is half a tick later on average
            dev_ns = self.clock.unwrap(scip.decode_int(r.body[0])) + NS_PER_MS // 2
            self._tm.append((recv_ns - self._sent_ns, (self._sent_ns + recv_ns) // 2 - dev_ns))
        elif pending in (b"VV", b"PP", b"II"):
            self.info[pending.decode()] = scip.parse_info(r)
            if pending == b"PP":
                self.params = scip.ScannerParams.from_pp(self.info["PP"], self.params)
        elif r.command in scip.SCAN_COMMANDS and r.status not in ("00", "99"):
            self.count_error("refused", f"{r.command} status", f"device answered {r.status}")
        self._queue.pop(0)
        self._tries = 0
        self._send_next()

    def _publish(self, scan: scip.ScanData, recv_ns: int) -> None:
        p = self.params
        dev_ns = self.clock.unwrap(scan.timestamp_ms)
        scan_ns = to_ns(p.scan_time_s)
        start_ns = self.clock.stamp(dev_ns, recv_ns - scan_ns)
        first_ns = start_ns + to_ns(scan.request.first * p.scan_time_s / p.ares)
        msg = scip.scan_to_laserscan(scan, p, stamp_ns=first_ns, recv_ns=recv_ns,
                                     frame_id=self.frame_id, device_time=scan.timestamp_ms)
        self.scans += 1
        self.counts["scan"] += 1
        self._last_scan_ns = self.now_ns()
        self.publish(self.topic, msg)
