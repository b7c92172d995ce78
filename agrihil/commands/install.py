"""`agrihil install udev|service`: make a vehicle computer ready to run on its own.

- ``udev``: rules that give the field devices' ports to the ``dialout`` group (Hokuyo,
  Xsens on its own or FTDI-based USB converter, u-blox, SLCAN adapters), the OAK's USB device
  to every user (depthai talks libusb), bring SocketCAN adapters up at the configured bitrate
  when they are plugged in, and, with ``--config``, a symlink ``/dev/agrihil/<device>`` per
  serial device of the vehicle file, matched on the USB identity udev gives it (the part of
  its ``/dev/serial/by-id`` name, or the vendor/product/serial of the port present now).
- ``service``: a systemd unit that runs ``agrihil record`` for the vehicle on boot, each boot
  into a new folder, restarts it when it fails, stops it with SIGTERM (record closes the bag
  on SIGTERM) and logs to the journal.

``--print`` shows what would be written; ``--out DIR`` writes there instead of /etc.
"""

from __future__ import annotations

import getpass
import grp
import os
import re
import shlex
import sys
from pathlib import Path
from urllib.parse import parse_qsl, urlsplit

import typer

from agrihil.errors import UserError

app = typer.Typer(help="Install udev rules and a systemd service on the vehicle computer.",
                  no_args_is_help=True)

RULES_NAME = "99-agrihil.rules"
UDEV_DIR = Path("/etc/udev/rules.d")
SYSTEMD_DIR = Path("/etc/systemd/system")
BY_ID = re.compile(r"^usb-(?P<serial>.+)-if(?P<iface>[0-9a-fA-F]{2})(?:-port\d+)?$")

# (comment, rule) — permissions for the adapters a vehicle carries
DEVICE_RULES = [
    ("Hokuyo URG/UTM over USB (CDC ACM)",
     'SUBSYSTEM=="tty", ATTRS{idVendor}=="15d1", MODE="0660", GROUP="dialout"'),
    ("Xsens MTi with USB, and the Xsens USB converter",
     'SUBSYSTEM=="tty", ATTRS{idVendor}=="2639", MODE="0660", GROUP="dialout"'),
    ("Xsens USB-serial converters on FTDI chips (ftdi_sio)",
     'SUBSYSTEM=="tty", ATTRS{idVendor}=="0403", ATTRS{idProduct}=="d38[8-f]", MODE="0660", GROUP="dialout"'),
    ("FTDI USB-RS232/RS485 adapters (MTi cables, GNSS boards)",
     'SUBSYSTEM=="tty", ATTRS{idVendor}=="0403", MODE="0660", GROUP="dialout"'),
    ("u-blox GNSS receivers (ZED-F9P, NEO-M8P) over USB",
     'SUBSYSTEM=="tty", ATTRS{idVendor}=="1546", MODE="0660", GROUP="dialout"'),
    ("CANable / USBtin SLCAN adapters",
     'SUBSYSTEM=="tty", ATTRS{idVendor}=="16d0", ATTRS{idProduct}=="117e", MODE="0660", GROUP="dialout"'),
    ("Luxonis OAK cameras: depthai opens the USB device itself (boot and booted IDs)",
     'SUBSYSTEM=="usb", ATTRS{idVendor}=="03e7", MODE="0666"'),
    ("candleLight / gs_usb CAN adapters (firmware updates through DFU)",
     'SUBSYSTEM=="usb", ATTRS{idVendor}=="1d50", ATTRS{idProduct}=="606f", MODE="0666"'),
]


def _serial_path(url: str) -> str | None:
    parts = urlsplit(url)
    return parts.path if parts.scheme == "serial" and parts.path.startswith("/dev/") else None


def _match_for(path: str) -> str | None:
    """udev keys that match the port at ``path`` wherever it enumerates, or None."""
    m = BY_ID.match(Path(path).name) if "/by-id/" in path else None
    if m:
        return f'ENV{{ID_SERIAL}}=="{m["serial"]}", ENV{{ID_USB_INTERFACE_NUM}}=="{m["iface"]}"'
    from serial.tools import list_ports

    real = os.path.realpath(path)
    for p in list_ports.comports():
        if os.path.realpath(p.device) == real and p.vid is not None:
            keys = f'ATTRS{{idVendor}}=="{p.vid:04x}", ATTRS{{idProduct}}=="{p.pid:04x}"'
            return keys + (f', ATTRS{{serial}}=="{p.serial_number}"' if p.serial_number else "")
    return None


def _can_bitrates(vehicle: object) -> dict[str, int]:
    """SocketCAN channel → bitrate named in the vehicle file's can:// URLs."""
    out: dict[str, int] = {}
    for dev in getattr(vehicle, "devices", {}).values():
        u = urlsplit(dev.url)
        if u.scheme == "can" and u.netloc == "socketcan":
            rate = dict(parse_qsl(u.query)).get("bitrate")
            if rate:
                out[u.path.strip("/")] = int(rate)
    return out


def udev_rules(vehicle: object | None) -> str:
    lines = ["# agrihil: field devices for the dialout group, stable names, CAN up at boot.",
             f"# Install: sudo cp {RULES_NAME} {UDEV_DIR}/ && sudo udevadm control --reload "
             "&& sudo udevadm trigger", ""]
    for comment, rule in DEVICE_RULES:
        lines += [f"# {comment}", rule]
    if vehicle is not None:
        lines += ["", f"# {getattr(vehicle, 'name', 'vehicle')}: /dev/agrihil/<device> whichever "
                      "port it enumerates as"]
        for name, dev in vehicle.devices.items():  # type: ignore[attr-defined]
            path = _serial_path(dev.url)
            if path is None:
                continue
            match = _match_for(path)
            if match is None:
                lines.append(f"# {name}: {path} is not a /dev/serial/by-id path and is not plugged "
                             "in now: plug it in and run this again")
            else:
                lines.append(f'SUBSYSTEM=="tty", {match}, MODE="0660", GROUP="dialout", '
                             f'SYMLINK+="agrihil/{name}"')
        for channel, rate in _can_bitrates(vehicle).items():
            lines += [f"# {channel} at {rate} bit/s as the vehicle file says (terminate the bus: "
                      "120 Ω at both ends)",
                      f'SUBSYSTEM=="net", ACTION=="add", KERNEL=="{channel}", '
                      f'RUN+="/sbin/ip link set $name type can bitrate {rate} restart-ms 100", '
                      'RUN+="/sbin/ip link set $name up"']
    return "\n".join(lines) + "\n"


def dialout_note() -> str | None:
    """A reminder when the current user is not in ``dialout`` (serial ports need it)."""
    try:
        gid = grp.getgrnam("dialout").gr_gid
    except KeyError:
        return None
    if gid in os.getgroups():
        return None
    return (f"note: {getpass.getuser()} is not in the dialout group: sudo usermod -aG dialout "
            f"{getpass.getuser()} (then log out and in) to open serial ports without root")


def _write(text: str, target: Path) -> None:
    try:
        target.parent.mkdir(parents=True, exist_ok=True)
        target.write_text(text)
    except PermissionError:
        raise UserError(f"cannot write {target}: permission denied (run with sudo, or --print "
                        "to see it, or --out DIR)") from None
    typer.echo(f"wrote {target}")


@app.command("udev")
def udev(
    config: Path | None = typer.Option(None, "--config", help="Vehicle YAML: add a "
                                       "/dev/agrihil/<device> link per serial device"),
    print_only: bool = typer.Option(False, "--print", help="Print the rules, write nothing."),
    out: Path = typer.Option(UDEV_DIR, "--out", help="Folder to write the rules into"),
) -> None:
    """udev rules: serial ports for dialout, the OAK for everyone, CAN up, stable names."""
    from agrihil.config import load_vehicle

    text = udev_rules(load_vehicle(config) if config else None)
    if print_only:
        typer.echo(text, nl=False)
    else:
        _write(text, out / RULES_NAME)
        typer.echo("then: sudo udevadm control --reload && sudo udevadm trigger")
    note = dialout_note()
    if note:
        typer.echo(note, err=True)


def _unit_name(name: str) -> str:
    return re.sub(r"[^A-Za-z0-9_.-]", "-", name)


def service_unit(config: Path, vehicle: object, runs: Path, user: str, workdir: Path) -> str:
    name = getattr(vehicle, "name", "vehicle")
    # each boot records into a new folder (record refuses a folder that holds a recording);
    # % is systemd's specifier character, hence %% for date(1)
    cmd = (f"exec {shlex.quote(sys.executable)} -m agrihil record --config "
           f"{shlex.quote(str(config))} --out {shlex.quote(str(runs))}/$(date -u +%%Y%%m%%dT%%H%%M%%SZ)")
    return "\n".join([
        "[Unit]",
        f"Description=agrihil: record {name} ({config.name})",
        "Wants=network-online.target",
        "After=network-online.target",
        "",
        "[Service]",
        "Type=simple",
        f"User={user}",
        "SupplementaryGroups=dialout",
        f"WorkingDirectory={workdir}",
        f"ExecStartPre=/bin/mkdir -p {shlex.quote(str(runs))}",
        f"ExecStart=/bin/sh -c {shlex.quote(cmd)}",
        "Restart=on-failure",
        "RestartSec=5",
        "KillSignal=SIGTERM",
        "KillMode=mixed",
        "TimeoutStopSec=30",
        "StandardOutput=journal",
        "StandardError=journal",
        f"SyslogIdentifier=agrihil-{_unit_name(name)}",
        "",
        "[Install]",
        "WantedBy=multi-user.target",
        "",
    ])


@app.command("service")
def service(
    config: Path = typer.Argument(..., help="Vehicle YAML to record on boot"),
    runs: Path | None = typer.Option(None, "--runs", help="Where recordings go (default: the "
                                     "config's recording.out_dir, from this folder)"),
    user: str = typer.Option(getpass.getuser(), "--user", help="User the service runs as"),
    print_only: bool = typer.Option(False, "--print", help="Print the unit, write nothing."),
    out: Path = typer.Option(SYSTEMD_DIR, "--out", help="Folder to write the unit into"),
) -> None:
    """A systemd unit recording the vehicle from boot: restarts on failure, journal logging."""
    from agrihil.config import load_vehicle

    vehicle = load_vehicle(config)
    config = config.resolve()
    # the service works where it was installed from, as the user ran `agrihil record` there
    target_runs = (runs or Path(vehicle.recording.out_dir)).resolve()
    text = service_unit(config, vehicle, target_runs, user, Path.cwd())
    unit = f"agrihil-{_unit_name(vehicle.name)}.service"
    if print_only:
        typer.echo(text, nl=False)
        return
    _write(text, out / unit)
    typer.echo(f"then: sudo systemctl daemon-reload && sudo systemctl enable --now {unit}; "
               f"logs: journalctl -u {unit} -f")
