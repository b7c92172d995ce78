"""GNSS receiver device side: NMEA (and optionally UBX) epochs at ``rate_hz`` from a
``SampleSource``, with RTK state changes and outages on demand; takes RTCM3 corrections
from the host (an NTRIP client) and reports their age in GGA.

The source's ``sample(t)`` may return a GnssFix, a GnssHeading, a tuple of both, or a
:class:`GnssSample` (both, with a ``stamp_ns`` so ``SequenceSource`` can order it; the
simulator gives both for a dual-antenna receiver). RTK state: ``set_quality(FixQuality...)``
or ``options.quality_schedule`` ([[start_s, quality]...]) overrides the source's quality;
``outage(start_s, duration_s)`` or ``options.outages`` make the receiver report no fix
(GGA quality 0 with empty position, RMC status V, no HDT), as a real one does under trees.
"""

from __future__ import annotations

import datetime as dt
from dataclasses import dataclass, replace

from agrihil.clock import to_ns
from agrihil.config import Device, validate_options
from agrihil.drivers.gnss import nmea, ubx
from agrihil.drivers.gnss.driver import GnssOptions
from agrihil.drivers.sources import SampleSource
from agrihil.drivers.stream import StreamEmulator
from agrihil.messages import FixQuality, GnssFix, GnssHeading


@dataclass(frozen=True, slots=True)
class GnssSample:
    """What a dual-antenna receiver measures at one epoch."""

    stamp_ns: int
    fix: GnssFix | None = None
    heading: GnssHeading | None = None


def encode_epoch(fix: GnssFix | None, heading: GnssHeading | None, options: GnssOptions,
                 *, itow_ms: int = 0) -> bytes:
    """Pure encoder: one receiver epoch as the configured NMEA sentences and UBX messages."""
    d = dt.date.fromisoformat(options.date)
    out = b""
    if fix is not None:
        out += nmea.encode_fix(fix, heading, date_ddmmyy=d.strftime("%d%m%y"), talker=options.talker,
                               sentences=tuple(options.sentences))
        if "ZDA" in options.sentences and fix.utc_time_s is not None:
            out += nmea.encode_zda(fix.utc_time_s, d.day, d.month, d.year, options.talker)
        if "NAV-PVT" in options.ubx_messages:
            out += ubx.encode_nav_pvt(fix, itow_ms=itow_ms, date=(d.year, d.month, d.day))
    elif heading is not None and "HDT" in options.sentences:
        out += nmea.encode_hdt(heading, options.talker)
    if heading is not None and "NAV-RELPOSNED" in options.ubx_messages:
        out += ubx.encode_nav_relposned(heading, itow_ms=itow_ms)
    return out


class GnssEmulator(StreamEmulator):
    def __init__(self, name: str, device: Device, source: SampleSource | None) -> None:
        options = validate_options(GnssOptions, name, device.options)
        super().__init__(name, device, source, options.faults)
        self.options = options
        self.splitter = ubx.StreamSplitter()
        self.quality_override: FixQuality | None = None
        self._outage_depth = 0
        self._fix: GnssFix | None = None
        self._heading: GnssHeading | None = None
        self._epochs = 0
        self._boot_ns = 0
        self.last_rtcm_ns: int | None = None
        self.rtcm_frames = 0
        self.epochs_sent = 0

    def on_device_start(self) -> None:
        self._boot_ns = self.now_ns()
        self.every(1.0 / self.options.rate_hz, self._epoch)
        sched = self.runtime.scheduler
        for start_s, q in self.options.quality_schedule:
            sched.call_at(self._boot_ns + to_ns(start_s), self.set_quality, FixQuality(q))
        for w in self.options.outages:
            self.outage(w.start_s, w.duration_s)

    # -- on demand -------------------------------------------------------------------
    def set_quality(self, quality: FixQuality | None) -> None:
        """Force the reported fix quality (RTK fixed → float → single → none), None to follow
        the source again."""
        self.quality_override = quality

    def outage(self, start_s: float, duration_s: float) -> None:
        """No fix from ``start_s`` (relative to boot) for ``duration_s``."""
        sched = self.runtime.scheduler
        sched.call_at(self._boot_ns + to_ns(start_s), self._outage, 1)
        sched.call_at(self._boot_ns + to_ns(start_s + duration_s), self._outage, -1)

    def _outage(self, d: int) -> None:
        self._outage_depth += d

    @property
    def in_outage(self) -> bool:
        return self._outage_depth > 0

    # -- corrections in --------------------------------------------------------------
    def on_command_bytes(self, data: bytes, recv_ns: int) -> None:
        for p in self.splitter.feed(data):
            if p.protocol == "rtcm":
                self.rtcm_frames += 1
                self.last_rtcm_ns = recv_ns

    # -- epochs out ------------------------------------------------------------------
    def _epoch(self) -> None:
        for k in self.due_periods(self._boot_ns, 1.0 / self.options.rate_hz, self._epochs):
            self._epochs = k
            self._send_epoch(k)

    def _send_epoch(self, k: int) -> None:
        # the receiver's own clock: epoch k is measured and sent at boot + k/rate
        t = self._boot_ns + to_ns(k / self.options.rate_hz)
        s = self.sample(t)
        if isinstance(s, GnssSample):
            s = (s.fix, s.heading)
        if isinstance(s, (tuple, list)):
            # a whole epoch: a missing heading means the receiver has none now (a blocked
            # second antenna), so the last one must not be repeated
            self._fix = next((i for i in s if isinstance(i, GnssFix)), None)
            self._heading = next((i for i in s if isinstance(i, GnssHeading)), None)
        elif isinstance(s, GnssFix):
            self._fix = s  # single messages update their part; no sample holds the last epoch
        elif isinstance(s, GnssHeading):
            self._heading = s
        fix, heading = self._fix, self._heading
        if fix is None and heading is None:
            return
        utc = (43200.0 + (t - self._boot_ns) / 1e9) % 86400.0
        if fix is not None:
            if fix.utc_time_s is None:
                fix = replace(fix, utc_time_s=utc)
            else:
                utc = fix.utc_time_s
            if self.quality_override is not None:
                fix = replace(fix, quality=self.quality_override)
            if self.last_rtcm_ns is not None and fix.age_of_corrections_s is None:
                fix = replace(fix, age_of_corrections_s=round((self.now_ns() - self.last_rtcm_ns) / 1e9, 1))
            if self.in_outage:
                fix = replace(fix, quality=FixQuality.NONE, num_sats=0)
        if self.in_outage or (fix is not None and fix.quality == FixQuality.NONE):
            heading = None
        if heading is not None and heading.utc_time_s is None:
            heading = replace(heading, utc_time_s=utc)
        d = dt.date.fromisoformat(self.options.date)
        itow = int(((d.isoweekday() % 7) * 86400 + utc + 18) * 1000) % 604_800_000
        data = encode_epoch(fix, heading, self.options, itow_ms=itow)
        if data:
            self.epochs_sent += 1
            self.send(data)
