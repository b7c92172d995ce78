"""NMEA 0183 codec: checksum, any talker ID, GGA RMC VTG GST HDT THS GSA ZDA and $PASHR, plus
the encoders an emulator (or a bag re-encoder) needs for GGA RMC VTG GST HDT ZDA.

Written by hand rather than on pynmea2 for two reasons: the driver must never raise on a bad
sentence (it returns an :class:`NmeaError` naming the field), and converting every field of a
sentence costs about what pynmea2 needs just to split one, ~4× less than pynmea2 reading all
of its fields (``benchmarks/bench_serial.py`` measures both on gpsd's logs). Empty fields are ``None``,
never 0, so "no heading" and "heading 0°" stay different.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

from agrihil.messages import GnssFix, GnssHeading

# --------------------------------------------------------------------------- primitives


def checksum(body: bytes) -> int:
    """XOR of the bytes between ``$`` and ``*``."""
    c = 0
    for b in body:
        c ^= b
    return c


def with_checksum(body: str) -> bytes:
    """``$<body>*HH\\r\\n`` for a body without ``$``."""
    raw = body.encode("ascii")
    return b"$" + raw + f"*{checksum(raw):02X}\r\n".encode()


@dataclass(frozen=True, slots=True)
class NmeaError:
    """A sentence that could not be used, with the reason (``field: expected ...``)."""

    sentence: str
    reason: str
    kind: str = "bad_field"  # bad_checksum | bad_field | unsupported


def _f(v: str) -> float | None:
    if not v:
        return None
    x = float(v)
    if "_" in v or not math.isfinite(x):  # Python's float() takes "nan", "inf" and "1_0"
        raise ValueError(f"{v!r} is not a decimal number")
    return x


def _i(v: str) -> int | None:
    if not v:
        return None
    if not v.lstrip("-").isdigit():
        raise ValueError(f"{v!r} is not an integer")
    return int(v)


def _time(v: str) -> float | None:
    """hhmmss[.sss] → seconds since midnight."""
    if not v:
        return None
    if len(v) < 6 or not v[:6].isdigit():
        raise ValueError(f"time {v!r} is not hhmmss.ss")
    h, m, s = int(v[:2]), int(v[2:4]), _f(v[4:]) or 0.0
    if h > 23 or m > 59 or s >= 61:
        raise ValueError(f"time {v!r} out of range")
    return h * 3600 + m * 60 + s


def _latlon(v: str, hemi: str, deg_digits: int) -> float | None:
    """(d)ddmm.mmmm + hemisphere → signed degrees."""
    if not v:
        return None
    if len(v) < deg_digits + 2:
        raise ValueError(f"coordinate {v!r} is not {'d' * deg_digits}mm.mmm")
    if not v[:deg_digits].isdigit():
        raise ValueError(f"coordinate {v!r} does not start with {deg_digits} digits of degrees")
    deg = int(v[:deg_digits])
    minutes = _f(v[deg_digits:]) or 0.0
    if minutes >= 60:
        raise ValueError(f"coordinate {v!r} has {minutes} minutes")
    val = deg + minutes / 60.0
    if hemi in ("S", "W"):
        val = -val
    elif hemi not in ("N", "E"):
        raise ValueError(f"hemisphere {hemi!r} is not N/S/E/W")
    return val


def format_time(t: float | None) -> str:
    if t is None:
        return ""
    t %= 86400.0
    h = int(t // 3600)
    m = int((t % 3600) // 60)
    s = t - h * 3600 - m * 60
    return f"{h:02d}{m:02d}{s:05.2f}" if s < 59.995 else f"{h:02d}{m:02d}59.99"


def format_utc(t: float | None) -> str | None:
    """HH:MM:SS.sss for reports."""
    if t is None:
        return None
    h, rem = divmod(t, 3600)
    m, s = divmod(rem, 60)
    return f"{int(h):02d}:{int(m):02d}:{s:06.3f}"


def _fmt_ddmm(value: float, deg_digits: int, pos: str, neg: str,
              decimals: int = 7) -> tuple[str, str]:
    """NMEA (d)ddmm.mmmmmmm and its hemisphere letter; minutes that round to 60 carry over."""
    a = abs(value)
    d = int(a)
    m = round((a - d) * 60, decimals)
    if m >= 60:
        d, m = d + 1, 0.0
    return f"{d:0{deg_digits}d}{m:0{3 + decimals}.{decimals}f}", pos if value >= 0 else neg


def _fmt_lat(lat: float, decimals: int = 7) -> tuple[str, str]:
    return _fmt_ddmm(lat, 2, "N", "S", decimals)


def _fmt_lon(lon: float, decimals: int = 7) -> tuple[str, str]:
    return _fmt_ddmm(lon, 3, "E", "W", decimals)


# --------------------------------------------------------------------------- sentences


@dataclass(frozen=True, slots=True)
class Gga:
    talker: str
    utc: float | None
    lat: float | None
    lon: float | None
    quality: int
    num_sats: int | None
    hdop: float | None
    alt_msl: float | None
    geoid_sep: float | None
    age: float | None
    station: int | None


@dataclass(frozen=True, slots=True)
class Rmc:
    talker: str
    utc: float | None
    valid: bool
    lat: float | None
    lon: float | None
    speed_knots: float | None
    track_deg: float | None
    date: str | None  # ddmmyy
    mode: str | None


@dataclass(frozen=True, slots=True)
class Vtg:
    talker: str
    track_deg: float | None
    speed_knots: float | None
    speed_kmh: float | None
    mode: str | None


@dataclass(frozen=True, slots=True)
class Gst:
    talker: str
    utc: float | None
    rms: float | None
    semi_major: float | None
    semi_minor: float | None
    orientation_deg: float | None
    sigma_lat: float | None
    sigma_lon: float | None
    sigma_alt: float | None


@dataclass(frozen=True, slots=True)
class Hdt:
    talker: str
    heading_deg: float | None


@dataclass(frozen=True, slots=True)
class Ths:
    talker: str
    heading_deg: float | None
    mode: str  # A autonomous, E estimated, M manual, S simulator, V not valid


@dataclass(frozen=True, slots=True)
class Gsa:
    talker: str
    mode: str
    fix_type: int | None
    prns: tuple[int, ...]
    pdop: float | None
    hdop: float | None
    vdop: float | None


@dataclass(frozen=True, slots=True)
class Zda:
    talker: str
    utc: float | None
    day: int | None
    month: int | None
    year: int | None


@dataclass(frozen=True, slots=True)
class Pashr:
    utc: float | None
    heading_deg: float | None
    roll_deg: float | None
    pitch_deg: float | None
    heave_m: float | None
    sigma_roll_deg: float | None
    sigma_pitch_deg: float | None
    sigma_heading_deg: float | None
    quality: int | None


Sentence = Gga | Rmc | Vtg | Gst | Hdt | Ths | Gsa | Zda | Pashr


def _gga(t: str, f: list[str]) -> Gga:
    q = _i(f[5]) if len(f) > 5 else None
    if q is not None and not 0 <= q <= 8:
        raise ValueError(f"fix quality {q} is not 0..8")
    return Gga(t, _time(f[0]), _latlon(f[1], f[2], 2), _latlon(f[3], f[4], 3), q or 0,
               _i(f[6]), _f(f[7]), _f(f[8]), _f(f[10]) if len(f) > 10 else None,
               _f(f[12]) if len(f) > 12 else None,
               _i(f[13]) if len(f) > 13 and f[13].isdigit() else None)


def _rmc(t: str, f: list[str]) -> Rmc:
    return Rmc(t, _time(f[0]), f[1] == "A", _latlon(f[2], f[3], 2), _latlon(f[4], f[5], 3),
               _f(f[6]), _f(f[7]), f[8] or None, f[11] if len(f) > 11 and f[11] else None)


def _vtg(t: str, f: list[str]) -> Vtg:
    def at(i: int) -> str:
        return f[i] if len(f) > i else ""

    if at(1) == "T" or at(3) == "M" or at(5) == "N":  # NMEA 2.3+: values followed by unit letters
        return Vtg(t, _f(at(0)), _f(at(4)), _f(at(6)), at(8) or None)
    # NMEA 2.x legacy form without unit letters: track, mag, knots, km/h
    return Vtg(t, _f(at(0)), _f(at(2)), _f(at(3)), None)


def _sigma(v: str, name: str) -> float | None:
    """A GST standard deviation (m) whose square, the covariance, is a finite float."""
    x = _f(v)
    if x is not None and not math.isfinite(x * x):  # 1.4e154 parses, its square is inf
        raise ValueError(f"{name} {v!r} m: its square overflows")
    return x


def _gst(t: str, f: list[str]) -> Gst:
    return Gst(t, _time(f[0]), _f(f[1]), _f(f[2]), _f(f[3]), _f(f[4]), _sigma(f[5], "sigma_lat"),
               _sigma(f[6], "sigma_lon"), _sigma(f[7], "sigma_alt"))


def _gsa(t: str, f: list[str]) -> Gsa:
    prns = tuple(int(p) for p in f[2:14] if p)
    return Gsa(t, f[0], _i(f[1]), prns, _f(f[14]), _f(f[15]), _f(f[16].split("*")[0]) if len(f) > 16 else None)


def _zda(t: str, f: list[str]) -> Zda:
    return Zda(t, _time(f[0]), _i(f[1]), _i(f[2]), _i(f[3]))


def _pashr(f: list[str]) -> Pashr:
    return Pashr(_time(f[0]), _f(f[1]), _f(f[3]), _f(f[4]), _f(f[5]), _f(f[6]), _f(f[7]), _f(f[8]),
                 _i(f[9]) if len(f) > 9 else None)


_MIN_FIELDS = {"GGA": 9, "RMC": 9, "VTG": 4, "GST": 8, "HDT": 1, "THS": 2, "GSA": 17, "ZDA": 4}
USED_TYPES = frozenset(_MIN_FIELDS) | {"PASHR"}  # the sentence types parse() decodes


def parse(line: bytes | str) -> Sentence | NmeaError | None:
    """One sentence (``$...*HH``, CR/LF optional) → a sentence object, an NmeaError, or None for
    a valid sentence of a type this stack does not use (GSV, GLL, ...)."""
    if isinstance(line, str):
        line = line.encode("ascii", "replace")
    text = line.strip()
    shown = text[:100].decode("ascii", "replace")
    if len(text) < 6 or text[0] not in (0x24, 0x21):  # $ or !
        return NmeaError(shown, "sentence: expected '$' and a talker+type", "bad_field")
    star = text.rfind(b"*")
    if star >= 0:
        body = text[1:star]
        cs = text[star + 1:star + 3]
        try:
            ok = int(cs, 16) == checksum(body)
        except ValueError:
            ok = False
        if not ok:
            return NmeaError(shown, f"checksum: got {cs.decode('ascii', 'replace')!r}, "
                                    f"expected {checksum(body):02X}", "bad_checksum")
    else:
        body = text[1:]  # some receivers omit the checksum; accepted as the spec allows
    try:
        s = body.decode("ascii")
    except UnicodeDecodeError:
        return NmeaError(shown, "sentence: non-ASCII bytes", "bad_field")
    parts = s.split(",")
    head, fields = parts[0], parts[1:]
    if head == "PASHR":
        if not fields or not fields[0][:6].isdigit():
            return None  # other $PASHR subtypes (LTN, POS, ...) are not attitude
        kind, talker = "PASHR", "P"
    elif len(head) == 5 and head[0] != "P":
        talker, kind = head[:2], head[2:]
    else:
        return None
    need = _MIN_FIELDS.get(kind, 10 if kind == "PASHR" else None)
    if need is None:
        return None
    if len(fields) < need:
        return NmeaError(shown, f"{kind}: {len(fields)} fields, expected at least {need}")
    try:
        if kind == "GGA":
            return _gga(talker, fields)
        if kind == "RMC":
            return _rmc(talker, fields)
        if kind == "VTG":
            return _vtg(talker, fields)
        if kind == "GST":
            return _gst(talker, fields)
        if kind == "HDT":
            return Hdt(talker, _f(fields[0]))
        if kind == "THS":
            return Ths(talker, _f(fields[0]), fields[1] or "V")
        if kind == "GSA":
            return _gsa(talker, fields)
        if kind == "ZDA":
            return _zda(talker, fields)
        return _pashr(fields)
    except (ValueError, IndexError) as exc:
        return NmeaError(shown, f"{kind}: {exc}")


# --------------------------------------------------------------------------- to messages

KNOT_MPS = 1852.0 / 3600.0


def track_to_yaw(track_deg: float) -> float:
    """Course/heading clockwise from north (degrees) → ENU yaw counter-clockwise from east (rad),
    wrapped to (−π, π]."""
    yaw = math.radians(90.0 - track_deg)
    return math.atan2(math.sin(yaw), math.cos(yaw))


def gst_covariance(g: Gst) -> tuple[float, ...] | None:
    """ENU 3×3 covariance (m²) from GST σ: σ_lon is east, σ_lat north, σ_alt up."""
    if g.sigma_lat is None or g.sigma_lon is None:
        return None
    up = g.sigma_alt if g.sigma_alt is not None else math.nan
    # products, not ** 2: a float power raises OverflowError where a product gives inf
    return (g.sigma_lon * g.sigma_lon, 0.0, 0.0, 0.0, g.sigma_lat * g.sigma_lat, 0.0, 0.0, 0.0,
            up * up)


def heading_message(s: Hdt | Ths | Pashr, *, stamp_ns: int, recv_ns: int, frame_id: str,
                    utc: float | None = None) -> GnssHeading | None:
    if s.heading_deg is None or (isinstance(s, Ths) and s.mode == "V"):
        return None
    if isinstance(s, Pashr):
        return GnssHeading(stamp_ns, recv_ns, frame_id, track_to_yaw(s.heading_deg),
                           pitch_rad=None if s.pitch_deg is None else math.radians(s.pitch_deg),
                           roll_rad=None if s.roll_deg is None else math.radians(s.roll_deg),
                           yaw_sigma_rad=None if s.sigma_heading_deg is None
                           else math.radians(s.sigma_heading_deg), utc_time_s=s.utc)
    return GnssHeading(stamp_ns, recv_ns, frame_id, track_to_yaw(s.heading_deg), utc_time_s=utc)


# --------------------------------------------------------------------------- encoders


def encode_gga(fix: GnssFix, talker: str = "GN", geoid_sep_m: float = 0.0) -> bytes:
    q = int(fix.quality)
    if not (math.isfinite(fix.lat_deg) and math.isfinite(fix.lon_deg)):
        q = 0  # no position to send: a receiver says "no fix", it does not send garbage
    lat, ns = _fmt_lat(fix.lat_deg) if q else ("", "")
    lon, ew = _fmt_lon(fix.lon_deg) if q else ("", "")
    hdop = "" if math.isnan(fix.hdop) else f"{fix.hdop:.2f}"
    alt = "" if q == 0 or math.isnan(fix.alt_m) else f"{fix.alt_m - geoid_sep_m:.3f}"
    sep = "" if q == 0 else f"{geoid_sep_m:.3f}"
    age = "" if fix.age_of_corrections_s is None else f"{fix.age_of_corrections_s:.1f}"
    station = "" if fix.station_id is None else f"{fix.station_id:04d}"
    return with_checksum(f"{talker}GGA,{format_time(fix.utc_time_s)},{lat},{ns},{lon},{ew},{q},"
                         f"{fix.num_sats:02d},{hdop},{alt},{'M' if alt else ''},{sep},"
                         f"{'M' if sep else ''},{age},{station}")


def encode_rmc(fix: GnssFix, date_ddmmyy: str, talker: str = "GN") -> bytes:
    valid = int(fix.quality) != 0 and math.isfinite(fix.lat_deg) and math.isfinite(fix.lon_deg)
    lat, ns = _fmt_lat(fix.lat_deg) if valid else ("", "")
    lon, ew = _fmt_lon(fix.lon_deg) if valid else ("", "")
    spd = "" if fix.speed_mps is None else f"{fix.speed_mps / KNOT_MPS:.3f}"
    trk = "" if fix.track_rad is None else f"{(90.0 - math.degrees(fix.track_rad)) % 360.0:.2f}"
    mode = {0: "N", 1: "A", 2: "D", 4: "R", 5: "F", 6: "E", 7: "M", 8: "S"}.get(int(fix.quality), "A")
    return with_checksum(f"{talker}RMC,{format_time(fix.utc_time_s)},{'A' if valid else 'V'},{lat},"
                         f"{ns},{lon},{ew},{spd},{trk},{date_ddmmyy},,,{mode}")


def encode_vtg(fix: GnssFix, talker: str = "GN") -> bytes:
    spd = fix.speed_mps
    trk = "" if fix.track_rad is None else f"{(90.0 - math.degrees(fix.track_rad)) % 360.0:.2f}"
    kn = "" if spd is None else f"{spd / KNOT_MPS:.3f}"
    kmh = "" if spd is None else f"{spd * 3.6:.3f}"
    return with_checksum(f"{talker}VTG,{trk},T,,M,{kn},N,{kmh},K,{'A' if fix.quality else 'N'}")


def encode_gst(fix: GnssFix, talker: str = "GN") -> bytes:
    cov = fix.position_covariance
    if cov is None:
        return b""
    se, sn, su = (math.sqrt(max(0.0, cov[i])) for i in (0, 4, 8))
    rms = math.sqrt((se * se + sn * sn) / 2)
    return with_checksum(f"{talker}GST,{format_time(fix.utc_time_s)},{rms:.3f},{max(se, sn):.3f},"
                         f"{min(se, sn):.3f},0.0,{sn:.3f},{se:.3f},{su:.3f}")


def encode_hdt(heading: GnssHeading, talker: str = "GN") -> bytes:
    return with_checksum(f"{talker}HDT,{heading.heading_deg:.3f},T")


def encode_zda(utc_s: float, day: int, month: int, year: int, talker: str = "GN") -> bytes:
    return with_checksum(f"{talker}ZDA,{format_time(utc_s)},{day:02d},{month:02d},{year:04d},00,00")


def encode_fix(fix: GnssFix, heading: GnssHeading | None = None, *, date_ddmmyy: str = "010126",
               talker: str = "GN", sentences: tuple[str, ...] = ("RMC", "GGA", "GST", "HDT")) -> bytes:
    """Pure encoder for replay/re-encoding: one epoch as NMEA sentences in the given order."""
    out = b""
    for s in sentences:
        if s == "GGA":
            out += encode_gga(fix, talker)
        elif s == "RMC":
            out += encode_rmc(fix, date_ddmmyy, talker)
        elif s == "VTG":
            out += encode_vtg(fix, talker)
        elif s == "GST":
            out += encode_gst(fix, talker)
        elif s == "HDT" and heading is not None:
            out += encode_hdt(heading, talker)
    return out


def as_json(s: Sentence) -> dict[str, Any] | None:
    """The ``agrihil decode nmea`` line of a sentence (None for sentences it does not print)."""
    if isinstance(s, Gga):
        if s.lat is None or s.lon is None:
            return {"kind": "fix", "utc": format_utc(s.utc), "lat": None, "lon": None,
                    "alt_m": None, "quality": s.quality, "sats": s.num_sats, "hdop": s.hdop}
        alt = None if s.alt_msl is None else s.alt_msl
        return {"kind": "fix", "utc": format_utc(s.utc), "lat": s.lat, "lon": s.lon, "alt_m": alt,
                "quality": s.quality, "sats": s.num_sats, "hdop": s.hdop,
                "geoid_sep_m": s.geoid_sep, "age_s": s.age, "station": s.station}
    if isinstance(s, Rmc):
        return {"kind": "velocity", "utc": format_utc(s.utc),
                "speed_mps": None if s.speed_knots is None else s.speed_knots * KNOT_MPS,
                "track_deg": s.track_deg, "valid": s.valid}
    if isinstance(s, Vtg):
        spd = s.speed_knots * KNOT_MPS if s.speed_knots is not None else (
            s.speed_kmh / 3.6 if s.speed_kmh is not None else None)
        return {"kind": "velocity", "utc": None, "speed_mps": spd, "track_deg": s.track_deg}
    if isinstance(s, (Hdt, Ths)):
        return {"kind": "heading", "utc": None, "heading_deg": s.heading_deg,
                **({"mode": s.mode} if isinstance(s, Ths) else {})}
    if isinstance(s, Pashr):
        return {"kind": "heading", "utc": format_utc(s.utc), "heading_deg": s.heading_deg,
                "roll_deg": s.roll_deg, "pitch_deg": s.pitch_deg}
    if isinstance(s, Gst):
        return {"kind": "gst", "utc": format_utc(s.utc), "lat_sigma_m": s.sigma_lat,
                "lon_sigma_m": s.sigma_lon, "alt_sigma_m": s.sigma_alt}
    if isinstance(s, Zda):
        return {"kind": "time", "utc": format_utc(s.utc), "day": s.day, "month": s.month, "year": s.year}
    if isinstance(s, Gsa):
        return {"kind": "dop", "fix_type": s.fix_type, "pdop": s.pdop, "hdop": s.hdop, "vdop": s.vdop}
    return None
