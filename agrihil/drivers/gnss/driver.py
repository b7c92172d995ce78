"""GNSS host side: a receiver's mixed NMEA/UBX/RTCM3 stream → GnssFix on ``/<name>/fix`` and
GnssHeading on ``/<name>/heading``; RTCM corrections from an NTRIP caster are forwarded to
the receiver over the same link.

Epochs: NMEA sentences of one fix (GGA, RMC, VTG, GST, ZDA) arrive as separate lines in a
vendor-specific order, so they are gathered by UTC time and one GnssFix is published when a
sentence of a newer epoch arrives or when the link has been silent for ``epoch_gap_s`` (a timer
on the runtime clock, so lockstep stays deterministic; by default three sentences' time at the
link's baud rate, at least 20 ms). Any bytes keep an epoch open, not only the sentences used: a
u-blox sends a long GSV/GLL block between GGA and GST, and a NAV-SAT between NAV-PVT and
NAV-HPPOSLLH. A sentence of an epoch already published is counted (``late_sentence``), not
re-published. UBX NAV-PVT (+ NAV-HPPOSLLH of the same iTOW) is gathered the same way by iTOW.
``protocol`` picks which source gives fixes (``auto``: the first
one seen). Headings (HDT, THS, $PASHR, NAV-RELPOSNED) are published as they arrive.

GnssFix.alt_m is the ellipsoidal height (GGA altitude + geoid separation; NAV-PVT height);
``stamp_ns`` (and ``recv_ns``) is when the epoch's first byte began arriving (receivers have
no clock we can sync to without PPS): a read's time minus the wire time of the bytes from
there to the read's end at the link's byte rate (:func:`~agrihil.drivers.stream.byte_time_ns`),
so a 250-byte epoch at 115 200 Bd is not stamped 22 ms late. A heading of the epoch being
gathered (same UTC / iTOW) takes the epoch's stamp. Local metric coordinates: :mod:`agrihil.geodesy`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any, Literal

from pydantic import Field

from agrihil.config import Device, validate_options
from agrihil.drivers.gnss import nmea, ubx
from agrihil.drivers.gnss.ntrip import NtripClient, NtripOptions
from agrihil.drivers.stream import FaultConfig, Options, StreamDriver, Window
from agrihil.messages import FixQuality, GnssFix, GnssHeading


class GnssOptions(Options):
    protocol: Literal["nmea", "ubx", "auto"] = "auto"
    rate_hz: float = Field(10.0, gt=0, le=100)
    heading: Literal["none", "dual_antenna", "moving_base", "ins"] = "none"
    secondary_antenna: tuple[float, float, float] | None = None  # base_link, m (for fusion)
    epoch_gap_s: float | None = Field(None, gt=0, description="silence that ends an epoch; default "
                                      "from the baud rate (3 sentences' time), at least 20 ms")
    frame_id: str | None = None
    ntrip: NtripOptions | None = None
    # emulator side
    talker: str = Field("GN", min_length=2, max_length=2)
    sentences: list[Literal["RMC", "GGA", "VTG", "GST", "HDT", "ZDA"]] = Field(
        default_factory=lambda: ["RMC", "GGA", "GST", "HDT"])
    ubx_messages: list[Literal["NAV-PVT", "NAV-RELPOSNED"]] = Field(default_factory=list)
    date: str = Field("2026-06-01", pattern=r"^\d{4}-\d{2}-\d{2}$")
    quality_schedule: list[tuple[float, int]] = Field(
        default_factory=list, description="[[start_s, gga_quality], ...] overriding the source")
    outages: list[Window] = Field(default_factory=list)
    faults: FaultConfig = FaultConfig()


@dataclass
class _Epoch:
    key: Any
    recv_ns: int
    parts: dict[str, Any] = field(default_factory=dict)


def _sentence_type(text: str) -> str:
    """The type of a sentence that failed, from the few this driver reads, else "NMEA": the
    name keys the rate-limited log line, so it must never carry the garbage itself."""
    kind = "PASHR" if text[1:6] == "PASHR" else text[3:6]
    return kind if kind in nmea.USED_TYPES else "NMEA"


class GnssDriver(StreamDriver):
    """Host side of a GNSS receiver (NMEA and/or UBX over serial or TCP)."""

    def __init__(self, name: str, device: Device) -> None:
        super().__init__(name, device)
        self.options = validate_options(GnssOptions, name, device.options)
        self.frame_id = self.options.frame_id or name
        self.splitter = ubx.StreamSplitter()
        self.fix_source: str | None = None if self.options.protocol == "auto" else self.options.protocol
        self._epoch: _Epoch | None = None
        self._flush_timer = None
        self.last_gga: bytes | None = None
        self.ntrip: NtripClient | None = None
        self._flushed_key: Any = None
        # a real UART spreads an epoch's sentences out in time; emulated wires (mem, pty) and
        # replays deliver them at once, so only serial links stretch the gap (and a replay on
        # mem:// assembles epochs exactly as the recorded run did)
        baud = float(self.link.url.params.get("baudrate", 0) or 0) if self.link.url.scheme == "serial" else 0.0
        self.epoch_gap_s = self.options.epoch_gap_s or max(0.02, 3 * 100 * 10 / baud if baud else 0.0)
        self.fixes = 0
        self.headings = 0

    @property
    def stream_kind(self) -> str:  # type: ignore[override]
        return {"nmea": "NMEA", "ubx": "UBX"}.get(self.options.protocol, "NMEA/UBX")

    def expected_hz(self) -> float | None:
        return self.options.rate_hz

    @property
    def fix_topic(self) -> str:
        return f"/{self.name}/fix"

    @property
    def heading_topic(self) -> str:
        return f"/{self.name}/heading"

    def on_start(self) -> None:
        super().on_start()
        if self.options.ntrip is not None:
            self.ntrip = NtripClient(f"{self.name}/ntrip", self.options.ntrip,
                                     on_rtcm=self.forward_rtcm, gga=lambda: self.last_gga)
            self.runtime.add(self.ntrip)

    def forward_rtcm(self, data: bytes) -> None:
        """Corrections from a caster go to the receiver on the driver's own link."""
        if self.write(data):
            self.counts["rtcm_forwarded_bytes"] += len(data)

    # -- bytes -----------------------------------------------------------------------
    def on_bytes(self, data: bytes, recv_ns: int) -> None:
        if self._epoch is not None and data:
            self._arm_flush()  # the receiver is still sending: its burst is not over
        for p in self.splitter.feed(data):
            first_ns = self.first_byte_ns(recv_ns, p.pending)
            if p.protocol == "nmea":
                self._on_nmea(p.raw, first_ns)
            elif p.protocol == "ubx":
                self._on_ubx(p.raw, first_ns)
            else:
                self.counts["rtcm"] += 1
        for kind, what in self.splitter.errors:
            self.count_error(kind, what.split(" ")[0] + " frame", what)

    def _on_nmea(self, raw: bytes, recv_ns: int) -> None:
        s = nmea.parse(raw)
        if s is None:
            return
        if isinstance(s, nmea.NmeaError):
            self.count_error(s.kind, f"{_sentence_type(s.sentence)} sentence", s.reason)
            return
        self.counts["nmea"] += 1
        if isinstance(s, (nmea.Hdt, nmea.Ths, nmea.Pashr)):
            ep = self._epoch if self._epoch is not None and self._epoch.key[0] == "nmea" else None
            h = nmea.heading_message(s, stamp_ns=recv_ns if ep is None else ep.recv_ns,
                                     recv_ns=recv_ns, frame_id=self.frame_id,
                                     utc=None if ep is None else ep.key[1])
            if h is not None:
                self._publish_heading(h)
            return
        if isinstance(s, nmea.Gga):
            self.last_gga = raw
        if self._fixes_from("nmea"):
            utc = getattr(s, "utc", None)
            self._add(("nmea", utc) if utc is not None else None, type(s).__name__, s, recv_ns)

    def _on_ubx(self, raw: bytes, recv_ns: int) -> None:
        cls_id = (raw[2], raw[3])
        if cls_id not in ((0x01, 0x07), (0x01, 0x14), (0x01, 0x3C)):
            self.counts["ubx_other"] += 1
            return
        m = ubx.parse_ubx(raw)
        if m is None:
            self.count_error("bad_field", f"UBX {raw[2]:02X}-{raw[3]:02X} payload")
            return
        self.counts["ubx"] += 1
        kind = {(0x01, 0x07): "PVT", (0x01, 0x14): "HPPOSLLH"}.get(cls_id, "RELPOSNED")
        try:  # a short or odd payload parses to a message without the fields: count, go on
            if kind == "RELPOSNED":
                ep = self._epoch
                same = ep is not None and ep.key == ("ubx", int(m.iTOW))
                h = ubx.heading_from_relposned(m, stamp_ns=ep.recv_ns if same and ep else recv_ns,
                                               recv_ns=recv_ns, frame_id=self.frame_id)
                if h is not None:
                    self._publish_heading(h)
                return
            if kind == "PVT":  # convert now, so a bad epoch never reaches the flush
                ubx.fix_from_pvt(m, stamp_ns=recv_ns, recv_ns=recv_ns, frame_id=self.frame_id)
            else:
                float(m.lat) + float(m.lon) + float(m.height)
            key = ("ubx", int(m.iTOW))
        except (AttributeError, TypeError, ValueError) as exc:
            self.count_error("bad_field", f"UBX NAV-{kind} payload", str(exc))
            return
        if self._fixes_from("ubx"):
            self._add(key, kind, m, recv_ns)

    def _fixes_from(self, protocol: str) -> bool:
        if self.fix_source is None:
            self.fix_source = protocol
        return self.fix_source == protocol

    # -- epochs ----------------------------------------------------------------------
    def _arm_flush(self) -> None:
        if self._flush_timer is not None:
            self._flush_timer.cancel()
        self._flush_timer = self.after(self.epoch_gap_s, self._flush)

    def _add(self, key: Any, kind: str, s: Any, recv_ns: int) -> None:
        ep = self._epoch
        if key is None:  # VTG has no time: it belongs to the epoch being gathered
            if ep is None:
                return
        elif ep is None or ep.key != key:
            if key == self._flushed_key:
                self.counts["late_sentence"] += 1  # its epoch was already published
                return
            if ep is not None:
                self._flush()
            ep = self._epoch = _Epoch(key, recv_ns)
        ep.parts[kind] = s
        self._arm_flush()

    def _flush(self) -> None:
        ep, self._epoch = self._epoch, None
        if self._flush_timer is not None:
            self._flush_timer.cancel()
            self._flush_timer = None
        if ep is None:
            return
        self._flushed_key = ep.key
        fix = self._fix_from_nmea(ep) if ep.key[0] == "nmea" else self._fix_from_ubx(ep)
        if fix is not None:
            self.fixes += 1
            self.counts["fix"] += 1
            self.publish(self.fix_topic, fix)

    def _fix_from_nmea(self, ep: _Epoch) -> GnssFix | None:
        gga: nmea.Gga | None = ep.parts.get("Gga")
        rmc: nmea.Rmc | None = ep.parts.get("Rmc")
        vtg: nmea.Vtg | None = ep.parts.get("Vtg")
        gst: nmea.Gst | None = ep.parts.get("Gst")
        utc = ep.key[1]
        speed = track = None
        if rmc is not None and rmc.speed_knots is not None:
            speed, track = rmc.speed_knots * nmea.KNOT_MPS, rmc.track_deg
        elif vtg is not None and vtg.speed_knots is not None:
            speed, track = vtg.speed_knots * nmea.KNOT_MPS, vtg.track_deg
        common = dict(stamp_ns=ep.recv_ns, recv_ns=ep.recv_ns, frame_id=self.frame_id,
                      speed_mps=speed, track_rad=None if track is None else nmea.track_to_yaw(track),
                      utc_time_s=utc,
                      position_covariance=None if gst is None else nmea.gst_covariance(gst))
        if gga is not None:
            if gga.lat is None or gga.lon is None:
                return GnssFix(lat_deg=math.nan, lon_deg=math.nan, alt_m=math.nan,
                               quality=FixQuality.NONE, num_sats=gga.num_sats or 0, **common)
            alt = math.nan if gga.alt_msl is None else gga.alt_msl + (gga.geoid_sep or 0.0)
            return GnssFix(lat_deg=gga.lat, lon_deg=gga.lon, alt_m=alt, quality=FixQuality(gga.quality),
                           num_sats=gga.num_sats or 0, hdop=math.nan if gga.hdop is None else gga.hdop,
                           age_of_corrections_s=gga.age, station_id=gga.station, **common)
        if rmc is not None and rmc.lat is not None and rmc.lon is not None:
            q = FixQuality.SINGLE if rmc.valid else FixQuality.NONE
            return GnssFix(lat_deg=rmc.lat, lon_deg=rmc.lon, alt_m=math.nan, quality=q, **common)
        return None

    def _fix_from_ubx(self, ep: _Epoch) -> GnssFix | None:
        pvt = ep.parts.get("PVT")
        if pvt is None:
            return None
        fix = ubx.fix_from_pvt(pvt, stamp_ns=ep.recv_ns, recv_ns=ep.recv_ns, frame_id=self.frame_id)
        hp = ep.parts.get("HPPOSLLH")
        return ubx.refine_with_hpposllh(fix, hp) if hp is not None else fix

    def _publish_heading(self, h: GnssHeading) -> None:
        self.headings += 1
        self.counts["heading"] += 1
        self.publish(self.heading_topic, h)

    def on_stop(self) -> None:
        self._flush()
        super().on_stop()
