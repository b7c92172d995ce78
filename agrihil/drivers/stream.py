"""What every byte-stream driver and emulator shares: link handling, error counts,
Diagnostics, device-clock mapping and fault injection.

- :class:`StreamDriver` (host side) owns a :class:`~agrihil.drivers.transport.Link` on the
  device's URL, counts bad frames by kind (``bad_checksum``, ``truncated``, ``skipped_bytes``
  ...), reports each kind once as one line naming device and field, and publishes a
  status Diagnostic each second with rates, errors, link state and the device's health
  (below).
- :class:`StreamEmulator` (device side) owns the other end, takes its data from a
  ``SampleSource`` that can be swapped at any time (``set_source``), and sends every byte
  through :class:`FaultInjector` (corruption, drops, delay/jitter, freeze, disconnect).
  ``replay_raw`` plays recorded ``RawChunk``s back byte for byte instead of encoding samples.
- :class:`DeviceClock` maps a wrapping device counter onto the stack's clock.
- :func:`byte_time_ns` / :meth:`StreamDriver.first_byte_ns`: a read's arrival time is that of
  its *last* byte; a message's bytes began arriving their transmission time earlier. Drivers
  stamp a message's ``recv_ns`` at its first byte, so that it does not depend on the message's
  size or on how the OS chunked the reads (a 250-byte NMEA epoch takes 22 ms at 115 200 Bd).

Device health, once for every byte-stream driver (:meth:`StreamDriver.health`): a device that
cannot be opened, or was lost, is ERROR with the OS's reason while the link retries; an open
device that sends no bytes for a few of its periods (``silence_limits_s``: 5 periods, at least
1 s) is WARN, and after 30 periods (at least 3 s) ERROR; bytes that decode to nothing
(wrong baud rate, wrong device) count as silence too. Each change of health is one log line
("gnss: no bytes for 3.0 s on /dev/ttyUSB1 (expected 10 Hz NMEA)"), not one a second.

The status Diagnostic (``name`` = the device, published on ``/diagnostics`` every
``diag_period_s``) has the level of the health and as message its reason (``status`` when
healthy); its key/values, which a recording keeps and ``info``/``record`` read back:

=================  =========================================================================
``health``         ``ok`` | ``starting`` (open, nothing yet) | ``silent`` | ``no_device``
``reason``         one line naming where and what was expected; empty when ``ok``
``expected``       what the device should send: ``10 Hz NMEA``, ``100 Hz MTData2``
``where``          the port or address: ``/dev/ttyUSB1``, ``127.0.0.1:10940``, ``mem://gnss``
``link``           ``open`` | ``reconnecting`` | ``connecting`` | ``closed``
``frames``         decoded messages the driver published so far (scans, fixes, samples)
``bytes_in``       bytes read so far
``silent_s``       seconds since the last byte (or decoded frame, when bytes are garbage)
``last_data_ns``   stack time of the last byte read, -1 if none yet
``last_frame_ns``  stack time of the last decoded message, -1 if none yet
``reconnects``     times the link came back after a loss
``<kind>_count``   counts of decoded things (``fix``, ``scan``, ``imu`` ...) and of errors
``<kind>_hz``      their rate over the last period
=================  =========================================================================
"""

from __future__ import annotations

import enum
import logging
from collections import Counter, deque
from collections.abc import Iterable
from dataclasses import dataclass
from typing import Any

import numpy as np
from pydantic import BaseModel, ConfigDict, Field

from agrihil.clock import to_ns
from agrihil.config import Device
from agrihil.drivers.sources import SampleSource
from agrihil.drivers.transport import Link, LinkState, LinkUrl, parse_url, redact
from agrihil.messages import Diagnostic, DiagnosticLevel, RawChunk
from agrihil.runtime import DIAGNOSTICS_TOPIC, Component

log = logging.getLogger("agrihil")

# --------------------------------------------------------------------------- options


class Options(BaseModel):
    """Base of every driver's options model: unknown keys are mistakes."""

    model_config = ConfigDict(extra="forbid", frozen=True)


class Window(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)
    start_s: float = Field(ge=0)
    duration_s: float = Field(gt=0)


class FaultConfig(BaseModel):
    """Faults an emulator injects on its output (``options.faults`` of an emulated device)."""

    model_config = ConfigDict(extra="forbid", frozen=True)
    corrupt_rate: float = Field(0.0, ge=0, le=1, description="probability per byte of a bit error")
    drop_rate: float = Field(0.0, ge=0, le=1, description="probability per byte of losing it")
    delay_s: float = Field(0.0, ge=0)
    jitter_s: float = Field(0.0, ge=0)
    freeze: list[Window] = Field(default_factory=list, description="device stops talking")
    disconnect: list[Window] = Field(default_factory=list, description="cable pulled")


# --------------------------------------------------------------------------- clock mapping


class DeviceClock:
    """Unwraps a device counter and maps it onto the stack's clock.

    The offset is the smallest ``recv_ns - device_ns`` over the last ``window`` samples: the
    sample that met the least transport delay bounds the offset from above, and a sliding
    window follows the device oscillator's drift. ``set_offset`` gives it from an explicit
    exchange (Hokuyo TM mode); after ``settle`` samples the difference between that and the
    window minimum is kept as the link's constant delay, and from then on the window minimum
    minus that delay is used, so the TM accuracy is kept while the drift is followed.
    """

    def __init__(self, tick_ns: float, modulus: int, window: int = 200, settle: int = 20) -> None:
        self.tick_ns = tick_ns
        self.modulus = modulus
        self._last: int | None = None
        self._wraps = 0
        self.window = window
        self._n = 0
        self._mins: deque[tuple[int, int]] = deque()  # (index, offset), offsets increasing
        self.pinned: int | None = None
        self.settle = settle
        self._bias: int | None = None
        self._since_pin = 0
        self.wraps_seen = 0

    def unwrap(self, raw: int) -> int:
        """Device time in ns since the counter's zero, counting wrap-arounds."""
        if self._last is not None and raw < self._last and self._last - raw > self.modulus // 2:
            self._wraps += 1
            self.wraps_seen += 1
        self._last = raw
        return int((raw + self._wraps * self.modulus) * self.tick_ns)

    def set_offset(self, offset_ns: int) -> None:
        self.pinned = int(offset_ns)
        self._mins.clear()  # only samples after the exchange calibrate the link delay
        self._bias = None
        self._since_pin = 0

    def stamp(self, device_ns: int, earliest_recv_ns: int) -> int:
        """Stack time of ``device_ns``; ``earliest_recv_ns`` is the arrival minus known delays."""
        off = earliest_recv_ns - device_ns
        mins = self._mins  # sliding-window minimum in O(1) amortised (monotonic deque)
        while mins and mins[-1][1] >= off:
            mins.pop()
        mins.append((self._n, off))
        while mins[0][0] <= self._n - self.window:
            mins.popleft()
        self._n += 1
        return device_ns + self._offset()

    def _offset(self) -> int:
        low = self._mins[0][1]
        if self.pinned is None:
            return low
        if self._bias is None:
            self._since_pin += 1
            if self._since_pin < self.settle:
                return self.pinned
            self._bias = low - self.pinned
        return low - self._bias

    @property
    def offset_ns(self) -> int | None:
        if not self._mins:
            return self.pinned
        if self.pinned is not None and self._bias is None:
            return self.pinned
        return self._mins[0][1] - (self._bias or 0)


# --------------------------------------------------------------------------- wire time


UART_BITS_PER_BYTE = 10  # start, 8 data, stop
USB_FULL_SPEED_BAUD = 12e6  # a USB CDC port (ttyACM: Hokuyo URG, u-blox USB) ignores its baud rate


def wire_baudrate(url: LinkUrl) -> float:
    """The byte rate (as baud, 10 bits a byte) of the wire behind ``url``: the URL's baud rate
    on a ``serial://`` UART (USB full speed on ``ttyACM``, whose baud rate is nominal) or a
    ``mem://?baudrate=`` pipe (which delivers each write that much later); ``wire_baudrate=``
    on a replay pipe names the wire the bytes were recorded from; 0 where the wire is not a
    serial line (tcp, pty, plain mem)."""
    if "wire_baudrate" in url.params:
        return url.float_param("wire_baudrate", 0.0)
    if url.scheme == "serial":
        return USB_FULL_SPEED_BAUD if "ttyACM" in url.path else url.float_param("baudrate", 115200)
    if url.scheme == "mem":
        return url.float_param("baudrate", 0.0)
    return 0.0


def byte_time_ns(url: LinkUrl) -> float:
    """Time one byte takes on the wire of ``url`` (0: no serial line)."""
    baud = wire_baudrate(url)
    return UART_BITS_PER_BYTE * 1e9 / baud if baud > 0 else 0.0


def replay_url(pipe_url: str, recorded_url: str) -> str:
    """A driver's URL for replaying raw chunks recorded off ``recorded_url`` on the plain pipe
    ``pipe_url``: the pipe delivers each chunk at its recorded time, and the driver still
    knows the recorded wire's byte time, so it stamps first bytes as the live run did."""
    baud = wire_baudrate(parse_url(recorded_url))
    if baud <= 0:
        return pipe_url
    return f"{pipe_url}{'&' if '?' in pipe_url else '?'}wire_baudrate={int(baud)}"


# --------------------------------------------------------------------------- driver side


class Health(enum.StrEnum):
    """A device's health as the status Diagnostic's ``health`` key gives it."""

    OK = "ok"
    STARTING = "starting"  # link open, within the first silence_warn_s
    SILENT = "silent"  # open, but no bytes (or no decoded frames) for too long
    NO_DEVICE = "no_device"  # the link cannot be opened, or was lost: retrying


@dataclass(frozen=True)
class DeviceHealth:
    """One device's health summary (``StreamDriver.health()``), as ``record`` and ``info``
    use it; the status Diagnostic carries the same fields as key/values."""

    device: str
    where: str
    expected: str
    state: Health
    level: DiagnosticLevel
    reason: str
    frames: int
    bytes_in: int
    last_data_ns: int | None
    last_frame_ns: int | None
    silent_s: float


class StreamDriver(Component):
    """Host side of one byte-stream device."""

    diag_period_s = 1.0
    # what the device sends, for the silence line ("expected 10 Hz NMEA"); subclasses
    stream_kind = "data"
    # silence limits; the default is a few of the device's periods, at least 1 s (WARN) and
    # 3 s (ERROR), so a device is never called silent between two status Diagnostics
    silence_warn_s: float | None = None
    silence_error_s: float | None = None

    def __init__(self, name: str, device: Device) -> None:
        super().__init__(name)
        self.device = device
        self.link = Link(device.url, name, "host")
        self.errors: Counter[str] = Counter()
        self.counts: Counter[str] = Counter()
        self._rate_mark: dict[str, int] = {}
        self.byte_ns = byte_time_ns(self.link.url)
        self.frames = 0
        self.last_data_ns: int | None = None
        self.last_frame_ns: int | None = None
        self._open_ns: int | None = None
        self._health: tuple[Health, DiagnosticLevel] = (Health.STARTING, DiagnosticLevel.OK)

    def first_byte_ns(self, recv_ns: int, nbytes: int) -> int:
        """When the first of the last ``nbytes`` bytes of a read arriving at ``recv_ns`` began
        arriving (the line carries a message's bytes back to back)."""
        return recv_ns - int(round(nbytes * self.byte_ns))

    def on_start(self) -> None:
        self.link.open(self, self._on_link_bytes, self._on_link_state)
        self.every(self.diag_period_s, self._diagnose)

    def on_stop(self) -> None:
        self.link.close()

    # subclasses
    def on_bytes(self, data: bytes, recv_ns: int) -> None:
        raise NotImplementedError

    def on_link_open(self) -> None:
        """The wire is (again) up: configure the device."""

    def expected_hz(self) -> float | None:
        """Subclasses: the rate the device streams at once configured (None: unknown)."""
        return None

    def _on_link_bytes(self, data: bytes, recv_ns: int) -> None:
        self.last_data_ns = recv_ns
        self.on_bytes(data, recv_ns)

    def _on_link_state(self, state: LinkState) -> None:
        if state == LinkState.OPEN:
            self._open_ns = self.now_ns()
            self.on_link_open()

    def publish(self, topic: str, msg: Any) -> None:
        if topic != DIAGNOSTICS_TOPIC:  # a decoded message: the device delivered
            self.frames += 1
            self.last_frame_ns = self.now_ns()
        super().publish(topic, msg)

    def write(self, data: bytes) -> bool:
        return self.link.write(data)

    def diag_values(self) -> dict[str, Any]:
        """Subclasses: device figures for the status Diagnostic (clock offset, state ...)."""
        clock = getattr(self, "clock", None)
        if isinstance(clock, DeviceClock) and clock.offset_ns is not None:
            return {"clock_offset_ms": f"{clock.offset_ns / 1e6:.3f}",
                    "clock_pinned": clock.pinned is not None}
        return {}

    def count_error(self, kind: str, field: str, detail: str = "") -> None:
        """Count one bad input. The Diagnostic names the device (its ``name``), the field and
        the detail (what was found / expected); the log line is kept stable per kind and field
        so Component.report's rate limit holds it to one line every 5 s."""
        self.errors[kind] += 1
        self.report(DiagnosticLevel.WARN, f"{kind.replace('_', ' ')} in {field}",
                    count=self.errors[kind], field=field, detail=detail)

    # -- health ----------------------------------------------------------------------
    @property
    def expected(self) -> str:
        """What the device should deliver, for people: ``10 Hz NMEA``."""
        hz = self.expected_hz()
        return f"{hz:g} Hz {self.stream_kind}" if hz else self.stream_kind

    def silence_limits_s(self) -> tuple[float, float]:
        """(WARN, ERROR) limits of silence: 5 and 30 periods, at least 1 s and 3 s."""
        hz = self.expected_hz()
        period = 1.0 / hz if hz else 0.0
        warn = self.silence_warn_s if self.silence_warn_s is not None else max(1.0, 5 * period)
        error = self.silence_error_s if self.silence_error_s is not None else max(3.0, 30 * period)
        return warn, max(error, warn)

    def health(self) -> DeviceHealth:
        """The device's health now: delivering, starting, silent, or not there."""
        now = self.now_ns()
        where = self.link.where or redact(self.link.url.raw)
        warn_s, error_s = self.silence_limits_s()
        if self.link.state != LinkState.OPEN:
            ever = self._open_ns is not None
            why = self.link.last_error or f"link {self.link.state.value}"
            reason = (f"{'lost' if ever else 'cannot open'} {where}: {why}; retrying "
                      f"(expected {self.expected})")
            since = self.last_data_ns if self.last_data_ns is not None else self._open_ns
            silent = (now - since) / 1e9 if since is not None else 0.0
            return self._summary(where, Health.NO_DEVICE, DiagnosticLevel.ERROR, reason, silent)
        since_bytes = max(self.last_data_ns or 0, self._open_ns or 0)
        silent = (now - since_bytes) / 1e9
        level, state, reason = DiagnosticLevel.OK, Health.OK, ""
        if silent > warn_s:
            state = Health.SILENT
            level = DiagnosticLevel.ERROR if silent > error_s else DiagnosticLevel.WARN
            reason = f"no bytes for {silent:.1f} s on {where} (expected {self.expected})"
        else:
            since_frame = max(self.last_frame_ns or 0, self._open_ns or 0)
            quiet = (now - since_frame) / 1e9
            if quiet > warn_s:  # bytes, but nothing decodes: wrong baud rate, wrong device
                state = Health.SILENT
                level = DiagnosticLevel.ERROR if quiet > error_s else DiagnosticLevel.WARN
                reason = (f"{self.link.bytes_in} bytes but nothing decoded for {quiet:.1f} s on "
                          f"{where} (expected {self.expected})")
                silent = quiet
            elif self.frames == 0:
                state = Health.STARTING
        return self._summary(where, state, level, reason, silent)

    def _summary(self, where: str, state: Health, level: DiagnosticLevel, reason: str,
                 silent_s: float) -> DeviceHealth:
        return DeviceHealth(self.name, where, self.expected, state, level, reason, self.frames,
                            self.link.bytes_in, self.last_data_ns, self.last_frame_ns, silent_s)

    def _diagnose(self) -> None:
        h = self.health()
        values: dict[str, Any] = {"link": self.link.state.value,
                                  "bytes_in": self.link.bytes_in, "reconnects": self.link.reconnects,
                                  "health": h.state.value, "reason": h.reason,
                                  "frames": h.frames, "expected": h.expected, "where": h.where,
                                  "silent_s": f"{h.silent_s:.1f}",
                                  "last_data_ns": -1 if h.last_data_ns is None else h.last_data_ns,
                                  "last_frame_ns": -1 if h.last_frame_ns is None else h.last_frame_ns}
        for k, v in self.counts.items():
            values[f"{k}_count"] = v
            values[f"{k}_hz"] = f"{(v - self._rate_mark.get(k, 0)) / self.diag_period_s:.1f}"
            self._rate_mark[k] = v
        for k, v in self.errors.items():
            values[f"{k}_count"] = v
        values.update(self.diag_values())
        message = h.reason or "status"
        self.publish(DIAGNOSTICS_TOPIC, Diagnostic(
            self.now_ns(), self.name, h.level, message,
            tuple((k, str(v)) for k, v in sorted(values.items()))))
        self._log_transition(h)

    def _log_transition(self, h: DeviceHealth) -> None:
        """One log line when the health changes (WARN, then ERROR, then back), not one a
        second while a device stays silent."""
        was_state, was_level = self._health
        self._health = (h.state, h.level)
        if (h.state, h.level) == (was_state, was_level):
            return
        if h.level >= DiagnosticLevel.WARN:
            log.log(logging.ERROR if h.level >= DiagnosticLevel.ERROR else logging.WARNING,
                    "%s: %s", self.name, h.reason)
        elif was_level >= DiagnosticLevel.WARN:
            log.warning("%s: delivering again on %s", self.name, h.where)


# --------------------------------------------------------------------------- device side


class FaultInjector:
    """Turns the bytes a device meant to send into the bytes the wire carries."""

    def __init__(self, config: FaultConfig, rng: np.random.Generator) -> None:
        self.config = config
        self.rng = rng
        self.frozen = False
        self.corrupted = 0
        self.dropped = 0

    def mangle(self, data: bytes) -> bytes:
        c = self.config
        if not data or (c.corrupt_rate == 0 and c.drop_rate == 0):
            return data
        arr = np.frombuffer(data, dtype=np.uint8).copy()
        if c.corrupt_rate > 0:
            hit = self.rng.random(arr.size) < c.corrupt_rate
            n = int(hit.sum())
            if n:
                arr[hit] ^= (1 << self.rng.integers(0, 8, n)).astype(np.uint8)
                self.corrupted += n
        if c.drop_rate > 0:
            keep = self.rng.random(arr.size) >= c.drop_rate
            self.dropped += int(arr.size - keep.sum())
            arr = arr[keep]
        return arr.tobytes()

    def delay_ns(self) -> int:
        c = self.config
        jitter = float(self.rng.uniform(0, c.jitter_s)) if c.jitter_s > 0 else 0.0
        return to_ns(c.delay_s + jitter)


CATCH_UP_S = 1.0  # a starved emulator measures at most this much of its backlog at once


class StreamEmulator(Component):
    """Device side of one byte-stream device, fed by a SampleSource.

    The component is named ``<device>/emulator`` so a driver and its emulator for the same
    device can live in one Runtime; topics and the wire use the device name.
    """

    def __init__(self, name: str, device: Device, source: SampleSource | None,
                 faults: FaultConfig | None = None) -> None:
        super().__init__(f"{name}/emulator")
        self.device_name = name
        self.device = device
        self.source = source
        self.link = Link(device.url, name, "device", record=False)
        self.fault_config = faults or FaultConfig()
        self.faults: FaultInjector | None = None
        self._last_send_ns = 0
        self.sent_bytes = 0
        self.muted = False  # replaying a recording: the device model keeps quiet

    # -- lifecycle -------------------------------------------------------------------
    def on_start(self) -> None:
        self.faults = FaultInjector(self.fault_config, self.runtime.rng(self.name + "/faults"))
        self.link.open(self, self._receive)
        t0 = self.now_ns()
        for w in self.fault_config.freeze:
            self.runtime.scheduler.call_at(t0 + to_ns(w.start_s), self.set_frozen, True)
            self.runtime.scheduler.call_at(t0 + to_ns(w.start_s + w.duration_s), self.set_frozen, False)
        for w in self.fault_config.disconnect:
            self.runtime.scheduler.call_at(t0 + to_ns(w.start_s), self.unplug)
            self.runtime.scheduler.call_at(t0 + to_ns(w.start_s + w.duration_s), self.replug)
        self.on_device_start()

    def on_stop(self) -> None:
        self.link.close()

    def on_device_start(self) -> None:
        """Subclasses: boot the device model (clock, timers)."""

    @property
    def where(self) -> str:
        """Where the driver connects (pty slave path, tcp://host:port, mem://name)."""
        return self.link.where

    # -- data source -----------------------------------------------------------------
    def set_source(self, source: SampleSource | None) -> None:
        """Swap what the device measures (simulator, recording, test list) while running."""
        self.source = source

    def sample(self, t_ns: int) -> Any | None:
        return self.source.sample(t_ns) if self.source is not None else None

    def due_periods(self, start_ns: int, period_s: float, last: int) -> range:
        """The periods of the device's own oscillator to measure now: those after ``last`` up
        to the one the clock is in, ``(now − start) // period`` (at least ``last`` + 1).

        Counting the sample timer's firings instead let a device's clock fall behind for good:
        a live scheduler skips the periods of a timer that fell more than one behind (a starved
        loop), and every skipped period left the emulated IMU's, GNSS's and LiDAR's stamps one
        period further in the past (an AHRS seconds behind after a busy spell, whose samples
        fusion then dropped as late, and fixes 250 ms late for good). A real device keeps
        measuring while its host is busy and the host reads the backlog at once: the missed
        periods are measured now, each at its own instant, at most ``CATCH_UP_S`` of them
        (older ones are lost). In lockstep a timer fires on its grid: one period a firing."""
        period_ns = to_ns(period_s)
        now_k = max(last + 1, (self.now_ns() - start_ns) // period_ns)
        return range(max(last + 1, now_k - max(1, int(CATCH_UP_S / period_s)) + 1), now_k + 1)

    # -- faults ----------------------------------------------------------------------
    @property
    def frozen(self) -> bool:
        return self.faults is not None and self.faults.frozen

    def set_frozen(self, frozen: bool) -> None:
        """A frozen device neither answers nor streams (firmware hang)."""
        if self.faults is not None:
            self.faults.frozen = frozen

    def unplug(self) -> None:
        self.link.unplug()

    def replug(self) -> None:
        self.link.replug()
        self.on_replug()

    def on_replug(self) -> None:
        """Subclasses: a power-cycled device boots again (e.g. back to its default mode)."""

    def set_faults(self, config: FaultConfig) -> None:
        self.fault_config = config
        if self.faults is not None:
            self.faults.config = config

    # -- wire ------------------------------------------------------------------------
    def _receive(self, data: bytes, recv_ns: int) -> None:
        if self.frozen or self.muted:
            return
        self.on_command_bytes(data, recv_ns)

    def on_command_bytes(self, data: bytes, recv_ns: int) -> None:
        """Subclasses: bytes from the host (commands)."""

    def send(self, data: bytes) -> None:
        """Put device bytes on the wire, through the fault injector."""
        if self.muted:
            return
        self._send(data)

    def _send(self, data: bytes) -> None:
        if self.frozen or self.faults is None:
            return
        data = self.faults.mangle(data)
        if not data:
            return
        delay = self.faults.delay_ns()
        if delay <= 0 and self._last_send_ns <= self.now_ns():
            self._write(data)
            return
        # keep order under jitter: a UART never reorders bytes
        t = max(self.now_ns() + delay, self._last_send_ns)
        self._last_send_ns = t
        self.runtime.scheduler.call_at(t, self._write, data, owner=self.name)

    def _write(self, data: bytes) -> None:
        if self.link.write(data):
            self.sent_bytes += len(data)

    def replay_raw(self, chunks: Iterable[RawChunk], offset_ns: int = 0) -> int:
        """Play recorded device-to-host chunks back onto the wire at their recorded times (plus
        ``offset_ns``), byte for byte; host-to-device chunks are skipped. Faults are not
        applied again (the recording already holds what the wire did), and on a plain
        ``mem://<name>`` (no latency, no baudrate) each chunk arrives at its recorded time. The
        device model is muted from now on (it neither answers nor streams), so the wire
        carries exactly the recording. Call after the runtime started. Returns how many
        chunks were scheduled."""
        self.muted = True
        n = 0
        for c in chunks:
            if c.from_device:
                self.runtime.scheduler.call_at(max(self.now_ns(), c.stamp_ns + offset_ns),
                                               self._write, c.data, owner=self.name)
                n += 1
        return n
