"""Xsens Xbus codec: frames, MTData2 items, output configuration, and ImuSample conversion.

Pure functions and one incremental decoder; no I/O. Written by hand because Xsens' own
library (XDA) is a C++ SDK with no Python wheel for this use, and the frame is small.

Wire facts (MTi Low-Level Communication Protocol):

- frame ``FA FF MID LEN DATA CS``; ``LEN = 0xFF`` means a 2-byte big-endian extended length
  follows; the checksum makes the sum of every byte after the preamble 0 (mod 256).
- MTData2 (MID 0x36) is a list of items ``XDI(2, BE) SIZE(1) DATA``. The low nibble of an
  XDI carries the format: bits 0–1 precision (0 Float32, 1 Fp12.20, 2 Fp16.32, 3 Float64),
  bits 2–3 the local frame of orientation outputs (0 ENU, 4 NED, 8 NWU).
- Fp12.20 is a signed 32-bit value / 2^20. Fp16.32 is 6 bytes: the 32-bit fraction first, then
  the signed 16-bit integer part; value = int + frac / 2^32.
- Quaternions are ``(q0, q1, q2, q3) = (w, x, y, z)`` rotating sensor (S) into local (L); the
  rotation matrix is sent column by column (a=R11, b=R21, c=R31, d=R12, ...); Euler angles are
  roll, pitch, yaw in degrees with R = Rz(yaw)·Ry(pitch)·Rx(roll).
- NED/NWU only change L (MTi user manual, "RotLocal"); sensor-frame data (acceleration, rate
  of turn, magnetic field) stay in S. Free acceleration is in L and is rotated too.
"""

from __future__ import annotations

import math
import struct
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from agrihil.messages import ImuSample, Quat, quat_from_rpy

PREAMBLE = 0xFA
BID = 0xFF
MAX_PAYLOAD = 4096  # longest legal MTData2 is ~2 kB; anything longer is a false preamble


class MID:
    WAKEUP = 0x3E
    WAKEUP_ACK = 0x3F
    GOTO_CONFIG = 0x30
    GOTO_CONFIG_ACK = 0x31
    GOTO_MEASUREMENT = 0x10
    GOTO_MEASUREMENT_ACK = 0x11
    REQ_DID = 0x00
    DEVICE_ID = 0x01
    INIT_MT_RESULTS = 0x03
    REQ_PRODUCT_CODE = 0x1C
    PRODUCT_CODE = 0x1D
    REQ_FW_REV = 0x12
    FIRMWARE_REV = 0x13
    SET_OUTPUT_CONFIGURATION = 0xC0
    OUTPUT_CONFIGURATION = 0xC1
    MTDATA2 = 0x36
    ERROR = 0x42
    RESET = 0x40
    RESET_ACK = 0x41


class XDI:
    TEMPERATURE = 0x0810
    UTC_TIME = 0x1010
    PACKET_COUNTER = 0x1020
    SAMPLE_TIME_FINE = 0x1060
    SAMPLE_TIME_COARSE = 0x1070
    QUATERNION = 0x2010
    ROTATION_MATRIX = 0x2020
    EULER_ANGLES = 0x2030
    BARO_PRESSURE = 0x3010
    DELTA_V = 0x4010
    ACCELERATION = 0x4020
    FREE_ACCELERATION = 0x4030
    RATE_OF_TURN = 0x8020
    DELTA_Q = 0x8030
    MAGNETIC_FIELD = 0xC020
    STATUS_BYTE = 0xE010
    STATUS_WORD = 0xE020


NAMES = {v: k.lower() for k, v in vars(XDI).items() if not k.startswith("_")}
INTEGER_ITEMS = {XDI.PACKET_COUNTER: ">H", XDI.SAMPLE_TIME_FINE: ">I", XDI.SAMPLE_TIME_COARSE: ">I",
                 XDI.BARO_PRESSURE: ">I", XDI.STATUS_BYTE: ">B", XDI.STATUS_WORD: ">I"}
FLOAT_COUNTS = {XDI.TEMPERATURE: 1, XDI.QUATERNION: 4, XDI.ROTATION_MATRIX: 9, XDI.EULER_ANGLES: 3,
                XDI.DELTA_V: 3, XDI.ACCELERATION: 3, XDI.FREE_ACCELERATION: 3, XDI.RATE_OF_TURN: 3,
                XDI.DELTA_Q: 4, XDI.MAGNETIC_FIELD: 3}
PRECISION_SIZE = {0: 4, 1: 4, 2: 6, 3: 8}
PRECISIONS = {"float32": 0, "fp1220": 1, "fp1632": 2, "float64": 3}
FRAMES = {"ENU": 0x0, "NED": 0x4, "NWU": 0x8}
FRAME_NAMES = {v: k for k, v in FRAMES.items()}


# --------------------------------------------------------------------------- frames


def checksum(body: bytes) -> int:
    """The byte that makes ``sum(body + cs) ≡ 0 (mod 256)``; body starts at BID."""
    return (-sum(body)) & 0xFF


def encode_frame(mid: int, payload: bytes = b"", bid: int = BID) -> bytes:
    n = len(payload)
    head = bytes([bid, mid, n]) if n < 0xFF else bytes([bid, mid, 0xFF, n >> 8, n & 0xFF])
    body = head + payload
    return bytes([PREAMBLE]) + body + bytes([checksum(body)])


@dataclass(frozen=True)
class Frame:
    mid: int
    payload: bytes
    bid: int = BID
    pending: int = 0  # bytes from the frame's first byte to the end of the read that completed it


class XbusDecoder:
    """Incremental: ``feed(bytes)`` returns complete frames; counts ``bad_checksum``,
    ``truncated`` (an impossible length) and ``skipped_bytes``; resyncs on the next preamble."""

    def __init__(self) -> None:
        self._buf = bytearray()
        self.counts = {"bad_checksum": 0, "truncated": 0, "skipped_bytes": 0}

    def feed(self, data: bytes) -> list[Frame]:
        """Complete frames of this read, each with ``pending``: how many bytes from its first
        byte (the preamble) to the end of ``data``, so a driver can tell when it began arriving."""
        buf = self._buf
        buf += data
        out: list[Frame] = []
        i = 0
        n = len(buf)
        while True:
            j = buf.find(b"\xfa\xff", i)
            if j < 0:
                keep = n - 1 if n and buf[-1] == PREAMBLE else n
                self.counts["skipped_bytes"] += keep - i
                i = keep
                break
            self.counts["skipped_bytes"] += j - i
            i = j
            if n - i < 4:
                break
            ln, hdr = buf[i + 3], 4
            if ln == 0xFF:
                if n - i < 6:
                    break
                ln, hdr = (buf[i + 4] << 8) | buf[i + 5], 6
                if ln > MAX_PAYLOAD:
                    self.counts["truncated"] += 1
                    self.counts["skipped_bytes"] += 1
                    i += 1
                    continue
            total = hdr + ln + 1
            if n - i < total:
                break
            if sum(buf[i + 1:i + total]) & 0xFF:
                self.counts["bad_checksum"] += 1
                self.counts["skipped_bytes"] += 1
                i += 1  # resync: the real frame may start inside this one
                continue
            out.append(Frame(buf[i + 2], bytes(buf[i + hdr:i + hdr + ln]), buf[i + 1], n - i))
            i += total
        del buf[:i]
        return out


# --------------------------------------------------------------------------- MTData2


def _decode_floats(data: bytes, precision: int) -> tuple[float, ...] | None:
    size = PRECISION_SIZE[precision]
    if len(data) % size:
        return None
    k = len(data) // size
    if precision == 0:
        return struct.unpack(f">{k}f", data)
    if precision == 3:
        return struct.unpack(f">{k}d", data)
    if precision == 1:
        return tuple(v / 1048576.0 for v in struct.unpack(f">{k}i", data))
    out = []
    for i in range(k):
        frac, whole = struct.unpack(">Ih", data[6 * i:6 * i + 6])
        out.append(whole + frac / 4294967296.0)
    return tuple(out)


def _encode_floats(values: tuple[float, ...] | list[float], precision: int) -> bytes:
    if precision == 0:
        return struct.pack(f">{len(values)}f", *values)
    if precision == 3:
        return struct.pack(f">{len(values)}d", *values)
    if precision == 1:
        return struct.pack(f">{len(values)}i",
                           *(max(-(1 << 31), min((1 << 31) - 1, round(v * 1048576.0))) for v in values))
    out = b""
    for v in values:
        fixed = max(-(1 << 47), min((1 << 47) - 1, round(v * 4294967296.0)))
        out += struct.pack(">Ih", fixed & 0xFFFFFFFF, fixed >> 32)
    return out


@dataclass
class MtData2:
    """Decoded MTData2 items by name (``quaternion``, ``acceleration``, ...), with each
    orientation item's local frame in ``frames`` and unknown items kept raw."""

    values: dict[str, Any] = field(default_factory=dict)
    frames: dict[str, str] = field(default_factory=dict)
    unknown: dict[int, bytes] = field(default_factory=dict)
    bad_items: int = 0

    def get(self, name: str) -> Any:
        return self.values.get(name)


def _usable(group: int, vals: tuple[float, ...]) -> bool:
    """Finite values, and an orientation that can be normalised: a Float32/Float64 item may carry
    NaN, inf or a quaternion whose squared norm overflows (or is 0), which would be published as
    NaN or (0, 0, 0, 0) (the NMEA path refuses such values the same way)."""
    if not all(math.isfinite(v) for v in vals):
        return False
    if group == XDI.QUATERNION:
        return 1e-12 < math.fsum(v * v for v in vals) < math.inf
    if group == XDI.ROTATION_MATRIX:  # entries are cosines; a little slack for rounding
        return all(abs(v) <= 1.001 for v in vals)
    return True


def decode_mtdata2(payload: bytes) -> MtData2:
    """Walk the items; a malformed item (size overrun, wrong size for its type, a non-finite
    value or an orientation that cannot be normalised) is counted, not kept."""
    out = MtData2()
    i, n = 0, len(payload)
    while i + 3 <= n:
        xdi = (payload[i] << 8) | payload[i + 1]
        size = payload[i + 2]
        data = payload[i + 3:i + 3 + size]
        i += 3 + size
        if len(data) < size:
            out.bad_items += 1
            break
        group = xdi & 0xFFF0
        if group in INTEGER_ITEMS:
            fmt = INTEGER_ITEMS[group]
            if len(data) != struct.calcsize(fmt):
                out.bad_items += 1
                continue
            out.values[NAMES[group]] = struct.unpack(fmt, data)[0]
        elif group in FLOAT_COUNTS:
            vals = _decode_floats(data, xdi & 0x3)
            if vals is None or len(vals) != FLOAT_COUNTS[group] or not _usable(group, vals):
                out.bad_items += 1
                continue
            name = NAMES[group]
            out.values[name] = vals[0] if group == XDI.TEMPERATURE else vals
            out.frames[name] = FRAME_NAMES.get(xdi & 0xC, "ENU")
        else:
            out.unknown[xdi] = data
    if i != n:
        out.bad_items += 1
    return out


def encode_item(xdi: int, value: Any) -> bytes:
    group = xdi & 0xFFF0
    if group in INTEGER_ITEMS:
        fmt = INTEGER_ITEMS[group]
        data = struct.pack(fmt, int(value) & ((1 << (8 * struct.calcsize(fmt))) - 1))
    else:
        vals = (value,) if not isinstance(value, (tuple, list, np.ndarray)) else tuple(value)
        data = _encode_floats(vals, xdi & 0x3)
    return struct.pack(">HB", xdi, len(data)) + data


def encode_mtdata2(items: list[tuple[int, Any]]) -> bytes:
    """The full MTData2 frame of ``(xdi, value)`` items."""
    return encode_frame(MID.MTDATA2, b"".join(encode_item(x, v) for x, v in items))


# --------------------------------------------------------------------------- output configuration


def encode_output_configuration(config: list[tuple[int, int]]) -> bytes:
    """Payload of SetOutputConfiguration: ``(xdi, rate_hz)`` pairs (0xFFFF = as fast as possible)."""
    return b"".join(struct.pack(">HH", x, r) for x, r in config)


def decode_output_configuration(payload: bytes) -> list[tuple[int, int]]:
    return [struct.unpack(">HH", payload[i:i + 4]) for i in range(0, len(payload) - 3, 4)]


# --------------------------------------------------------------------------- frames of reference


def qmul(a: Quat, b: Quat) -> Quat:
    ax, ay, az, aw = a
    bx, by, bz, bw = b
    return (aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw,
            aw * bw - ax * bx - ay * by - az * bz)


def qconj(q: Quat) -> Quat:
    return (-q[0], -q[1], -q[2], q[3])


def quat_from_matrix(m: np.ndarray) -> Quat:
    """(x, y, z, w) of a rotation matrix (Shepperd's method)."""
    tr = m[0, 0] + m[1, 1] + m[2, 2]
    if tr > 0:
        s = math.sqrt(tr + 1.0) * 2
        q = ((m[2, 1] - m[1, 2]) / s, (m[0, 2] - m[2, 0]) / s, (m[1, 0] - m[0, 1]) / s, 0.25 * s)
    elif m[0, 0] > m[1, 1] and m[0, 0] > m[2, 2]:
        s = math.sqrt(1.0 + m[0, 0] - m[1, 1] - m[2, 2]) * 2
        q = (0.25 * s, (m[0, 1] + m[1, 0]) / s, (m[0, 2] + m[2, 0]) / s, (m[2, 1] - m[1, 2]) / s)
    elif m[1, 1] > m[2, 2]:
        s = math.sqrt(1.0 + m[1, 1] - m[0, 0] - m[2, 2]) * 2
        q = ((m[0, 1] + m[1, 0]) / s, 0.25 * s, (m[1, 2] + m[2, 1]) / s, (m[0, 2] - m[2, 0]) / s)
    else:
        s = math.sqrt(1.0 + m[2, 2] - m[0, 0] - m[1, 1]) * 2
        q = ((m[0, 2] + m[2, 0]) / s, (m[1, 2] + m[2, 1]) / s, 0.25 * s, (m[1, 0] - m[0, 1]) / s)
    return _canonical(q)


def matrix_from_quat(q: Quat) -> np.ndarray:
    x, y, z, w = q
    return np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
                     [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
                     [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)]])


def _canonical(q: Quat) -> Quat:
    n = math.sqrt(sum(v * v for v in q)) or 1.0
    s = -1.0 if q[3] < 0 else 1.0
    return tuple(s * v / n for v in q)  # type: ignore[return-value]


_H = math.sqrt(0.5)
# rotation taking local-frame L coordinates to ENU: the transpose of Xsens' RotLocal
ENU_FROM: dict[str, Quat] = {"ENU": (0.0, 0.0, 0.0, 1.0),
                             "NED": (_H, _H, 0.0, 0.0),  # x=N→y, y=E→x, z=D→−z
                             "NWU": (0.0, 0.0, _H, _H)}  # +90° about up: x=N, y=W
_ENU_FROM_M = {k: matrix_from_quat(q) for k, q in ENU_FROM.items()}


def orientation_enu(d: MtData2) -> Quat | None:
    """Sensor-to-ENU orientation from whichever orientation item the packet carries."""
    if (q := d.get("quaternion")) is not None:
        w, x, y, z = q
        local: Quat = (x, y, z, w)
        frame = d.frames.get("quaternion", "ENU")
    elif (m := d.get("rotation_matrix")) is not None:
        local = quat_from_matrix(np.array(m, dtype=float).reshape(3, 3).T)  # sent column by column
        frame = d.frames.get("rotation_matrix", "ENU")
    elif (e := d.get("euler_angles")) is not None:
        local = quat_from_rpy(*(math.radians(v) for v in e))
        frame = d.frames.get("euler_angles", "ENU")
    else:
        return None
    return _canonical(qmul(ENU_FROM[frame], local))


def to_imu_sample(d: MtData2, *, stamp_ns: int, recv_ns: int, frame_id: str) -> ImuSample:
    """An MTData2 packet as an ImuSample: orientation in ENU, rad/s, m/s²."""
    def vec(name: str) -> tuple[float, float, float] | None:
        v = d.get(name)
        return None if v is None else (float(v[0]), float(v[1]), float(v[2]))

    free = vec("free_acceleration")
    if free is not None:
        free = tuple(float(v) for v in _ENU_FROM_M[d.frames.get("free_acceleration", "ENU")] @ free)  # type: ignore[assignment]
    status = d.get("status_word")
    if status is None and d.get("status_byte") is not None:
        status = d.get("status_byte")
    return ImuSample(stamp_ns=stamp_ns, recv_ns=recv_ns, frame_id=frame_id,
                     orientation=orientation_enu(d), angular_velocity=vec("rate_of_turn"),
                     linear_acceleration=vec("acceleration"), free_acceleration=free,
                     magnetic_field=vec("magnetic_field"), status_word=status,
                     packet_counter=d.get("packet_counter"), device_time=d.get("sample_time_fine"))


def imu_items(sample: ImuSample | None, config: list[tuple[int, int]], *, packet_counter: int,
              sample_time_fine: int, status_word: int = 0) -> list[tuple[int, Any]]:
    """Device side: the MTData2 items of ``config`` (XDIs with format bits) for one sample."""
    items: list[tuple[int, Any]] = []
    q_enu = sample.orientation if sample and sample.orientation else (0.0, 0.0, 0.0, 1.0)
    for xdi, _rate in config:
        group, frame = xdi & 0xFFF0, FRAME_NAMES.get(xdi & 0xC, "ENU")
        q_local = _canonical(qmul(qconj(ENU_FROM[frame]), q_enu))
        if group == XDI.PACKET_COUNTER:
            items.append((xdi, packet_counter & 0xFFFF))
        elif group == XDI.SAMPLE_TIME_FINE:
            items.append((xdi, sample_time_fine & 0xFFFFFFFF))
        elif group == XDI.STATUS_WORD:
            items.append((xdi, sample.status_word if sample and sample.status_word is not None
                          else status_word))
        elif group == XDI.QUATERNION:
            x, y, z, w = q_local
            items.append((xdi, (w, x, y, z)))
        elif group == XDI.ROTATION_MATRIX:
            items.append((xdi, tuple(matrix_from_quat(q_local).T.reshape(-1))))
        elif group == XDI.EULER_ANGLES:
            from agrihil.messages import rpy_from_quat

            items.append((xdi, tuple(math.degrees(v) for v in rpy_from_quat(q_local))))
        elif group in (XDI.ACCELERATION, XDI.RATE_OF_TURN, XDI.MAGNETIC_FIELD, XDI.FREE_ACCELERATION):
            attr = {XDI.ACCELERATION: "linear_acceleration", XDI.RATE_OF_TURN: "angular_velocity",
                    XDI.MAGNETIC_FIELD: "magnetic_field",
                    XDI.FREE_ACCELERATION: "free_acceleration"}[group]
            v = getattr(sample, attr, None) if sample else None
            v = (0.0, 0.0, 0.0) if v is None else v
            if group == XDI.FREE_ACCELERATION:
                v = tuple(_ENU_FROM_M[frame].T @ np.asarray(v, dtype=float))
            items.append((xdi, tuple(float(a) for a in v)))
        elif group == XDI.TEMPERATURE:
            items.append((xdi, 25.0))
    return items


def encode_imu_sample(sample: ImuSample, config: list[tuple[int, int]], *, packet_counter: int,
                      sample_time_fine: int) -> bytes:
    """Pure encoder for replay/re-encoding: one ImuSample as one MTData2 frame."""
    return encode_mtdata2(imu_items(sample, config, packet_counter=packet_counter,
                                    sample_time_fine=sample_time_fine))
