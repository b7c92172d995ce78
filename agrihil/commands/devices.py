"""`agrihil devices`: what is plugged in — serial ports, CAN interfaces and nodes, cameras.

Serial ports come from pyserial's ``list_ports`` (path, USB vendor/product, serial number)
plus every link in ``/dev/serial/by-id`` (the names that survive a reboot; udev makes them for
USB adapters). ``--probe`` asks each port what it is (it writes to the port: opt-in);
``--scan`` asks every CAN interface which CANopen nodes answer. ``--suggest`` prints a
``devices:`` block for a vehicle file with the stable ``/dev/serial/by-id`` paths.

CAN interfaces are python-can's ``detect_available_configs`` for the adapters a vehicle
carries (SocketCAN, PEAK, Kvaser, gs_usb), plus any ``--can URL``.
"""

from __future__ import annotations

import json
import logging
import os
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import typer

from agrihil.commands.probe import DEFAULT_BAUDS, CanNode, Probe, probe_serial, scan_can

BY_ID_DIR = Path("/dev/serial/by-id")
CAN_INTERFACES = ("socketcan", "pcan", "kvaser", "gs_usb")

# USB vendor (and product) IDs of the adapters a vehicle carries → what it probably is
USB_GUESS: dict[tuple[int, int | None], str] = {
    (0x15D1, None): "hokuyo",           # Hokuyo URG/UTM over USB (CDC ACM)
    (0x2639, None): "xsens",            # Xsens MTi USB / USB converter
    (0x0403, 0xD388): "xsens", (0x0403, 0xD389): "xsens", (0x0403, 0xD38A): "xsens",
    (0x0403, 0xD38B): "xsens",          # Xsens USB-serial converters on FTDI chips
    (0x1546, None): "gnss",             # u-blox receivers (ZED-F9P, NEO-M8P)
    (0x0403, None): "usb-serial (FTDI): MTi cable, GNSS RS232 or RS485 adapter",
    (0x10C4, None): "usb-serial (CP210x): often a GNSS board",
    (0x067B, None): "usb-serial (Prolific)",
    (0x1A86, None): "usb-serial (CH340)",
    (0x16D0, 0x117E): "can adapter (CANable, SLCAN)",
    (0x0483, None): "STM32 CDC: a CANable/SLCAN adapter or a GNSS board",
}

# what the vehicle file calls a device of each kind, and its driver
SUGGEST = {"hokuyo": ("front_lidar", "hokuyo"), "xsens": ("ahrs", "xsens"), "gnss": ("gnss", "gnss")}


@dataclass
class SerialPort:
    device: str
    by_id: str | None = None
    vid: int | None = None
    pid: int | None = None
    serial_number: str | None = None
    manufacturer: str | None = None
    product: str | None = None
    guess: str = ""
    probe: Probe | None = None

    @property
    def stable_path(self) -> str:
        return self.by_id or self.device

    def as_dict(self) -> dict[str, Any]:
        d = asdict(self)
        d["usb"] = f"{self.vid:04x}:{self.pid:04x}" if self.vid is not None and self.pid is not None else None
        d["probe"] = self.probe.as_dict() if self.probe else None
        return d


def usb_guess(vid: int | None, pid: int | None) -> str:
    if vid is None:
        return ""
    return USB_GUESS.get((vid, pid)) or USB_GUESS.get((vid, None), "")


def serial_ports(by_id_dir: Path = BY_ID_DIR) -> list[SerialPort]:
    """Every serial port pyserial lists, plus every target of a by-id link, each once."""
    from serial.tools import list_ports

    links: dict[str, str] = {}
    if by_id_dir.is_dir():
        for link in sorted(by_id_dir.iterdir()):
            links.setdefault(os.path.realpath(link), str(link))
    ports: dict[str, SerialPort] = {}
    for p in list_ports.comports():
        real = os.path.realpath(p.device)
        ports[real] = SerialPort(p.device, links.get(real), p.vid, p.pid, p.serial_number,
                                 p.manufacturer, p.product, usb_guess(p.vid, p.pid))
    for real, link in links.items():
        if real not in ports and os.path.exists(real):
            ports[real] = SerialPort(real, link)
    return sorted(ports.values(), key=lambda s: s.device)


@dataclass
class CanInterface:
    url: str
    nodes: list[CanNode] | None = None
    error: str = ""

    def as_dict(self) -> dict[str, Any]:
        return {"url": self.url, "error": self.error or None,
                "nodes": None if self.nodes is None else [n.as_dict() for n in self.nodes]}


def can_interfaces(extra: list[str]) -> list[CanInterface]:
    """python-can's detected adapters (as ``can://`` URLs) and the ones named by the user."""
    import can

    quiet = logging.getLogger("can")
    level = quiet.level
    quiet.setLevel(logging.ERROR)  # every missing vendor library logs a warning otherwise
    try:
        found = can.detect_available_configs(interfaces=list(CAN_INTERFACES))
    finally:
        quiet.setLevel(level)
    urls = [f"can://{c['interface']}/{c['channel']}" for c in found]
    return [CanInterface(u) for u in dict.fromkeys(urls + list(extra))]


def cameras() -> dict[str, Any]:
    from agrihil.drivers.camera.depthai_camera import OakDevice
    from agrihil.errors import UserError

    out: dict[str, Any] = {"oak": OakDevice.available()}
    try:
        from agrihil.drivers.camera.realsense_camera import import_pyrealsense2

        rs = import_pyrealsense2()
        out["realsense"] = [d.get_info(rs.camera_info.serial_number)
                            for d in rs.context().query_devices()]
    except UserError as exc:
        out["realsense"] = None
        out["realsense_note"] = str(exc)
    return out


def suggest_block(ports: list[SerialPort], cans: list[CanInterface], cams: dict[str, Any]) -> str:
    """A ``devices:`` block for a vehicle file: the identified devices at their stable paths."""
    lines = ["devices:"]
    used: dict[str, int] = {}

    def name(base: str) -> str:
        used[base] = used.get(base, 0) + 1
        return base if used[base] == 1 else f"{base}_{used[base]}"

    for p in ports:
        kind = p.probe.kind if p.probe else p.guess
        if kind not in SUGGEST:
            continue
        base, driver = SUGGEST[kind]
        baud = p.probe.baudrate if p.probe and p.probe.baudrate else 115200
        lines.append(f"  {name(base)}:")
        lines.append(f"    driver: {driver}")
        lines.append(f'    url: "serial://{p.stable_path}?baudrate={baud}"')
        if p.probe and p.probe.fields.get("model"):
            lines.append(f"    options: {{model: {p.probe.fields['model']}}}")
        if p.by_id is None:
            lines.append("    # no /dev/serial/by-id link: this name can change at boot "
                         "(agrihil install udev)")
    for c in cans:
        for n in c.nodes or []:
            driver = "cia402" if n.profile == "CiA 402" else "roboteq"
            lines.append(f"  {name('drive')}:")
            lines.append(f"    driver: {driver}")
            lines.append(f'    url: "{c.url}?bitrate=500000"   # the bitrate the bus runs at')
            lines.append(f"    options: {{node_id: {n.node_id}, eds: DRIVE.eds}}   "
                         "# the drive maker's EDS file")
    for mxid in cams.get("oak") or []:
        lines.append(f"  {name('camera')}:")
        lines.append("    driver: depthai")
        lines.append(f"    url: depthai://{mxid}")
    for serial_no in cams.get("realsense") or []:
        lines.append(f"  {name('camera')}:")
        lines.append("    driver: realsense")
        lines.append(f"    url: realsense://{serial_no}")
    if len(lines) == 1:
        lines.append("  {}   # nothing identified: try --probe (serial) and --scan (CAN)")
    return "\n".join(lines)


def _print_tables(ports: list[SerialPort], cans: list[CanInterface], cams: dict[str, Any]) -> None:
    from rich.console import Console
    from rich.table import Table

    con = Console()
    t = Table(title="serial ports", title_justify="left")
    for col in ("port", "by-id", "usb", "serial", "guess", "probe"):
        t.add_column(col, overflow="fold")
    for p in ports:
        d = p.as_dict()
        probe = "" if p.probe is None else (
            f"{p.probe.kind} @ {p.probe.baudrate} Bd: {p.probe.detail}" if p.probe.baudrate
            else f"{p.probe.kind}: {p.probe.detail}")
        t.add_row(p.device, Path(p.by_id).name if p.by_id else "-", d["usb"] or "-",
                  p.serial_number or "-", p.guess or "-", probe or "(--probe to ask)")
    con.print(t)
    t = Table(title="CAN", title_justify="left")
    for col in ("interface", "node", "profile", "vendor", "product", "revision", "serial"):
        t.add_column(col)
    hexs = lambda v: "-" if v is None else f"0x{v:08X}"  # noqa: E731
    for c in cans:
        if c.error:
            t.add_row(c.url, f"error: {c.error}", "", "", "", "", "")
        elif c.nodes is None:
            t.add_row(c.url, "(--scan to find nodes)", "", "", "", "", "")
        elif not c.nodes:
            t.add_row(c.url, "no node answered", "", "", "", "", "")
        for n in c.nodes or []:
            t.add_row(c.url, str(n.node_id), n.profile or "-", hexs(n.vendor_id),
                      hexs(n.product_code), hexs(n.revision), hexs(n.serial))
    if not cans:
        t.add_row("none found (ip link show type can; --can URL names one)", "", "", "", "", "", "")
    con.print(t)
    if not cams:
        return
    oak = cams.get("oak") or []
    con.print("OAK (depthai): " + (", ".join(oak) if oak else "none found"))
    rs = cams.get("realsense")
    con.print("RealSense: " + (", ".join(rs) if rs else cams.get("realsense_note", "none found")))


def devices(
    probe: bool = typer.Option(False, "--probe", help="Ask each serial port what it is "
                               "(writes SCIP2.0/VV and Xbus ReqDID to it)."),
    scan: bool = typer.Option(False, "--scan", help="Find the CANopen nodes on every CAN "
                              "interface (SDO 0x1000 to all IDs, then 0x1018 identity)."),
    can_urls: list[str] | None = typer.Option(None, "--can", help="A CAN interface to list too, "
                                              "as in a vehicle file (repeatable)"),
    baud: list[int] | None = typer.Option(None, "--baud", help="Baud rates to probe "
                                          f"(repeatable; default {', '.join(map(str, DEFAULT_BAUDS))})"),
    as_json: bool = typer.Option(False, "--json", help="One JSON object instead of tables."),
    suggest: bool = typer.Option(False, "--suggest", help="Print a vehicle-file devices block "
                                 "with the /dev/serial/by-id paths."),
    cams: bool = typer.Option(True, "--cameras/--no-cameras", help="List OAK/RealSense cameras."),
    by_id_dir: Path = typer.Option(BY_ID_DIR, "--by-id-dir", hidden=True,
                                   envvar="AGRIHIL_BY_ID_DIR"),
) -> None:
    """List serial ports, CAN interfaces (and with --scan their CANopen nodes) and cameras."""
    ports = serial_ports(by_id_dir)
    if probe:
        bauds = tuple(baud) if baud else DEFAULT_BAUDS
        from concurrent.futures import ThreadPoolExecutor

        # ports are independent wires: ask them all at once (a silent one costs seconds)
        with ThreadPoolExecutor(max_workers=max(1, len(ports))) as pool:
            for p, found in zip(ports, pool.map(lambda q: probe_serial(q.device, bauds), ports)):
                p.probe = found
    cans = can_interfaces(can_urls or [])
    if scan:
        for c in cans:
            try:
                c.nodes = scan_can(c.url)
            except Exception as exc:  # python-can raises many kinds for an absent adapter
                c.error = f"{type(exc).__name__}: {exc}"
    found_cams = cameras() if cams else {}
    if as_json:
        typer.echo(json.dumps({"serial": [p.as_dict() for p in ports],
                               "can": [c.as_dict() for c in cans], "cameras": found_cams}))
    elif suggest:
        typer.echo(suggest_block(ports, cans, found_cams))
    else:
        _print_tables(ports, cans, found_cams)
