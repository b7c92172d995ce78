"""`agrihil ntrip check ntrip://user:pass@host:port/MOUNT`: is the RTK correction link good?

Fetches the caster's sourcetable (``GET /``: is the mountpoint listed, its format, does it
want our GGA), then connects to the mountpoint with the stack's own ``NtripClient`` — the
same request, GGA upload and reconnects as on the vehicle — for ``--seconds`` and counts the
RTCM3 messages by type (1005 station, 1074/1077/1084/1087/… MSM observations, 1230 biases)
with their rates. The password is never printed: every URL shown is ``redact``-ed, and a
caster's refusal is reported by its status line only.
"""

from __future__ import annotations

import socket
import sys
import time
from collections import Counter
from typing import Any

import typer

from agrihil.errors import UserError

app = typer.Typer(help="NTRIP corrections: check a caster and mountpoint.", no_args_is_help=True)

SOURCETABLE_TIMEOUT_S = 5.0


def _gga(lat_lon: str | None) -> bytes | None:
    """A GGA at ``LAT,LON`` (degrees) for VRS mountpoints, stamped with the current UTC."""
    if lat_lon is None:
        return None
    from agrihil.drivers.gnss import nmea
    from agrihil.messages import FixQuality, GnssFix

    try:
        lat, lon = (float(v) for v in lat_lon.split(","))
    except ValueError:
        raise UserError(f"--gga {lat_lon!r}: expected LAT,LON in degrees, e.g. 48.117,11.517") from None
    utc = time.gmtime()
    return nmea.encode_gga(GnssFix(0, 0, "gnss", lat, lon, 0.0, FixQuality.SINGLE, 10, 1.0,
                                   utc_time_s=utc.tm_hour * 3600 + utc.tm_min * 60 + utc.tm_sec))


def fetch_sourcetable(options: Any) -> tuple[str, list[list[str]]]:
    """(status line, STR records) of the caster; the status alone when it refuses."""
    from agrihil.drivers.gnss.ntrip import ChunkedDecoder, build_request

    addr, request = build_request(options, mount="")
    with socket.create_connection(addr, timeout=SOURCETABLE_TIMEOUT_S) as sock:
        sock.sendall(request)
        data = b""
        while b"ENDSOURCETABLE" not in data:
            try:
                part = sock.recv(65536)
            except TimeoutError:
                break
            if not part:
                break
            data += part
    head, _, body = data.partition(b"\r\n\r\n")
    status = head.split(b"\r\n", 1)[0].decode("latin-1")
    if b"transfer-encoding: chunked" in head.lower():
        body = ChunkedDecoder().feed(body)
    records = [line.split(";") for line in body.decode("latin-1").splitlines() if line.startswith("STR;")]
    return status, records


def _listen(options: Any, gga: bytes | None, seconds: float) -> dict[str, Any]:
    """Run an NtripClient for ``seconds``; RTCM types, byte counts and what went wrong."""
    from agrihil.drivers.gnss import ubx
    from agrihil.drivers.gnss.ntrip import NtripClient
    from agrihil.messages import DiagnosticLevel
    from agrihil.runtime import Runtime

    splitter = ubx.StreamSplitter()
    types: Counter[int] = Counter()
    first: dict[int, float] = {}
    last: dict[int, float] = {}
    rt = Runtime("live")

    def on_rtcm(data: bytes) -> None:
        now = time.monotonic()
        for p in splitter.feed(data):
            if p.protocol == "rtcm" and p.rtcm_type is not None:
                types[p.rtcm_type] += 1
                first.setdefault(p.rtcm_type, now)
                last[p.rtcm_type] = now

    client = rt.add(NtripClient("ntrip", options, on_rtcm, lambda: gga))
    problems: list[str] = []
    rt.bus.subscribe("/diagnostics", lambda d: problems.append(d.message)
                     if d.level >= DiagnosticLevel.WARN and d.message not in problems else None)
    try:
        rt.run_for(seconds)
    finally:
        rt.stop()
    rates = {t: (n - 1) / (last[t] - first[t]) if n > 1 and last[t] > first[t] else None
             for t, n in types.items()}
    return {"client": client, "types": types, "rates": rates, "problems": problems,
            "bad_frames": splitter.counts["bad_checksum"] + splitter.counts["truncated"]}


@app.command("check")
def check(
    url: str = typer.Argument(..., help="ntrip://user:password@caster:2101/MOUNTPOINT"),
    gga: str | None = typer.Option(None, "--gga", help="LAT,LON (degrees) sent as GGA, for VRS "
                                   "mountpoints that need the rover's position"),
    seconds: float = typer.Option(10.0, "--seconds", min=1.0, help="How long to listen"),
    version: int = typer.Option(2, "--ntrip-version", min=1, max=2, help="NTRIP protocol version"),
    as_json: bool = typer.Option(False, "--json", help="Print the figures as one JSON object."),
) -> None:
    """Sourcetable, connection and RTCM messages of one mountpoint. Exit 0 when corrections came."""
    from agrihil.drivers.gnss.ntrip import NtripOptions, build_request
    from agrihil.drivers.transport import redact
    from agrihil.figures import Figures

    shown = redact(url)
    try:
        options = NtripOptions(url=url, version=version, gga_interval_s=5.0 if gga else 0.0)
        build_request(options)
    except ValueError:
        raise UserError(f"{shown}: expected ntrip://user:password@host:port/MOUNTPOINT") from None
    mount = url.rsplit("/", 1)[-1]
    lines: list[str] = []
    fig = Figures("ntrip check", inputs={"url": shown, "gga": gga, "seconds": seconds})
    try:
        status, records = fetch_sourcetable(options)
        listed = [r for r in records if len(r) > 1 and r[1] == mount]
        lines.append(f"sourcetable: {status or 'no answer'}; {len(records)} mountpoint(s); "
                     + (f"{mount} listed, format {listed[0][3] if len(listed[0]) > 3 else '?'}"
                        + (", wants GGA" + ("" if gga else " (use --gga)")
                           if len(listed[0]) > 11 and listed[0][11] == "1" else "")
                        if listed else f"{mount} NOT listed"))
        fig.add("mountpoints_count", len(records))
    except OSError as exc:
        lines.append(f"sourcetable: cannot reach {shown} ({exc.strerror or exc})")
    got = _listen(options, _gga(gga), seconds)
    client = got["client"]
    fig.add("connects_count", client.connects)
    fig.add("rtcm_bytes_count", client.rtcm_bytes)
    fig.add("rtcm_messages_count", sum(got["types"].values()))
    fig.add("bad_frames_count", got["bad_frames"])
    fig.add("gga_sent_count", client.gga_sent)
    for t, n in sorted(got["types"].items()):
        fig.add("messages_count", n, method=f"rtcm_{t}")
        if got["rates"][t] is not None:
            fig.add("rate_hz", round(got["rates"][t], 2), method=f"rtcm_{t}")
    ok = client.rtcm_bytes > 0 and sum(got["types"].values()) > 0
    lines.append(f"connect: {'connected' if client.connects else 'never connected'} to {shown}"
                 + ("" if client.connects else f" ({got['problems'][-1]})" if got["problems"] else ""))
    lines.append("RTCM: " + (", ".join(f"{t}×{n}" + (f" ({got['rates'][t]:.1f} Hz)" if got["rates"][t] else "")
                                      for t, n in sorted(got["types"].items())) or "nothing received"))
    if as_json:
        typer.echo(fig.to_json())
    else:
        for line in lines:
            typer.echo(line)
    sys.exit(0 if ok else 1)  # SystemExit keeps the code through cli.main (see doctor)
