"""`agrihil emulate {hokuyo,xsens,gnss}`: run one device emulator on a pseudo-terminal or TCP
port, so other software (urg_node, gpsd, MT Manager, your own driver) can be tested against it.

The emulator is fed by a small synthetic scene (a scanner in a 4 m × 6 m room, a level IMU
turning slowly, a receiver standing still with RTK fixed) unless a vehicle file supplies the
device options. It prints where it listens and runs until Ctrl-C (or ``--seconds``).
A sub-app, so other device kinds (``emulate motor``) are one more command.

``--url`` is checked before anything opens: ``pty://`` (a new pseudo-terminal),
``pty://PATH`` (plus a symlink at PATH; a relative path is relative to the current
directory, its folder must exist) or ``tcp://HOST:PORT``. A port that cannot be bound is an
error (exit 2), and a HOST other than loopback gets one warning line: the emulator is then
reachable from the network.
"""

from __future__ import annotations

import ipaddress
import math
import os
from pathlib import Path
from typing import Any

import typer

from agrihil.errors import UserError

app = typer.Typer(help="Run a device emulator on a pseudo-terminal or TCP port.", no_args_is_help=True)


# --------------------------------------------------------------------------- synthetic scenes


class RoomScans:
    """A scanner at (1, 0) in a 6 m × 4 m room, rotating 1°/s: LaserScans on its own step grid."""

    def __init__(self, params: Any) -> None:
        self.p = params

    def sample(self, t_ns: int) -> Any:
        import numpy as np

        from agrihil.messages import LaserScan

        p = self.p
        steps = np.arange(p.amin, p.amax + 1)
        a = (steps - p.afrt) * 2 * math.pi / p.ares + math.radians(t_ns / 1e9)
        c, s = np.cos(a), np.sin(a)
        with np.errstate(divide="ignore"):
            tx = np.where(c > 0, (5.0 - 1.0) / c, np.where(c < 0, (-1.0 - 1.0) / c, np.inf))
            ty = np.where(s > 0, 2.0 / s, np.where(s < 0, -2.0 / s, np.inf))
        r = np.minimum(tx, ty).astype(np.float32)
        return LaserScan(t_ns, t_ns, "room", p.angle_of(p.amin), 2 * math.pi / p.ares, 0.0, p.scan_time_s,
                         p.dmin_mm / 1000, p.dmax_mm / 1000, r)


class TurningImu:
    def sample(self, t_ns: int) -> Any:
        from agrihil.messages import ImuSample, quat_from_rpy

        yaw = 0.1 * t_ns / 1e9
        return ImuSample(t_ns, t_ns, "imu", quat_from_rpy(0.0, 0.0, math.atan2(math.sin(yaw), math.cos(yaw))),
                         (0.0, 0.0, 0.1), (0.0, 0.0, 9.81), (0.0, 0.0, 0.0), (0.3, 0.0, -0.5))


class StandingReceiver:
    def __init__(self, lat: float, lon: float, alt: float) -> None:
        self.pos = (lat, lon, alt)

    def sample(self, t_ns: int) -> Any:
        from agrihil.drivers.gnss.emulator import GnssSample
        from agrihil.messages import FixQuality, GnssFix, GnssHeading

        lat, lon, alt = self.pos
        return GnssSample(t_ns, GnssFix(t_ns, t_ns, "gnss", lat, lon, alt, FixQuality.RTK_FIXED, 18, 0.6,
                                        (1e-4, 0, 0, 0, 1e-4, 0, 0, 0, 4e-4), 0.0, 0.0),
                          GnssHeading(t_ns, t_ns, "gnss", math.radians(90.0)))


# --------------------------------------------------------------------------- running


def _device(kind: str, url: str, config: Path | None, name: str | None, options: dict[str, Any]) -> tuple[str, Any]:
    from agrihil.config import Device, load_vehicle

    if config is not None:
        vehicle = load_vehicle(config)
        matches = {n: d for n, d in vehicle.devices.items() if d.driver.value == kind and (name in (None, n))}
        if not matches:
            raise UserError(f"{config}: no {kind} device" + (f" named {name!r}" if name else ""))
        dev_name, dev = next(iter(matches.items()))
        return dev_name, dev.model_copy(update={"url": url, "options": {**dev.options, **options}})
    return name or kind, Device(driver=kind, url=url, options=options)


def emulator_url(url: str) -> str:
    """``--url`` as the emulator's transport wants it; UserError naming what is wrong."""
    from urllib.parse import urlsplit

    parts = urlsplit(url)
    if parts.scheme == "pty":
        # pty://relative/path puts "relative" in the host part: it is a path like any other
        given = parts.netloc + parts.path
        if not given:
            return "pty://"
        path = os.path.abspath(os.path.expanduser(given))
        folder = os.path.dirname(path)
        if not os.path.isdir(folder):
            raise UserError(f"--url {url}: folder {folder} does not exist (the symlink goes there)")
        return "pty://" + path + (f"?{parts.query}" if parts.query else "")
    if parts.scheme == "tcp":
        try:
            port = parts.port
        except ValueError:
            raise UserError(f"--url {url}: the port must be a number 0..65535") from None
        if not parts.hostname or port is None:
            raise UserError(f"--url {url}: expected tcp://HOST:PORT, e.g. tcp://127.0.0.1:10940")
        if not _loopback(parts.hostname):
            typer.echo(f"warning: --url {url}: listening on {parts.hostname}, not loopback — the "
                       "emulator is reachable from the network", err=True)
        return url
    raise UserError(f"--url {url}: an emulator listens on pty://, pty://PATH or tcp://HOST:PORT")


def _loopback(host: str) -> bool:
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False  # a host name: whatever it resolves to, say so


def _replay_chunks(file: Path, baud: float, device: str) -> list[Any]:
    """A raw capture as RawChunks paced at ``baud`` (10 bits a byte), 64 bytes each."""
    from agrihil.messages import RawChunk

    try:
        data = file.read_bytes()
    except OSError as exc:
        raise UserError(f"cannot read {file}: {exc.strerror}") from None
    step = 64
    return [RawChunk(int(i * 10 * 1e9 / baud), device, data[i:i + step]) for i in range(0, len(data), step)]


def _run(kind: str, url: str, seconds: float | None, config: Path | None, name: str | None,
         options: dict[str, Any], source_of: Any, replay: Path | None = None,
         replay_baud: float = 115200.0, replay_delay_s: float = 1.0) -> None:
    from agrihil.drivers.registry import emulator_class
    from agrihil.drivers.transport import LinkError
    from agrihil.runtime import Runtime

    from agrihil.drivers.transport import LinkState

    dev_name, dev = _device(kind, emulator_url(url), config, name, options)
    cls = emulator_class(dev.driver)
    emu = cls(dev_name, dev, None)
    emu.set_source(source_of(emu))
    rt = Runtime("live")
    rt.add(emu)
    try:
        rt.start()
    except LinkError as exc:
        raise UserError(str(exc)) from None
    if emu.link.state != LinkState.OPEN:  # the link would keep retrying: nobody could connect
        error = emu.link.last_error or emu.link.state.value
        rt.stop()
        raise UserError(f"--url {url}: {error}")
    if replay is not None:  # the device model keeps quiet; the capture goes out byte for byte
        start = rt.clock.now_ns() + int(replay_delay_s * 1e9)  # time to open the port first
        n = emu.replay_raw(_replay_chunks(replay, replay_baud, dev_name), offset_ns=start)
        typer.echo(f"replaying {replay} ({n} chunks at {replay_baud:g} Bd)", err=True)
    where = emu.where
    link = f" (symlink {emu.link.url.path})" if emu.link.url.scheme == "pty" and emu.link.url.path else ""
    typer.echo(f"{kind} emulator '{dev_name}' listening on {where}{link}", err=False)
    typer.echo("press Ctrl-C to stop", err=True)
    try:
        if seconds is not None:
            rt.run_for(seconds)
        else:
            while True:
                rt.run_for(3600.0)
    except KeyboardInterrupt:
        pass
    finally:
        rt.stop()


_URL = typer.Option("pty://", "--url", help="pty:// (new pseudo-terminal), pty:///tmp/name "
                    "(plus a symlink there), or tcp://127.0.0.1:PORT")
_SECONDS = typer.Option(None, "--seconds", help="Stop after this long (default: until Ctrl-C).")
_CONFIG = typer.Option(None, "--config", help="Vehicle YAML to take the device's options from.")
_NAME = typer.Option(None, "--device", help="Device name in --config (default: the first of this kind).")


@app.command("hokuyo")
def hokuyo(url: str = _URL, model: str = typer.Option("URG-04LX", help="URG-04LX, UST-10LX, UTM-30LX ..."),
           seconds: float | None = _SECONDS, config: Path | None = _CONFIG, device: str | None = _NAME) -> None:
    """A Hokuyo scanner speaking SCIP 2.0 (urg_node and urg_library connect to it)."""
    _run("hokuyo", url, seconds, config, device, {} if config else {"model": model},
         lambda emu: RoomScans(emu.params))


@app.command("xsens")
def xsens(url: str = _URL, seconds: float | None = _SECONDS, config: Path | None = _CONFIG,
          device: str | None = _NAME) -> None:
    """An Xsens MTi-300 speaking Xbus/MTData2 (configure it as you would the real one)."""
    _run("xsens", url, seconds, config, device, {}, lambda emu: TurningImu())


@app.command("gnss")
def gnss(url: str = _URL, rate_hz: float = typer.Option(10.0, help="Epochs per second."),
         lat: float = typer.Option(31.9, help="Antenna latitude, degrees."),
         lon: float = typer.Option(117.2, help="Antenna longitude, degrees."),
         alt: float = typer.Option(30.0, help="Ellipsoidal height, m."),
         ubx: bool = typer.Option(False, "--ubx", help="Also send UBX NAV-PVT and NAV-RELPOSNED."),
         replay: Path | None = typer.Option(None, "--replay", help="Send this raw receiver capture "
                                            "(e.g. a gpsd .log) instead of the synthetic receiver."),
         replay_baud: float = typer.Option(115200.0, "--replay-baud", help="Pace of --replay, baud."),
         replay_delay: float = typer.Option(1.0, "--replay-delay", help="Seconds before --replay starts."),
         seconds: float | None = _SECONDS, config: Path | None = _CONFIG, device: str | None = _NAME) -> None:
    """An RTK GNSS receiver sending NMEA (and UBX) epochs; accepts RTCM3 corrections (gpsd works)."""
    opts: dict[str, Any] = {} if config else {"rate_hz": rate_hz}
    if ubx:
        opts["ubx_messages"] = ["NAV-PVT", "NAV-RELPOSNED"]
    _run("gnss", url, seconds, config, device, opts, lambda emu: StandingReceiver(lat, lon, alt),
         replay, replay_baud, replay_delay)
