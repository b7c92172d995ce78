"""`agrihil decode {nmea,ubx,scip,xbus} FILE|-|--port URL`: decode a raw capture (a file,
standard input or a live port), one line per message.

NMEA and UBX files are a receiver's byte stream as saved (mixed NMEA/UBX/RTCM3 is fine);
SCIP and Xbus files are the device's replies as saved. With ``--json`` every line is one JSON
object (GNSS: ``fix``, ``velocity``, ``heading``, ``gst``; a bad sentence gives
``{"kind":"error","reason":...}`` and decoding goes on); without it, the same as short text.

Errors are counted, and only the first ``--errors N`` (default 5) are shown — a file of
garbage would otherwise print one line per bad sentence. Text output escapes anything that
is not printable ASCII, so a capture's binary never reaches the terminal raw. The last line
(stderr) counts what was decoded, the errors and the bytes skipped; a file from which nothing
decoded exits with code 1.
"""

from __future__ import annotations

import json
import math
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import typer

from agrihil.commands.decode_input import read_input

app = typer.Typer(help="Decode raw device captures (NMEA, UBX, SCIP 2.0, Xbus) into messages.",
                  no_args_is_help=True)

CHUNK = 4096


def _clean(v: Any) -> Any:
    if isinstance(v, float):
        return None if not math.isfinite(v) else round(v, 10)
    if isinstance(v, (list, tuple)):
        return [_clean(x) for x in v]
    if isinstance(v, dict):
        return {k: _clean(x) for k, x in v.items()}
    return v


def _text(v: Any) -> str:
    """A value for a text line: strings with control bytes and non-ASCII escaped."""
    return ascii(v)[1:-1] if isinstance(v, str) else str(v)


def _emit(objs: Iterator[dict[str, Any]], as_json: bool, file: Path, max_errors: int,
          stats: dict[str, int]) -> None:
    counts: dict[str, int] = {}
    lines = []
    for o in objs:
        counts[o["kind"]] = counts.get(o["kind"], 0) + 1
        if o["kind"] == "error" and counts["error"] > max_errors:
            continue
        o = _clean(o)
        if as_json:
            lines.append(json.dumps(o, separators=(",", ":")))
        else:
            kind = o.pop("kind")
            lines.append(f"{kind:9s} " + " ".join(f"{k}={_text(v)}" for k, v in o.items()
                                                  if v is not None))
        if len(lines) >= 256:  # one write per batch: a line per call costs more than decoding
            typer.echo("\n".join(lines))
            lines = []
    if lines:
        typer.echo("\n".join(lines))
    errors = counts.pop("error", 0)
    decoded = sum(counts.values())
    summary = ", ".join(f"{k}={v}" for k, v in sorted(counts.items())) or "nothing"
    if errors:
        summary += f"; {errors} error(s)" + (f", first {max_errors} shown" if errors > max_errors
                                             else "")
    if stats.get("skipped_bytes"):
        summary += f"; {stats['skipped_bytes']} byte(s) skipped"
    typer.echo(f"decoded: {summary}", err=True)
    if decoded == 0:
        typer.echo(f"error: nothing decoded from {file} ({stats.get('bytes', 0)} bytes) — is it "
                   "the right format?", err=True)
        raise typer.Exit(1)


def _count(stats: dict[str, int] | None, data: bytes, counts: dict[str, int]) -> None:
    if stats is not None:
        stats.update(bytes=len(data), skipped_bytes=counts.get("skipped_bytes", 0))


def _splitter_errors(sp: Any) -> Iterator[dict[str, Any]]:
    for kind, what in sp.errors:
        if kind != "skipped_bytes":
            yield {"kind": "error", "reason": f"{kind.replace('_', ' ')}: {what}"}


# --------------------------------------------------------------------------- GNSS


def nmea_objects(data: bytes, stats: dict[str, int] | None = None) -> Iterator[dict[str, Any]]:
    from agrihil.drivers.gnss import nmea, ubx

    sp = ubx.StreamSplitter()
    utc = None  # HDT, THS and VTG carry no time: they belong to the epoch last named
    for i in range(0, len(data), CHUNK):
        for p in sp.feed(data[i:i + CHUNK]):
            if p.protocol != "nmea":
                continue
            s = nmea.parse(p.raw)
            if isinstance(s, nmea.NmeaError):
                yield {"kind": "error", "reason": s.reason, "sentence": s.sentence}
            elif s is not None and (o := nmea.as_json(s)) is not None:
                if o.get("utc") is not None:
                    utc = o["utc"]
                elif "utc" in o:
                    o["utc"] = utc
                yield o
        yield from (e for e in _splitter_errors(sp) if "NMEA" in e["reason"])
    _count(stats, data, sp.counts)


def ubx_objects(data: bytes, stats: dict[str, int] | None = None) -> Iterator[dict[str, Any]]:
    from agrihil.drivers.gnss import ubx

    sp = ubx.StreamSplitter()
    for i in range(0, len(data), CHUNK):
        for p in sp.feed(data[i:i + CHUNK]):
            if p.protocol == "rtcm":
                yield {"kind": "rtcm", "type": p.rtcm_type, "bytes": len(p.raw)}
                continue
            if p.protocol != "ubx":
                continue
            m = ubx.parse_ubx(p.raw)
            if m is None:
                yield {"kind": "error", "reason": f"UBX {p.raw[2]:02X}-{p.raw[3]:02X}: payload not understood"}
                continue
            try:
                yield from _ubx_message(m)
            except (AttributeError, TypeError, ValueError) as exc:
                yield {"kind": "error", "reason": f"UBX {m.identity}: {exc}"}
        yield from (e for e in _splitter_errors(sp) if "NMEA" not in e["reason"])
    _count(stats, data, sp.counts)


def _ubx_message(m: Any) -> Iterator[dict[str, Any]]:
    """The decode lines of one parsed UBX message (may raise on a payload missing fields)."""
    from agrihil.drivers.gnss import nmea, ubx

    ident = m.identity
    if ident == "NAV-PVT":
        f = ubx.fix_from_pvt(m, stamp_ns=0, recv_ns=0, frame_id="gnss")
        utc = nmea.format_utc(f.utc_time_s)
        yield {"kind": "fix", "utc": utc, "lat": f.lat_deg, "lon": f.lon_deg, "alt_m": f.alt_m,
               "quality": int(f.quality), "sats": f.num_sats, "hdop": None, "itow_ms": int(m.iTOW)}
        yield {"kind": "velocity", "utc": utc, "speed_mps": f.speed_mps, "track_deg": float(m.headMot)}
    elif ident == "NAV-HPPOSLLH":
        yield {"kind": "fix_hp", "lat": float(m.lat), "lon": float(m.lon),
               "alt_m": float(m.height) / 1000.0, "itow_ms": int(m.iTOW)}
    elif ident == "NAV-RELPOSNED":
        h = ubx.heading_from_relposned(m, stamp_ns=0, recv_ns=0, frame_id="gnss")
        yield {"kind": "heading", "utc": None,
               "heading_deg": None if h is None else h.heading_deg,
               "baseline_m": None if h is None else h.baseline_m, "itow_ms": int(m.iTOW)}
    else:
        yield {"kind": "ubx", "id": ident}


# --------------------------------------------------------------------------- devices


def scip_objects(data: bytes, stats: dict[str, int] | None = None) -> Iterator[dict[str, Any]]:
    from agrihil.drivers.hokuyo import scip

    dec = scip.ScipDecoder()
    last = dict(dec.counts)
    for i in range(0, len(data), CHUNK):
        for r in dec.feed(data[i:i + CHUNK]):
            s = scip.decode_scan(r)
            if s is not None:
                yield {"kind": "scan", "command": s.request.command, "status": r.status,
                       "timestamp_ms": s.timestamp_ms, "first_step": s.request.first,
                       "last_step": s.request.last, "cluster": s.request.cluster,
                       "count": len(s.ranges_mm), "ranges_mm": s.ranges_mm.tolist(),
                       **({"intensities": s.intensities.tolist()} if s.intensities is not None else {})}
            elif r.command in ("VV", "PP", "II"):
                yield {"kind": "info", "command": r.command, "fields": scip.parse_info(r)}
            else:
                yield {"kind": "reply", "echo": r.echo.decode("ascii", "replace"), "status": r.status}
        for k in ("bad_checksum", "truncated"):
            if dec.counts[k] > last[k]:
                yield {"kind": "error", "reason": f"{dec.counts[k] - last[k]} {k.replace('_', ' ')} "
                                                  f"reply(s) near byte {i}"}
        if dec.counts["bad_block"] > last["bad_block"]:
            yield {"kind": "error", "reason": f"{dec.counts['bad_block'] - last['bad_block']} bad "
                                              f"data line(s) near byte {i}: their steps read 0"}
        last = dict(dec.counts)
    _count(stats, data, dec.counts)


def xbus_objects(data: bytes, stats: dict[str, int] | None = None) -> Iterator[dict[str, Any]]:
    from agrihil.drivers.xsens import xbus

    names = {v: k for k, v in vars(xbus.MID).items() if not k.startswith("_")}
    dec = xbus.XbusDecoder()
    last = dict(dec.counts)
    for i in range(0, len(data), CHUNK):
        for f in dec.feed(data[i:i + CHUNK]):
            if f.mid == xbus.MID.MTDATA2:
                d = xbus.decode_mtdata2(f.payload)
                imu = xbus.to_imu_sample(d, stamp_ns=0, recv_ns=0, frame_id="imu")
                o: dict[str, Any] = {"kind": "imu", **d.values}
                if d.frames:
                    o["frames"] = d.frames
                o["orientation_enu_xyzw"] = imu.orientation
                if d.bad_items:
                    o["bad_items"] = d.bad_items
                yield o
            else:
                yield {"kind": "message", "mid": f"0x{f.mid:02X}", "name": names.get(f.mid, "?").lower(),
                       "payload_hex": f.payload.hex(" ")}
        for k in ("bad_checksum", "truncated"):
            if dec.counts[k] > last[k]:
                yield {"kind": "error", "reason": f"{dec.counts[k] - last[k]} {k.replace('_', ' ')} "
                                                  f"frame(s) near byte {i}"}
        last = dict(dec.counts)
    _count(stats, data, dec.counts)


_FILE = typer.Argument(None, help="Raw capture file, or - for standard input", exists=False)
_JSON = typer.Option(False, "--json", help="One JSON object per line instead of text.")
_PORT = typer.Option(None, "--port", help="Decode a live port instead: "
                     "serial:///dev/ttyUSB0?baudrate=115200, tcp://host:port")
_SECONDS = typer.Option(5.0, "--seconds", help="How long to listen to --port")
_ERRORS = typer.Option(5, "--errors", min=0, help="Show the first N errors (all are counted).")


def _decode(objects: Any, file: Path | None, port: str | None, seconds: float, as_json: bool,
            max_errors: int) -> None:
    stats: dict[str, int] = {}
    _emit(objects(read_input(file, port, seconds), stats), as_json, file or port, max_errors,
          stats)


@app.command("nmea")
def nmea_cmd(file: Path | None = _FILE, as_json: bool = _JSON, port: str | None = _PORT,
             seconds: float = _SECONDS, max_errors: int = _ERRORS) -> None:
    """NMEA 0183 sentences of a GNSS byte stream: fixes, velocity, heading, GST; bad ones as errors."""
    _decode(nmea_objects, file, port, seconds, as_json, max_errors)


@app.command("ubx")
def ubx_cmd(file: Path | None = _FILE, as_json: bool = _JSON, port: str | None = _PORT,
            seconds: float = _SECONDS, max_errors: int = _ERRORS) -> None:
    """u-blox UBX (NAV-PVT, NAV-HPPOSLLH, NAV-RELPOSNED, others by name) and RTCM3 frames."""
    _decode(ubx_objects, file, port, seconds, as_json, max_errors)


@app.command("scip")
def scip_cmd(file: Path | None = _FILE, as_json: bool = _JSON, port: str | None = _PORT,
             seconds: float = _SECONDS, max_errors: int = _ERRORS) -> None:
    """Hokuyo SCIP 2.0 replies: scans (ranges in mm), VV/PP/II fields, other replies."""
    _decode(scip_objects, file, port, seconds, as_json, max_errors)


@app.command("xbus")
def xbus_cmd(file: Path | None = _FILE, as_json: bool = _JSON, port: str | None = _PORT,
             seconds: float = _SECONDS, max_errors: int = _ERRORS) -> None:
    """Xsens Xbus frames: MTData2 packets with every item, other messages by MID."""
    _decode(xbus_objects, file, port, seconds, as_json, max_errors)
