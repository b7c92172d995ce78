"""What the drivers of this build make of a vehicle config, checked before anything opens.

``config check`` runs these so that a file it calls OK is one ``record`` can start: each
device's options through its driver's own options model (unknown keys refused, like the rest
of the config), its URL parsed the way its transport will parse it (a ``baudrate=11520O`` is
an error here, not a traceback when the port opens), and conflicts between devices that share
a wire (two drives with one node ID on a CAN bus, two devices on one serial port).

Each function returns :class:`agrihil.config.ConfigProblem` items whose ``path`` is the YAML
path (``devices.gnss.url``); the caller adds line numbers.
"""

from __future__ import annotations

from collections import defaultdict
from typing import Any
from urllib.parse import parse_qsl, urlsplit

from pydantic import ValidationError

from agrihil.config import ConfigProblem, DriverType, Vehicle, problems_from
from agrihil.drivers.canopen_motor.bus import parse_can_url
from agrihil.drivers.registry import options_model
from agrihil.drivers.transport import LinkError, parse_url

CAN_DRIVERS = {DriverType.CIA402, DriverType.ROBOTEQ}
STREAM_DRIVERS = {DriverType.HOKUYO, DriverType.XSENS, DriverType.GNSS}
STREAM_SCHEMES = ("serial", "socket", "tcp", "pty", "mem")
# query parameters the transports read as numbers (transport.py, stream.py, canopen bus.py)
NUMERIC_PARAMS = ("baudrate", "wire_baudrate", "latency_ms", "bitrate", "data_bitrate")


def check_vehicle(vehicle: Vehicle) -> list[ConfigProblem]:
    """Every problem this build's drivers would meet with ``vehicle``, in file order."""
    out: list[ConfigProblem] = []
    for name, dev in vehicle.devices.items():
        out += check_options(name, dev.driver, dev.options)
        out += check_url(name, dev.driver, dev.url)
    return out + bus_conflicts(vehicle)


def check_options(name: str, kind: DriverType, options: dict[str, Any]) -> list[ConfigProblem]:
    try:
        options_model(kind).model_validate(options)
    except ValidationError as exc:
        return problems_from(exc, {}, ("devices", name, "options"))
    return []


def _problem(name: str, field: str, value: Any, expected: str) -> ConfigProblem:
    return ConfigProblem(path=f"devices.{name}.{field}", line=None, value=value, expected=expected)


def check_url(name: str, kind: DriverType, url: str) -> list[ConfigProblem]:
    """The URL as the device's transport will read it: scheme, host, port, numbers."""
    scheme = urlsplit(url).scheme
    if kind in STREAM_DRIVERS:
        if scheme not in STREAM_SCHEMES:
            return [_problem(name, "url", url, f"a {kind.value} device needs one of "
                                               f"{', '.join(s + '://' for s in STREAM_SCHEMES)}")]
        try:
            u = parse_url(url)
        except LinkError as exc:
            return [_problem(name, "url", url, str(exc).removeprefix(f"{url}: "))]
        if u.scheme in ("tcp", "socket") and (not u.host or u.port is None):
            return [_problem(name, "url", url, "tcp needs host and port (tcp://192.168.0.10:10940)")]
        if u.scheme in ("serial", "pty") and not (u.path.strip("/") or u.host):
            return [_problem(name, "url", url, f"{u.scheme} needs a device path "
                                               f"({u.scheme}:///dev/ttyUSB0)")]
    elif kind in CAN_DRIVERS:
        if scheme != "can":
            return [_problem(name, "url", url, f"a {kind.value} drive needs "
                                               "can://<interface>/<channel>")]
        try:
            parse_can_url(url)
        except ValueError as exc:
            return [_problem(name, "url", url, str(exc))]
    return [_problem(name, "url", url, f"query parameter {k}={v!r} is not a number")
            for k, v in parse_qsl(urlsplit(url).query) if k in NUMERIC_PARAMS and not _is_number(v)]


def _is_number(text: str) -> bool:
    try:
        float(text)
    except ValueError:
        return False
    return True


def bus_conflicts(vehicle: Vehicle) -> list[ConfigProblem]:
    """Two CAN drives with one node ID on one bus; two devices on one serial port."""
    out: list[ConfigProblem] = []
    nodes: dict[tuple[str, str], dict[int, str]] = defaultdict(dict)
    ports: dict[str, str] = {}
    for name, dev in vehicle.devices.items():
        if dev.driver in CAN_DRIVERS:
            try:
                bus = parse_can_url(dev.url)
            except ValueError:
                continue  # reported by check_url
            node = dev.options.get("node_id")
            if not isinstance(node, int):
                continue  # reported by check_options
            seen = nodes[(bus.interface, bus.channel)]
            if node in seen:
                out.append(_problem(name, "options.node_id", node, f"node ID {node} is already "
                                    f"{seen[node]}'s on {bus.interface}/{bus.channel}; every "
                                    "node on one bus needs its own ID"))
            else:
                seen[node] = name
        elif dev.driver in STREAM_DRIVERS and urlsplit(dev.url).scheme == "serial":
            port = urlsplit(dev.url).path
            if port in ports:
                out.append(_problem(name, "url", dev.url, f"serial port {port} is already "
                                    f"{ports[port]}'s; one port carries one device"))
            else:
                ports[port] = name
    return out
