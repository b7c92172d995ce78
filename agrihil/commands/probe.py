"""Ask what is behind a serial port or on a CAN wire, for `agrihil devices --probe/--scan`.

Serial (``probe_serial``): at each candidate baud rate, listen first (a GNSS receiver streams
NMEA/UBX/RTCM, an MTi in measurement mode streams MTData2), then ask: ``SCIP2.0`` + ``VV``
(a Hokuyo answers with its version fields; ``SCIP2.0`` is what the driver sends anyway, a
URG-04LX boots in SCIP 1.1) and Xbus ``ReqDID`` (an MTi answers DeviceID in either mode).
Bytes that decode as none of them at any rate mean a wrong baud rate or another protocol.
The project's own codecs judge the bytes, so a probe sees them as the drivers will.

CAN (``scan_can``): canopen's ``NodeScanner`` sends an SDO upload of 0x1000 to every node ID
and notes who answers (SDO, heartbeat, PDO, EMCY); each node found is asked for its device
type (0x1000) and identity (0x1018 sub 1–4) by SDO.
"""

from __future__ import annotations

import struct
import time
from dataclasses import asdict, dataclass, field
from typing import Any

# a USB CDC port (ttyACM: Hokuyo URG, u-blox USB) ignores the baud rate: one try is enough
DEFAULT_BAUDS = (115200, 921600, 460800, 230400, 38400, 9600)
SETTLE_S = 0.1  # what arrived before and while the port changed rate is dropped
MIN_FRAMES = 2  # a stream is believed after this many good frames (noise can fake one)


@dataclass
class Probe:
    """What answered on one serial port."""

    kind: str  # hokuyo | xsens | gnss | unknown | silent | error
    baudrate: int | None = None
    detail: str = ""
    bytes_seen: int = 0
    fields: dict[str, str] = field(default_factory=dict)

    def as_dict(self) -> dict[str, Any]:
        return asdict(self)


def _read_for(port: Any, seconds: float) -> bytes:
    end = time.monotonic() + seconds
    out = bytearray()
    while time.monotonic() < end:
        chunk = port.read(4096)
        if chunk:
            out += chunk
        else:
            time.sleep(0.01)
    return bytes(out)


def classify_stream(data: bytes) -> Probe | None:
    """A GNSS receiver or a measuring MTi from bytes it sent unasked; None if neither."""
    from agrihil.drivers.gnss import nmea, ubx
    from agrihil.drivers.xsens import xbus

    counts = {"nmea": 0, "ubx": 0, "rtcm": 0}
    for p in ubx.StreamSplitter().feed(data):
        # the splitter checks UBX and RTCM checksums; an NMEA line counts with a good one
        if p.protocol != "nmea" or (b"*" in p.raw and not isinstance(nmea.parse(p.raw), nmea.NmeaError)):
            counts[p.protocol] += 1
    gnss = {k: v for k, v in counts.items() if v}
    if sum(gnss.values()) >= MIN_FRAMES:
        return Probe("gnss", detail="streams " + ", ".join(f"{k.upper()} {v}" for k, v in gnss.items()),
                     fields={k: str(v) for k, v in gnss.items()})
    frames = xbus.XbusDecoder().feed(data)
    if sum(f.mid == xbus.MID.MTDATA2 for f in frames) >= MIN_FRAMES:
        return Probe("xsens", detail=f"streams MTData2 ({len(frames)} frames)")
    return None


def _ask_hokuyo(port: Any, wait_s: float) -> Probe | None:
    from agrihil.drivers.hokuyo import scip

    port.write(b"SCIP2.0\nVV\n")
    for r in scip.ScipDecoder().feed(_read_for(port, wait_s)):
        if r.command == "VV" and r.status == "00":
            info = scip.parse_info(r)
            # the model the driver needs (its step range and scan time), from the product name
            known = [m for m in scip.MODELS if m in info.get("PROD", "")]
            if known:
                info["model"] = max(known, key=len)
            return Probe("hokuyo", detail=f"{info.get('PROD', '?')} serial {info.get('SERI', '?')}",
                         fields=info)
    return None


def _ask_xsens(port: Any, wait_s: float) -> Probe | None:
    from agrihil.drivers.xsens import xbus

    port.write(xbus.encode_frame(xbus.MID.REQ_DID))
    for f in xbus.XbusDecoder().feed(_read_for(port, wait_s)):
        if f.mid == xbus.MID.DEVICE_ID and len(f.payload) >= 4:
            did = f"{struct.unpack('>I', f.payload[:4])[0]:08X}"
            return Probe("xsens", detail=f"MTi device ID {did}", fields={"device_id": did})
    return None


def probe_serial(path: str, bauds: tuple[int, ...] = DEFAULT_BAUDS, listen_s: float = 0.5,
                 wait_s: float = 0.3) -> Probe:
    """Identify the device on ``path``: listen, then ask, at each baud rate in turn."""
    import serial

    if "ttyACM" in path:
        bauds = bauds[:1]
    seen = 0
    for baud in bauds:
        try:
            port = serial.Serial(path, baud, timeout=0)
        except (serial.SerialException, OSError) as exc:
            return Probe("error", detail=f"cannot open: {exc}")
        with port:
            _read_for(port, SETTLE_S)  # bytes that crossed the rate change are noise
            data = _read_for(port, listen_s)
            seen += len(data)
            found = classify_stream(data) or _ask_hokuyo(port, wait_s) or _ask_xsens(port, wait_s)
        if found is not None:
            found.baudrate = baud
            found.bytes_seen = seen
            return found
    if seen:
        rates = ", ".join(str(b) for b in bauds)
        return Probe("unknown", bytes_seen=seen,
                     detail=f"{seen} bytes that decode as nothing at {rates} Bd: "
                            "wrong baud rate, or a protocol agrihil does not speak")
    return Probe("silent", detail="no bytes and no answer to VV or ReqDID (power? cable? "
                                  "device in another mode?)")


# --------------------------------------------------------------------------- CAN


@dataclass
class CanNode:
    node_id: int
    device_type: int | None = None
    vendor_id: int | None = None
    product_code: int | None = None
    revision: int | None = None
    serial: int | None = None

    @property
    def profile(self) -> str:
        """The CiA profile number in the low 16 bits of 0x1000 (402 = drive)."""
        return "" if self.device_type is None else f"CiA {self.device_type & 0xFFFF}"

    def as_dict(self) -> dict[str, Any]:
        d = asdict(self)
        d["profile"] = self.profile
        return d


def _u32(node: Any, index: int, sub: int) -> int | None:
    import canopen

    try:
        data = node.sdo.upload(index, sub)
    except (canopen.SdoError, OSError):
        return None
    return int.from_bytes(data[:4].ljust(4, b"\0"), "little")


def scan_can(url: str, wait_s: float = 0.5, sdo_timeout_s: float = 0.3) -> list[CanNode]:
    """The CANopen nodes answering on the ``can://`` URL, with their identity objects."""
    import canopen

    from agrihil.drivers.canopen_motor.bus import parse_can_url

    cu = parse_can_url(url)
    net = canopen.Network()
    net.connect(interface=cu.interface, channel=cu.channel, **cu.kwargs)
    try:
        net.scanner.search()
        time.sleep(wait_s)
        nodes = []
        for nid in sorted(set(net.scanner.nodes)):
            node = canopen.RemoteNode(nid, canopen.ObjectDictionary())
            node.sdo.RESPONSE_TIMEOUT = sdo_timeout_s
            net.add_node(node)
            ident = [_u32(node, 0x1018, s) for s in (1, 2, 3, 4)]
            nodes.append(CanNode(nid, _u32(node, 0x1000, 0), *ident))
        return nodes
    finally:
        net.disconnect()
