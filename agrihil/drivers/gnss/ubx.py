"""GNSS receiver byte streams: splitting a mixed NMEA / UBX / RTCM3 stream into packets, UBX
NAV-PVT / NAV-HPPOSLLH / NAV-RELPOSNED to fixes and headings (payloads parsed by pyubx2), and
the encoders (UBX via pyubx2, RTCM3 framing with CRC-24Q) an emulator needs.

The splitter is written here rather than taken from ``pyubx2.UBXReader`` because the driver
needs an incremental, non-blocking decoder that takes whatever bytes arrived, never raises,
and counts what it skipped (``bad_checksum``, ``truncated``, ``skipped_bytes``) per protocol.
"""

from __future__ import annotations

import math
import re
import struct
from dataclasses import dataclass
from typing import Any

from agrihil.drivers.gnss.nmea import track_to_yaw
from agrihil.messages import FixQuality, GnssFix, GnssHeading

NMEA_MAX = 256  # the spec says 82; proprietary sentences run longer
UBX_MAX = 8192
GPS_EPOCH_TO_UNIX_S = 315964800


@dataclass(frozen=True, slots=True)
class Packet:
    protocol: str  # "nmea" | "ubx" | "rtcm"
    raw: bytes
    pending: int = 0  # bytes from the packet's first byte to the end of the read that held it

    @property
    def ubx_id(self) -> tuple[int, int]:
        return self.raw[2], self.raw[3]

    @property
    def rtcm_type(self) -> int:
        return (self.raw[3] << 4) | (self.raw[4] >> 4) if len(self.raw) > 4 else 0


def ubx_checksum(body: bytes) -> bytes:
    a = b = 0
    for x in body:
        a = (a + x) & 0xFF
        b = (b + a) & 0xFF
    return bytes([a, b])


_CRC24_TABLE: list[int] = []


def crc24q(data: bytes) -> int:
    if not _CRC24_TABLE:
        for i in range(256):
            c = i << 16
            for _ in range(8):
                c <<= 1
                if c & 0x1000000:
                    c ^= 0x1864CFB
            _CRC24_TABLE.append(c & 0xFFFFFF)
    crc = 0
    for x in data:
        crc = ((crc << 8) & 0xFFFFFF) ^ _CRC24_TABLE[(crc >> 16) ^ x]
    return crc


def rtcm_frame(payload: bytes) -> bytes:
    """An RTCM3 transport frame: D3, 10-bit length, payload, CRC-24Q."""
    head = bytes([0xD3, (len(payload) >> 8) & 0x03, len(payload) & 0xFF]) + payload
    return head + crc24q(head).to_bytes(3, "big")


_SYNC = re.compile(rb"[$!\xb5\xd3]")  # the bytes a packet can start with


class StreamSplitter:
    """Incremental split of a receiver's byte stream into NMEA, UBX and RTCM3 packets."""

    def __init__(self) -> None:
        self._buf = bytearray()
        self.counts = {"bad_checksum": 0, "truncated": 0, "skipped_bytes": 0}
        self.by_protocol = {"nmea": 0, "ubx": 0, "rtcm": 0}
        self.errors: list[tuple[str, str]] = []  # (kind, what) of the last feed

    def feed(self, data: bytes) -> list[Packet]:
        buf = self._buf
        buf += data
        out: list[Packet] = []
        self.errors = []
        i, n = 0, len(buf)
        while i < n:
            b = buf[i]
            if b == 0x24 or b == 0x21:  # $ or !
                end = buf.find(b"\n", i, i + NMEA_MAX)
                nxt = buf.find(b"$", i + 1, end if end >= 0 else i + NMEA_MAX)
                if 0 <= nxt and (end < 0 or nxt < end):
                    self._bad("truncated", f"NMEA sentence cut off: {bytes(buf[i:nxt])[:40]!r}", nxt - i)
                    i = nxt
                    continue
                if end < 0:
                    if n - i < NMEA_MAX:
                        break
                    self._bad("truncated", "NMEA sentence without line end", 1)
                    i += 1
                    continue
                out.append(Packet("nmea", bytes(buf[i:end + 1]), n - i))
                self.by_protocol["nmea"] += 1
                i = end + 1
            elif b == 0xB5:
                if n - i < 6:
                    break
                if buf[i + 1] != 0x62:
                    self._skip(1)
                    i += 1
                    continue
                ln = buf[i + 4] | (buf[i + 5] << 8)
                if ln > UBX_MAX:
                    self._bad("truncated", f"UBX length {ln}", 1)
                    i += 1
                    continue
                if n - i < 8 + ln:
                    break
                frame = bytes(buf[i:i + 8 + ln])
                if ubx_checksum(frame[2:-2]) != frame[-2:]:
                    self._bad("bad_checksum", f"UBX {frame[2]:02X}-{frame[3]:02X} checksum", 1)
                    i += 1
                    continue
                out.append(Packet("ubx", frame, n - i))
                self.by_protocol["ubx"] += 1
                i += 8 + ln
            elif b == 0xD3:
                if n - i < 3:
                    break
                if buf[i + 1] & 0xFC:
                    self._skip(1)
                    i += 1
                    continue
                ln = ((buf[i + 1] & 0x03) << 8) | buf[i + 2]
                if n - i < 6 + ln:
                    break
                frame = bytes(buf[i:i + 6 + ln])
                if crc24q(frame[:-3]) != int.from_bytes(frame[-3:], "big"):
                    self._bad("bad_checksum", "RTCM3 CRC-24Q", 1)
                    i += 1
                    continue
                out.append(Packet("rtcm", frame, n - i))
                self.by_protocol["rtcm"] += 1
                i += 6 + ln
            else:
                # garbage: jump to the next byte that can start a packet (a search in C, not
                # a Python step per byte — random data would otherwise cost ~2.5 µs a byte)
                m = _SYNC.search(buf, i + 1)
                j = m.start() if m else n
                self._skip(j - i - buf.count(b"\r", i, j) - buf.count(b"\n", i, j))
                i = j
        del buf[:i]
        return out

    def _skip(self, n: int) -> None:
        self.counts["skipped_bytes"] += n

    def _bad(self, kind: str, what: str, skipped: int) -> None:
        self.counts[kind] += 1
        self.counts["skipped_bytes"] += skipped
        if len(self.errors) < 32:
            self.errors.append((kind, what))


# --------------------------------------------------------------------------- UBX messages


def parse_ubx(raw: bytes) -> Any | None:
    """pyubx2's parse of one checked frame; None if pyubx2 does not know it or rejects it."""
    from pyubx2 import UBXReader

    try:
        return UBXReader.parse(raw, validate=0)
    except Exception:  # pyubx2 raises several types on unknown/odd payloads
        return None


def quality_from_ubx(fix_type: int, gnss_fix_ok: int, diff: int, carr: int) -> FixQuality:
    if fix_type == 0 or not gnss_fix_ok and fix_type not in (1, 5):
        return FixQuality.NONE
    if fix_type == 1:
        return FixQuality.DEAD_RECKONING
    if fix_type == 5:
        return FixQuality.MANUAL  # time-only fix
    if carr == 2:
        return FixQuality.RTK_FIXED
    if carr == 1:
        return FixQuality.RTK_FLOAT
    return FixQuality.DGPS if diff else FixQuality.SINGLE


def fix_from_pvt(m: Any, *, stamp_ns: int, recv_ns: int, frame_id: str) -> GnssFix:
    q = quality_from_ubx(m.fixType, m.gnssFixOk, m.diffSoln, m.carrSoln)
    h, v = m.hAcc / 1000.0, m.vAcc / 1000.0
    utc = m.hour * 3600 + m.min * 60 + m.second + m.nano * 1e-9 if m.validTime else None
    return GnssFix(stamp_ns, recv_ns, frame_id, float(m.lat), float(m.lon), m.height / 1000.0,
                   quality=q, num_sats=int(m.numSV), hdop=math.nan,
                   # hAcc is the horizontal 1-σ estimate: shared by east and north
                   position_covariance=(h * h, 0.0, 0.0, 0.0, h * h, 0.0, 0.0, 0.0, v * v),
                   speed_mps=m.gSpeed / 1000.0, track_rad=track_to_yaw(float(m.headMot)),
                   utc_time_s=utc, device_time=int(m.iTOW) * 1_000_000)


def refine_with_hpposllh(fix: GnssFix, m: Any) -> GnssFix:
    """NAV-HPPOSLLH of the same epoch: lat/lon to 1e-9°, height to 0.1 mm."""
    if getattr(m, "invalidLlh", 0):
        return fix
    from dataclasses import replace

    # pyubx2 ≥ 1.2 already folds latHp/lonHp/heightHp into lat/lon/height; older ones do not
    lat = float(m.lat) + float(getattr(m, "latHp", 0.0))
    lon = float(m.lon) + float(getattr(m, "lonHp", 0.0))
    alt = (float(m.height) + float(getattr(m, "heightHp", 0.0))) / 1000.0
    return replace(fix, lat_deg=lat, lon_deg=lon, alt_m=alt)


def heading_from_relposned(m: Any, *, stamp_ns: int, recv_ns: int, frame_id: str) -> GnssHeading | None:
    """Moving-base heading: v1 reports relPosHeading; v0 (M8P) only the N/E baseline."""
    if not getattr(m, "relPosValid", 0):
        return None
    n = float(m.relPosN) + float(getattr(m, "relPosHPN", 0.0))
    e = float(m.relPosE) + float(getattr(m, "relPosHPE", 0.0))
    d = float(m.relPosD) + float(getattr(m, "relPosHPD", 0.0))
    if getattr(m, "version", 0) >= 1 and hasattr(m, "relPosHeading"):
        if not getattr(m, "relPosHeadingValid", 0):
            return None
        heading = float(m.relPosHeading)
        sigma = math.radians(float(m.accHeading))
        length = (float(m.relPosLength) + float(getattr(m, "relPosHPLength", 0.0))) / 100.0
    else:
        if n == 0 and e == 0:
            return None
        heading = math.degrees(math.atan2(e, n)) % 360.0
        sigma = None
        length = math.sqrt(n * n + e * e + d * d) / 100.0
    pitch = math.atan2(-d, math.hypot(n, e)) if (n or e) else None
    return GnssHeading(stamp_ns, recv_ns, frame_id, track_to_yaw(heading), pitch_rad=pitch,
                       yaw_sigma_rad=sigma, baseline_m=length, device_time=int(m.iTOW) * 1_000_000)


# --------------------------------------------------------------------------- encoders


def encode_nav_pvt(fix: GnssFix, *, itow_ms: int, date: tuple[int, int, int] = (2026, 1, 1)) -> bytes:
    """Pure encoder: a GnssFix as UBX NAV-PVT (92-byte payload, raw units)."""
    q = int(fix.quality)
    fix_type = {0: 0, 6: 1, 7: 5}.get(q, 3)
    carr = {4: 2, 5: 1}.get(q, 0)
    flags = (1 if q else 0) | ((1 if q in (2, 4, 5) else 0) << 1) | (carr << 6)
    utc = fix.utc_time_s or 0.0
    hh, rem = divmod(int(utc), 3600)
    mm, ss = divmod(rem, 60)
    nano = int(round((utc - int(utc)) * 1e9))
    cov = fix.position_covariance
    h_acc = int(math.sqrt(max(cov[0], cov[4])) * 1000) if cov else 50000
    v_acc = int(math.sqrt(cov[8]) * 1000) if cov and math.isfinite(cov[8]) else 50000
    spd = fix.speed_mps or 0.0
    trk = 0.0 if fix.track_rad is None else (90.0 - math.degrees(fix.track_rad)) % 360.0
    vel_n = int(round(spd * math.cos(math.radians(trk)) * 1000))
    vel_e = int(round(spd * math.sin(math.radians(trk)) * 1000))
    payload = struct.pack(
        "<IHBBBBBBIiBBBBiiiiIIiiiiiIIHBBBBBBihH",
        itow_ms & 0xFFFFFFFF, date[0], date[1], date[2], hh % 24, mm, ss, 0x07, 20, nano, fix_type,
        flags, 0xE0, fix.num_sats, int(round(fix.lon_deg * 1e7)), int(round(fix.lat_deg * 1e7)),
        int(round(fix.alt_m * 1000)), int(round(fix.alt_m * 1000)), h_acc, v_acc, vel_n, vel_e, 0,
        int(round(spd * 1000)), int(round(trk * 1e5)), 300, 100000,
        int(round((fix.hdop if math.isfinite(fix.hdop) else 0.99) * 100)), 0, 0, 0, 0, 0, 0, 0, 0, 0)
    return ubx_frame(0x01, 0x07, payload)


def encode_nav_relposned(heading: GnssHeading, *, itow_ms: int, baseline_m: float = 1.0) -> bytes:
    """Pure encoder: a GnssHeading as UBX NAV-RELPOSNED version 1 (64-byte payload)."""
    length = heading.baseline_m or baseline_m
    hdg = heading.heading_deg
    n_cm = length * math.cos(math.radians(hdg)) * 100
    e_cm = length * math.sin(math.radians(hdg)) * 100
    acc = int(round(math.degrees(heading.yaw_sigma_rad or math.radians(0.2)) * 1e5))
    flags = 0x1 | 0x2 | 0x4 | (2 << 3) | 0x20 | 0x100  # fixOK diff valid carrSoln=fixed moving hdgValid
    payload = struct.pack(
        "<BBHIiiiiiIbbbbIIIIIII", 1, 0, 0, itow_ms & 0xFFFFFFFF, int(round(n_cm)), int(round(e_cm)), 0,
        int(round(length * 100)), int(round(hdg * 1e5)), 0, 0, 0, 0, 0, 10, 10, 10, 10, acc, 0, flags)
    return ubx_frame(0x01, 0x3C, payload)


def ubx_frame(cls: int, mid: int, payload: bytes) -> bytes:
    body = bytes([cls, mid]) + struct.pack("<H", len(payload)) + payload
    return b"\xb5\x62" + body + ubx_checksum(body)
