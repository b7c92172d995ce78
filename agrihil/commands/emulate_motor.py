"""`agrihil emulate motor`: an emulated CANopen drive that other processes can open.

The drive (a CiA 402 servo or a Roboteq controller, from its EDS) runs on an in-memory CAN
wire, reachable through SLCAN on a pseudo-terminal or a socketcand server on 127.0.0.1, or
directly on a python-can bus (``--bus can://socketcan/vcan0``). Prints the python-can line
to open it, then serves until Ctrl-C (or ``--seconds``). ``--url`` names the same three as
the other emulators do: ``pty://[PATH]`` (SLCAN; a symlink at PATH), ``tcp://127.0.0.1:PORT``
(socketcand) or a ``can://`` bus.

Register in cli.py on the ``emulate`` sub-app: ``emulate.app.command("motor")(emulate_motor.motor)``.
"""

from __future__ import annotations

import os

import typer

from agrihil.errors import UserError


def motor(
    eds: str = typer.Option(..., "--eds", help="EDS/DCF file (path or bare name, e.g. "
                            "agrihil_cia402_servo.eds)"),
    node_id: int = typer.Option(..., "--node-id", min=1, max=127, help="CANopen node ID"),
    profile: str = typer.Option("cia402", "--profile", help="cia402 or roboteq"),
    slcan: bool = typer.Option(False, "--slcan", help="serve SLCAN on a pseudo-terminal"),
    socketcand: int = typer.Option(0, "--socketcand", help="serve socketcand on 127.0.0.1:PORT"),
    bus: str = typer.Option("", "--bus", help="run on this CAN URL instead (can://socketcan/vcan0)"),
    gear_ratio: float = typer.Option(1.0, "--gear-ratio", help="motor turns per joint turn"),
    encoder_cpr: int = typer.Option(4096, "--encoder-cpr", help="encoder increments per motor turn"),
    channel: str = typer.Option("can0", "--channel", help="channel name served by socketcand"),
    seconds: float = typer.Option(0.0, "--seconds", help="stop after this many seconds (0: until Ctrl-C)"),
    url: str = typer.Option("", "--url", help="pty://[PATH] (SLCAN), tcp://127.0.0.1:PORT "
                            "(socketcand) or can://INTERFACE/CHANNEL, instead of the three above"),
) -> None:
    """Start an emulated CANopen motor drive and print the channel to open."""
    link_path = ""
    if url:
        if slcan or socketcand or bus:
            raise UserError("--url replaces --slcan, --socketcand and --bus: give one of them")
        slcan, socketcand, bus, link_path = _from_url(url)
    from agrihil.config import Device
    from agrihil.drivers.canopen_motor.bridges import SlcanBridge, SocketcandServer
    from agrihil.drivers.canopen_motor.emulator import Cia402Emulator, RoboteqEmulator
    from agrihil.runtime import Runtime

    if profile not in ("cia402", "roboteq"):
        raise UserError(f"--profile must be cia402 or roboteq, got {profile!r}")
    if sum(bool(x) for x in (slcan, socketcand, bus)) != 1:
        raise UserError("choose exactly one of --slcan, --socketcand PORT, --bus URL")
    url = bus or f"can://lockstep/{channel}"
    dev = Device(driver=profile, url=url, options=dict(
        node_id=node_id, eds=eds, gear_ratio=gear_ratio, encoder_cpr=encoder_cpr))
    rt = Runtime("live")
    cls = Cia402Emulator if profile == "cia402" else RoboteqEmulator
    emu = rt.add(cls(f"{profile}_{node_id}", dev, None))
    bridge = None
    if slcan:
        bridge = SlcanBridge(rt, channel)
        if link_path:
            _symlink(bridge.path, link_path)
        line = f'can.Bus(interface="slcan", channel="{link_path or bridge.path}")'
    elif socketcand:
        bridge = SocketcandServer(rt, channel, socketcand)
        line = (f'can.Bus(interface="socketcand", host="127.0.0.1", port={bridge.port}, '
                f'channel="{channel}")')
    else:
        line = f"{url} (node {node_id})"
    rt.start()
    if bridge is not None:
        bridge.start()
    typer.echo(f"emulated {profile} drive, node {node_id}, EDS {emu.eds_file}: {line}", err=False)
    try:
        rt.scheduler.run(rt.clock.now_ns() + int(seconds * 1e9) if seconds > 0 else None)
    except KeyboardInterrupt:
        pass
    finally:
        if bridge is not None:
            bridge.close()  # ends the bridge's reader threads before the runtime joins them
        if link_path and os.path.islink(link_path):
            os.unlink(link_path)
        rt.stop()


def _from_url(url: str) -> tuple[bool, int, str, str]:
    """``--url`` as (slcan, socketcand port, bus URL, pty symlink path)."""
    from urllib.parse import urlsplit

    from agrihil.commands.emulate import emulator_url

    scheme = urlsplit(url).scheme
    if scheme == "can":
        return False, 0, url, ""
    if scheme == "tcp" and urlsplit(url).hostname not in ("127.0.0.1", "localhost"):
        raise UserError(f"--url {url}: the socketcand bridge serves loopback only (tcp://127.0.0.1:PORT)")
    parts = urlsplit(emulator_url(url))  # the same pty/tcp rules as every emulator
    if parts.scheme == "pty":
        return True, 0, "", parts.path
    if not parts.port:
        raise UserError(f"--url {url}: socketcand needs a port, e.g. tcp://127.0.0.1:29536")
    return False, parts.port, "", ""


def _symlink(target: str, path: str) -> None:
    tmp = f"{path}.tmp{os.getpid()}"
    os.symlink(target, tmp)
    os.replace(tmp, path)
