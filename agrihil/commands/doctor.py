"""`agrihil doctor VEHICLE.yaml`: run the vehicle's drivers for a few seconds (as `record`
does, without recording) and judge every device: bytes, messages and their rate against the
configured rate, the first decoded message, decode errors, the device clock's offset to the
stack's clock (clock sync), and per kind what matters in the field — GNSS fix quality,
satellites, age of corrections and the NTRIP link; CANopen NMT state, heartbeat, EMCY and
the drive's state machine.

The verdict is computed here from what the drivers published on the bus (message counts and
rates, Diagnostics) and their counters, not from a driver's own OK/ERROR level, so it holds
for a device that opens but says nothing, one that talks at another baud rate (bytes, no
messages, decode errors) and one that cannot be opened at all. Exit code 0 only when every
device is healthy, 1 otherwise (2: the config itself is wrong).
"""

from __future__ import annotations

import json
import sys
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import typer

from agrihil.clock import NS_PER_S
from agrihil.messages import Diagnostic, DiagnosticLevel, FixQuality, GnssFix, MotorState

RATE_OK_RATIO = 0.8  # a device below 80 % of its configured rate is not healthy
ERROR_OK_RATIO = 0.01  # decode errors per decoded message
GARBLED_RATIO = 10  # decode errors per decoded message that mean the framing is wrong
NMT_NAMES = {0: "boot-up", 4: "stopped", 5: "operational", 127: "pre-operational"}
MAIN_STREAM = {"hokuyo": "scan", "xsens": "imu", "gnss": "fix", "cia402": "state",
               "roboteq": "state", "depthai": "rgbd", "realsense": "rgbd",
               "recorded_camera": "rgbd", "sim_camera": "rgbd"}


@dataclass
class Watch:
    """What one device did during the check."""

    name: str
    driver: str
    expected_hz: float | None
    messages: int = 0
    times_ns: list[int] = field(default_factory=list)
    first: str = ""
    problems: list[str] = field(default_factory=list)
    last_fix: GnssFix | None = None
    last_state: MotorState | None = None

    def rate_hz(self, since_ns: int) -> float | None:
        """Rate of the messages since ``since_ns`` (the second half of the check: a driver
        configuring its device at start — an MTi in config mode — does not count)."""
        t = [x for x in self.times_ns if x >= since_ns]
        if len(t) < 2 or t[-1] <= t[0]:
            return None
        return (len(t) - 1) * NS_PER_S / (t[-1] - t[0])


def expected_hz(drv: Any) -> float | None:
    """The message rate a device's configuration asks for (None: no fixed rate)."""
    if hasattr(getattr(drv, "params", None), "scan_time_s"):  # Hokuyo: one scan per turn
        interval = getattr(drv.options, "interval", 0) or 0
        return 1.0 / (drv.params.scan_time_s * (interval + 1))
    opts = getattr(drv, "options", None) or getattr(drv, "opts", None)
    for key in ("rate_hz", "fps", "control_rate_hz"):
        if opts is not None and getattr(opts, key, None):
            return float(getattr(opts, key))
    return None


def _short(msg: Any) -> str:
    if isinstance(msg, GnssFix):
        return f"fix {msg.quality.name} {msg.lat_deg:.6f},{msg.lon_deg:.6f} sats {msg.num_sats}"
    if isinstance(msg, MotorState):
        return f"ch{msg.channel} {msg.state.value} {msg.velocity_rad_s:.2f} rad/s"
    n = getattr(msg, "ranges", None)
    if n is not None:
        return f"{type(msg).__name__} {len(n)} ranges"
    return type(msg).__name__


class DoctorWatcher:
    """Bus subscriber filling one :class:`Watch` per device."""

    def __init__(self, rt: Any, watches: dict[str, Watch]) -> None:
        self.rt = rt
        self.watches = watches
        rt.bus.subscribe_pattern("/*", self._on)

    def _on(self, topic: str, msg: Any) -> None:
        if topic == "/diagnostics" or isinstance(msg, Diagnostic):
            self._diag(msg)
            return
        dev, _, stream = topic.strip("/").partition("/")
        w = self.watches.get(dev)
        if w is None or stream != MAIN_STREAM.get(w.driver):
            return
        now = self.rt.clock.now_ns()
        w.messages += 1
        w.times_ns.append(now)
        if w.messages == 1:
            w.first = _short(msg)
        if isinstance(msg, GnssFix):
            w.last_fix = msg
        elif isinstance(msg, MotorState):
            w.last_state = msg

    def _diag(self, d: Diagnostic) -> None:
        w = self.watches.get(d.name.split("/")[0])
        if w is not None and d.level >= DiagnosticLevel.WARN:
            line = d.message
            if line not in w.problems:
                w.problems.append(line)


def judge(w: Watch, drv: Any, seconds: float, since_ns: int) -> dict[str, Any]:
    """One device's figures and verdict (``healthy`` and the reasons it is not); the rate is
    measured from ``since_ns`` on."""
    rate = w.rate_hz(since_ns)
    link = getattr(drv, "link", None)
    bytes_in = link.bytes_in if link is not None else None
    errors = sum(getattr(drv, "errors", {}).values()) if hasattr(drv, "errors") else 0
    out: dict[str, Any] = {"device": w.name, "driver": w.driver, "messages_count": w.messages,
                           "rate_hz": None if rate is None else round(rate, 2),
                           "expected_hz": w.expected_hz, "bytes_count": bytes_in,
                           "decode_errors_count": errors, "first_message": w.first,
                           "link": link.state.value if link is not None else None}
    offset = getattr(getattr(drv, "clock", None), "offset_ns", None)  # DeviceClock: clock sync
    out["clock_offset_ms"] = None if offset is None else round(offset / 1e6, 3)
    why: list[str] = []
    # At a wrong baud rate random bytes now and then frame a valid message; a handful of
    # those among many errors is still garbage, not a device that mostly works.
    garbled = bool(bytes_in) and errors >= GARBLED_RATIO * max(1, w.messages)
    if w.messages == 0 or garbled:
        if link is not None and link.state.value != "open":
            why.append(f"cannot open {link.where or drv.device.url} (link {link.state.value})")
        elif bytes_in:
            got = "nothing decoded" if w.messages == 0 else \
                f"{errors} decode errors for {w.messages} messages"
            why.append(f"{bytes_in} bytes but {got}: wrong baud rate or protocol?")
        elif bytes_in == 0:
            why.append(f"silent: no bytes in {seconds:g} s (power, cable, device mode?)")
        else:
            why.append(f"no message in {seconds:g} s")
    elif w.expected_hz and (rate is None or rate < RATE_OK_RATIO * w.expected_hz):
        why.append(f"rate {rate or 0:.1f} Hz, expected {w.expected_hz:g} Hz")
    if errors > max(1, ERROR_OK_RATIO * w.messages) and not garbled:
        why.append(f"{errors} decode errors for {w.messages} messages")
    if w.last_fix is not None:
        f = w.last_fix
        out.update(fix_quality=f.quality.name, satellites_count=f.num_sats,
                   rtcm_age_s=f.age_of_corrections_s)
        if f.quality == FixQuality.NONE:
            why.append("no GNSS fix")
    ntrip = getattr(drv, "ntrip", None)
    if ntrip is not None:
        out.update(ntrip_connected=ntrip.connected, ntrip_bytes_count=ntrip.rtcm_bytes)
        if not ntrip.connected or ntrip.rtcm_bytes == 0:
            why.append(f"NTRIP {ntrip.where}: no corrections")
    if hasattr(drv, "nmt_state"):
        why += _judge_canopen(drv, w, out)
    out["problems"] = w.problems[-5:]
    out["healthy"] = not why
    out["verdict"] = "ok" if not why else "; ".join(why)
    return out


def _judge_canopen(drv: Any, w: Watch, out: dict[str, Any]) -> list[str]:
    now = drv.now_ns() if drv.rt is not None else None
    hb = drv.last_heartbeat_ns
    out.update(node_id=drv.node_id, nmt_state=NMT_NAMES.get(drv.nmt_state, drv.nmt_state),
               heartbeat_age_ms=None if hb is None or now is None else round((now - hb) / 1e6, 1),
               emcy_count=drv.counts.get("emcy", 0),
               last_emcy=None if drv.last_emcy is None else str(drv.last_emcy),
               drive_state=None if w.last_state is None else w.last_state.state.value,
               faults=list(drv.faults))
    why = []
    if not drv.booted:
        why.append(f"node {drv.node_id} did not boot (no SDO answer)")
    elif drv.nmt_state != 5:
        why.append(f"node {drv.node_id} NMT {out['nmt_state']}, expected operational")
    if drv.faults:
        why.append("faults: " + ", ".join(drv.faults))
    return why


def _table(rows: list[dict[str, Any]], title: str) -> Any:
    from rich.table import Table

    t = Table(title=title, title_justify="left")
    for col in ("device", "bytes", "msgs", "rate/expected", "errors", "first message", "state", "verdict"):
        t.add_column(col, overflow="fold")
    for r in rows:
        rate = "-" if r["rate_hz"] is None else f"{r['rate_hz']:.1f}"
        exp = "" if not r["expected_hz"] else f"/{r['expected_hz']:g}"
        state = ""
        if "fix_quality" in r:
            state = f"{r['fix_quality']} {r['satellites_count']} sats"
            if r.get("rtcm_age_s") is not None:
                state += f" RTCM {r['rtcm_age_s']} s"
        if "ntrip_connected" in r:
            state += " NTRIP " + ("up" if r["ntrip_connected"] else "down")
        if "nmt_state" in r:
            state = f"NMT {r['nmt_state']} hb {r['heartbeat_age_ms']} ms {r['drive_state'] or ''}"
            if r["emcy_count"]:
                state += f" EMCY {r['emcy_count']}"
        if r["clock_offset_ms"] is not None:
            state = (state + " " if state else "") + f"clock {r['clock_offset_ms']:+.1f} ms"
        verdict = r.get("verdict", "…")
        t.add_row(r["device"], str(r["bytes_count"] if r["bytes_count"] is not None else "-"),
                  str(r["messages_count"]), rate + exp, str(r["decode_errors_count"]),
                  r["first_message"], state,
                  f"[green]{verdict}[/]" if verdict == "ok" else f"[red]{verdict}[/]")
    return t


def doctor(
    config: Path = typer.Argument(..., help="Vehicle YAML, e.g. configs/rice_weeder.yaml"),
    seconds: float = typer.Option(10.0, "--seconds", min=0.5, help="How long to watch"),
    as_json: bool = typer.Option(False, "--json", help="Print one JSON object at the end."),
) -> None:
    """Open every device of a vehicle, watch it for --seconds and give a verdict per device.

    Exit code 0 only when every device is healthy."""
    from rich.console import Console
    from rich.live import Live

    from agrihil.stack import add_devices
    from agrihil.config import load_vehicle
    from agrihil.runtime import Runtime

    import logging

    logging.getLogger("canopen").setLevel(logging.WARNING)  # one INFO line per PDO entry
    vehicle = load_vehicle(config)
    rt = Runtime("live")
    add_devices(rt, vehicle)
    drivers = {c.name: c for c in rt.components if c.name in vehicle.devices}
    watches = {n: Watch(n, d.driver.value, expected_hz(drivers[n])) for n, d in vehicle.devices.items()
               if n in drivers}
    DoctorWatcher(rt, watches)
    end = rt.clock.now_ns() + int(seconds * NS_PER_S)
    half = end - int(seconds * NS_PER_S / 2)
    con = Console(stderr=as_json)
    rows = lambda: [judge(watches[n], drivers[n], seconds,  # noqa: E731
                          min(half, rt.clock.now_ns() - NS_PER_S)) for n in watches]
    try:
        rt.start()
        with Live(_table(rows(), f"doctor {config}"), console=con, transient=as_json,
                  auto_refresh=False) as live:
            while rt.clock.now_ns() < end:
                rt.scheduler.run(min(end, rt.clock.now_ns() + NS_PER_S // 2))
                live.update(_table(rows(), f"doctor {config}"), refresh=True)
        final = rows()
    except KeyboardInterrupt:
        final = rows()
    finally:
        rt.stop()
    healthy = all(r["healthy"] for r in final)
    if as_json:
        typer.echo(json.dumps({"command": "doctor", "config": str(config), "seconds": seconds,
                               "healthy": healthy, "devices": final}))
    else:
        con.print(f"\n{sum(r['healthy'] for r in final)}/{len(final)} device(s) healthy")
    # SystemExit, not typer.Exit: cli.main runs click with standalone_mode=False, which turns
    # an Exit into a return value and so would lose the code
    sys.exit(0 if healthy else 1)
