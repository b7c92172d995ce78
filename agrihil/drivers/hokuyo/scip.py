"""SCIP 2.0 codec (Hokuyo URG/UST/UTM): character encoding, line checksums, reply framing,
range/intensity/multi-echo data, and the encoders an emulator (or a bag re-encoder) needs.

Pure functions and one incremental decoder; no I/O, no clock. Written by hand because no
maintained Python SCIP library exists (urg_library is C, urg_node C++).

Wire facts (SCIP 2.0 specification):

- n-character encoding: each character carries 6 bits, ``char - 0x30``, most significant first
  (``"CB"`` = 1234, ``"1Dh"`` = 5432, ``"m2@0"`` = 16000000).
- every reply line after the echo ends in a checksum ``((sum of the line's bytes) & 0x3F) +
  0x30`` and LF; the 6-bit sum cannot see a flip of bit 6 or 7 (it changes the sum by a
  multiple of 64), so the decoder also rejects any byte of an encoded line outside
  0x30–0x6F (``&`` too in multi-echo data): a flip of bit 6 or 7 always leaves that range,
  except ``f`` ↔ ``&`` in multi-echo data; in VV/PP/II lines ``NAME:value;X`` the checksum covers ``NAME:value`` (not the
  ``;``).
- a reply is: echo of the command, status line (2 chars + checksum), body lines, one empty line.
  Data blocks are split into lines of at most 64 characters, each with its own checksum, and a
  3-character value may straddle two lines.

A corrupted scan is not always dropped (a departure from "a corrupted reply is dropped", kept
for every other reply): a URG-04LX MD reply is 2137 bytes, so at one byte error in 1000 only
0.999^2137 ≈ 12 % of whole scans survive the wire. Each 64-character data line ("block") has its
own checksum, so a block that fails it, or holds a byte outside 0x30–0x6F, marks only the steps
whose characters it carries as "no return" (range 0, the device's own error code), counted as
``bad_block``; the scan is kept while at most ``max_bad_block_ratio`` of its blocks failed (at
1e-3 a scan has 2 bad blocks on average and 14 % of scans 4 or more: those are dropped, as
they cost the row estimate more than they give, see ``MAX_BAD_BLOCK_RATIO``). The loss stays
local because a fixed-width scan's layout follows from its request: a reply whose length is
the one the request implies is cut into lines *by position*, not at its LFs, so a flipped LF
(two lines joined) or a byte flipped into LF (a line split) costs one block at most, not the
scan (``reframed``). When the decoder knows the request it sent
(``expected_echo``, set by the driver), a stream reply of the right length whose echo differs
from it in at most ``ECHO_REPAIR_MAX`` bytes is taken as its reply (``repaired_echo``: the echo
has no checksum), and a failed status line with a sound echo and timestamp is taken as the
status the data implies (``repaired_status``); every repair is counted, and the wire's bytes
stay as they were in the recording. Still dropped: a failed timestamp (the scan's time places
every point; it is not guessed), too many bad blocks (counted as ``bad_checksum``/``bad_char``),
a reply of another length, and any bad block in multi-echo data (its ``&`` markers make a
step's position depend on every byte before it). What no check can see: two flips in one line
whose sums cancel modulo 64 and that both stay inside 0x30–0x6F pass as good data.
- status ``00`` = command accepted, ``99`` = data of a running MD/ME/MS stream.
- the timestamp is 4-character, a 24-bit millisecond counter that wraps every 4.66 h.
- steps increase counter-clockwise seen from above; step ``AFRT`` is straight ahead, so the
  REP-103 angle of step ``s`` is ``(s - AFRT) * 2π / ARES`` (no axis conversion needed).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from agrihil.messages import LaserScan

LINE_MAX = 64
TIMESTAMP_MODULUS = 1 << 24
MAX_BUFFER = 1 << 16  # a reply longer than this is garbage: drop it rather than stall
ENCODED = bytes(range(0x30, 0x70))  # every byte an n-character value or its checksum can be
MULTI_ECHO = (b"ME", b"GE", b"HD", b"HE", b"ND", b"NE")  # data where '&' marks an extra echo
# share of a scan's data blocks that may fail before it is dropped (3 of a URG-04LX's 32): a
# blanked block is 21 steps, 7.4°, often a plant cut in half, and keeping scans with 4-16 bad
# blocks made the LiDAR rows' estimate worse than losing them (rice weeder, LiDAR link alone
# corrupted at 1e-3, 12 s: p95 2.05 cm at a 25 % or 50 % limit, 1.62 at 10 %; clean 1.67)
MAX_BAD_BLOCK_RATIO = 0.1
# echo bytes that may differ from the command sent (at 1e-3, 1.5 % of 15-byte echoes have one)
ECHO_REPAIR_MAX = 2
FIXED_WIDTH = ("MD", "MS", "GD", "GS")  # every step the same number of characters


# --------------------------------------------------------------------------- primitives


def checksum(data: bytes) -> int:
    return (sum(data) & 0x3F) + 0x30


def encode_int(value: int, chars: int) -> bytes:
    """``value`` in ``chars`` 6-bit characters (clipped to what fits)."""
    value = max(0, min(int(value), (1 << (6 * chars)) - 1))
    return bytes(((value >> (6 * (chars - 1 - i))) & 0x3F) + 0x30 for i in range(chars))


def decode_int(data: bytes) -> int:
    v = 0
    for b in data:
        v = (v << 6) | ((b - 0x30) & 0x3F)
    return v


def line(payload: bytes) -> bytes:
    return payload + bytes([checksum(payload)]) + b"\n"


def decode_values(data: bytes, chars: int) -> np.ndarray:
    """A run of ``chars``-encoded values (vectorised), as int64; a ragged tail is dropped."""
    n = len(data) // chars
    arr = (np.frombuffer(data[: n * chars], dtype=np.uint8).astype(np.int64) - 0x30) & 0x3F
    arr = arr.reshape(n, chars)
    out = np.zeros(n, dtype=np.int64)
    for i in range(chars):
        out = (out << 6) | arr[:, i]
    return out


def encode_values(values: np.ndarray, chars: int) -> bytes:
    v = np.clip(np.asarray(values, dtype=np.int64), 0, (1 << (6 * chars)) - 1)
    cols = [((v >> (6 * (chars - 1 - i))) & 0x3F) + 0x30 for i in range(chars)]
    return np.stack(cols, axis=1).astype(np.uint8).tobytes()


def data_line_sizes(total: int) -> list[int]:
    """Payload lengths of the lines a ``total``-character data block is sent in."""
    return [min(LINE_MAX, total - i) for i in range(0, total, LINE_MAX)]


def data_lines(data: bytes) -> bytes:
    """A data block as lines of at most 64 characters, each with its checksum."""
    return b"".join(line(data[i:i + LINE_MAX]) for i in range(0, len(data), LINE_MAX))


# --------------------------------------------------------------------------- replies


@dataclass
class Reply:
    """One decoded reply block."""

    echo: bytes  # the command as echoed (e.g. b"MD0044072501000")
    status: str  # "00", "99", "0E", ...
    body: list[bytes] = field(default_factory=list)  # body lines without checksum
    bad_lines: int = 0
    pending: int = 0  # bytes from the reply's first byte to the end of the read that completed it
    bad_blocks: tuple[int, ...] = ()  # data lines (0 = first after the timestamp) that failed
    repairs: tuple[str, ...] = ()  # "reframed", "repaired_echo", "repaired_status" (module doc)

    @property
    def command(self) -> str:
        return self.echo[:2].decode("ascii", "replace")

    @property
    def ok(self) -> bool:
        return self.status in ("00", "99")


@dataclass(frozen=True)
class ScanRequest:
    """Parameters of an MD/MS/GD/GS/ME/HE/GE/HD command, parsed from its echo."""

    command: str
    first: int
    last: int
    cluster: int
    interval: int = 0
    remaining: int = 0

    @property
    def chars(self) -> int:
        return 2 if self.command in ("MS", "GS") else 3

    @property
    def count(self) -> int:
        return (self.last - self.first) // max(1, self.cluster) + 1

    def echo(self) -> bytes:
        e = f"{self.command}{self.first:04d}{self.last:04d}{self.cluster:02d}"
        if self.command in CONTINUOUS:
            e += f"{self.interval:01d}{self.remaining:02d}"
        return e.encode()


SCAN_COMMANDS = ("MD", "MS", "GD", "GS", "ME", "GE", "HD", "HE", "ND", "NE")
CONTINUOUS = ("MD", "MS", "ME", "HD", "HE", "ND", "NE")  # echo carries interval + remaining
WITH_INTENSITY = ("ME", "GE", "HE", "NE")  # each value: 3-char range + 3-char intensity


def parse_scan_request(echo: bytes) -> ScanRequest | None:
    try:
        cmd = echo[:2].decode("ascii")
        if cmd not in SCAN_COMMANDS or len(echo) < 12:
            return None
        first, last, cluster = int(echo[2:6]), int(echo[6:10]), int(echo[10:12])
        interval = remaining = 0
        if cmd in CONTINUOUS:
            if len(echo) < 15:
                return None
            interval, remaining = int(echo[12:13]), int(echo[13:15])
        return ScanRequest(cmd, first, last, max(1, cluster), interval, remaining)
    except (ValueError, UnicodeDecodeError):
        return None


def encode_reply(echo: bytes, status: str, body: list[bytes] | None = None,
                 raw_body: bytes = b"") -> bytes:
    """Echo, status line, body lines (each gets its checksum) or a pre-encoded body, blank line."""
    out = echo + b"\n" + line(status.encode())
    for b in body or ():
        out += line(b)
    return out + raw_body + b"\n"


def encode_info(echo: bytes, fields: list[tuple[str, str]]) -> bytes:
    """A VV/PP/II reply: ``NAME:value;X`` with the checksum over ``NAME:value``."""
    out = echo + b"\n" + line(b"00")
    for k, v in fields:
        payload = f"{k}:{v}".encode()
        out += payload + b";" + bytes([checksum(payload)]) + b"\n"
    return out + b"\n"


def parse_info(reply: Reply) -> dict[str, str]:
    out = {}
    for b in reply.body:
        text = b.decode("ascii", "replace").rstrip(";")
        k, sep, v = text.partition(":")
        if sep:
            out[k] = v
    return out


class ScipDecoder:
    """Incremental: ``feed(bytes)`` returns complete replies; counts what it had to drop.

    A reply ends at an empty line. A line with a bad checksum, or (outside VV/PP/II text) with a
    byte no SCIP character can be, is counted and the whole reply is dropped; decoding resumes
    at the next reply boundary. The exception is a scan (see the module doc): up to
    ``max_bad_block_ratio`` of its data lines may fail, and the reply is kept with
    ``bad_blocks``; its lines are cut by position, and with ``expected_echo`` set a corrupted
    echo or status line is repaired. ``counts`` keys: ``bad_checksum``, ``bad_char``,
    ``bad_block`` (data lines of kept scans), ``reframed``, ``repaired_echo``,
    ``repaired_status`` (replies kept by a repair), ``truncated`` (a reply too short or
    over-long), ``skipped_bytes``.
    """

    def __init__(self, max_bad_block_ratio: float = MAX_BAD_BLOCK_RATIO,
                 expected_echo: bytes = b"") -> None:
        self._buf = bytearray()
        self._searched = 0  # bytes of _buf already known to hold no reply end
        self.max_bad_block_ratio = max_bad_block_ratio
        self.expected_echo = expected_echo  # the scan command the host sent, b"": none known
        self.counts = {"bad_checksum": 0, "bad_char": 0, "bad_block": 0, "reframed": 0,
                       "repaired_echo": 0, "repaired_status": 0, "truncated": 0,
                       "skipped_bytes": 0}
        self.bad_replies: list[Reply] = []
        self.dropped_echo = b""  # echo of the last reply dropped (bad checksum or character)

    def feed(self, data: bytes) -> list[Reply]:
        """Complete replies of this read, each with ``pending``: how many bytes (CR not counted)
        from its first byte to the end of ``data``, so a driver can tell when it began arriving.
        Each byte is searched once: a read resumes the search for the blank line where the last
        one stopped (garbage fed a byte at a time would otherwise cost O(n²) up to MAX_BUFFER)."""
        buf = self._buf
        buf += data.replace(b"\r", b"")
        out: list[Reply] = []
        start = 0
        while True:
            while buf[start:start + 1] == b"\n":  # stray blank lines before a reply
                start += 1
            end = buf.find(b"\n\n", max(start, self._searched - 1))
            if end < 0:
                break
            pending = len(buf) - start
            block = bytes(buf[start:end])
            start = self._searched = end + 2
            reply = self._parse_block(block)
            if reply is not None:
                reply.pending = pending
                out.append(reply)
        del buf[:start]  # once per read, not once per reply
        self._searched = len(buf)
        if len(buf) > MAX_BUFFER:
            self.counts["truncated"] += 1
            self.counts["skipped_bytes"] += len(buf)
            buf.clear()
            self._searched = 0
        return out

    def _parse_block(self, block: bytes) -> Reply | None:
        lines, framed, repairs = self._frame_scan(block)
        if len(lines) < 2 or not lines[1]:
            self.counts["truncated"] += 1
            self.counts["skipped_bytes"] += len(block) + 2
            return None
        echo, status_line = lines[0], lines[1]
        # SCIP 1.1 firmware answers "SCIP2.0" with a bare "0" (no checksum) before switching
        header = [_status_fault(status_line)]
        body, faults = self._body(echo, lines[2:])
        if header[0] and framed and faults[:1] == [""] and echo == self.expected_echo and \
                "repaired_echo" not in repairs:
            # the echo the host sent, the timestamp sound, a body of the request's length:
            # the device sent its data status (a reply with any other status has no data)
            status_line, header = (b"99" if echo[:2] in CONTINUOUS_B else b"00"), [""]
            repairs += ("repaired_status",)
        header = [f for f in header if f]
        status = status_line[:2].decode("ascii", "replace")
        if _is_scan_data(echo, status, body):
            header += [f for f in faults[:1] if f]  # the timestamp line belongs to the header
            faults = faults[1:]
            blocks = tuple(i for i, f in enumerate(faults) if f)
            if blocks and not header and echo[:2] not in MULTI_ECHO and \
                    len(blocks) <= self.max_bad_block_ratio * len(faults):
                self._count_repairs(repairs)
                self.counts["bad_block"] += len(blocks)
                return Reply(echo, status, body, len(blocks), bad_blocks=blocks, repairs=repairs)
        faults = header + [f for f in faults if f]
        if not faults:
            self._count_repairs(repairs)
            return Reply(echo, status, body, repairs=repairs)
        self.counts["bad_checksum"] += faults.count("checksum")
        self.counts["bad_char"] += faults.count("char")
        self.dropped_echo = echo
        self.counts["skipped_bytes"] += len(block) + 2
        if len(self.bad_replies) < 16:
            self.bad_replies.append(Reply(echo, status, body, len(faults)))
        return None

    def _frame_scan(self, block: bytes) -> tuple[list[bytes], bool, tuple[str, ...]]:
        """The block's lines, whether they were cut by position, and the repairs (module doc)
        that took: cut where a fixed-width scan request puts them when the block has that
        request's length, else at its LFs."""
        lines = block.split(b"\n")
        echo, repairs = lines[0], ()
        expected = self.expected_echo
        if expected and echo != expected and len(block) > len(expected):
            wrong = _differing(block[:len(expected)], expected)
            if wrong <= ECHO_REPAIR_MAX:  # 0: only the LF after it flipped
                echo, repairs = expected, ("repaired_echo",) if wrong else ()
        req = parse_scan_request(echo)
        if req is None or req.command not in FIXED_WIDTH:
            return lines, False, ()
        sizes = [len(echo), 3, 5] + [n + 1 for n in data_line_sizes(req.count * req.chars)]
        if len(block) != sum(sizes) + len(sizes) - 1:
            return lines, False, ()
        cut, pos = [], 0
        for n in sizes:
            cut.append(block[pos:pos + n])
            pos += n + 1
        cut[0] = echo
        if not repairs and cut != lines:
            repairs = ("reframed",)
        return cut, True, repairs

    def _count_repairs(self, repairs: tuple[str, ...]) -> None:
        for r in repairs:
            self.counts[r] += 1

    @staticmethod
    def _body(echo: bytes, lines: list[bytes]) -> tuple[list[bytes], list[str]]:
        """Body payloads (checksum cut off) and per line ``""``, ``"checksum"`` or ``"char"``."""
        body: list[bytes] = []
        faults: list[str] = []
        info = echo[:2] in (b"VV", b"PP", b"II")  # NAME:value;X, checksum without the ';'
        valid = ENCODED + (b"&" if echo[:2] in MULTI_ECHO else b"")
        for ln in lines:
            if not ln:
                continue
            if info and len(ln) >= 3 and ln[-2] == 0x3B:
                payload, ok = ln[:-1], ln[-1] == checksum(ln[:-2])
            else:
                payload, ok = ln[:-1], len(ln) >= 2 and ln[-1] == checksum(ln[:-1])
            if not ok:
                faults.append("checksum")
            elif not info and ln.translate(None, valid):  # bytes left once SCIP's are deleted
                faults.append("char")
            else:
                faults.append("")
            body.append(payload)
        return body, faults


CONTINUOUS_B = tuple(c.encode() for c in CONTINUOUS)


def _status_fault(status_line: bytes) -> str:
    """``""``, ``"checksum"`` or ``"char"`` for a status line (SCIP 1.1's bare ``0`` is sound)."""
    if len(status_line) == 3 and status_line[2] != checksum(status_line[:2]):
        return "checksum"
    if status_line.translate(None, ENCODED):
        return "char"
    return ""


def _differing(a: bytes, b: bytes) -> int:
    """Bytes that differ between two equally long strings."""
    return sum(x != y for x, y in zip(a, b))


def _is_scan_data(echo: bytes, status: str, body: list[bytes]) -> bool:
    """A reply carrying a scan: a scan command's echo, status 00/99, timestamp + data lines."""
    return echo[:2].decode("ascii", "replace") in SCAN_COMMANDS and status in ("00", "99") \
        and len(body) >= 2


# --------------------------------------------------------------------------- scan data


@dataclass(frozen=True)
class ScanData:
    """A decoded scan reply in device units."""

    request: ScanRequest
    timestamp_ms: int
    ranges_mm: np.ndarray  # (N,) first echo
    intensities: np.ndarray | None = None
    echoes_mm: np.ndarray | None = None  # (N, k), 0 where absent


def _split_echoes(data: bytes, group: int) -> tuple[list[list[int]], list[list[int]]]:
    """Multi-echo data: per step ``group``-char values, extra echoes prefixed by ``&``."""
    ranges: list[list[int]] = []
    intens: list[list[int]] = []
    i, n = 0, len(data)
    with_intensity = group == 6
    while i + 3 <= n:
        extra = data[i] == 0x26  # '&'
        if extra:
            i += 1
            if i + group > n:
                break
        if i + group > n:
            break
        r = decode_int(data[i:i + 3])
        it = decode_int(data[i + 3:i + 6]) if with_intensity else 0
        i += group
        if extra and ranges:
            ranges[-1].append(r)
            intens[-1].append(it)
        else:
            ranges.append([r])
            intens.append([it])
    return ranges, intens


def decode_scan(reply: Reply) -> ScanData | None:
    """The scan of an MD/GD/MS/GS/ME/GE/HD/HE reply, or None (not a scan, or malformed)."""
    req = parse_scan_request(reply.echo)
    if req is None or reply.status not in ("00", "99") or len(reply.body) < 1:
        return None
    if req.command in CONTINUOUS and reply.status == "00":
        return None  # the acknowledgement of a stream request carries no data
    ts_line = reply.body[0]
    if len(ts_line) != 4:
        return None
    ts = decode_int(ts_line)
    data = b"".join(reply.body[1:])
    cmd = req.command
    if cmd in ("MD", "MS", "GD", "GS"):
        chars = req.chars
        if len(data) != req.count * chars:
            return None
        ranges = decode_values(data, chars)
        if reply.bad_blocks:
            if not _blanked(ranges, reply.body[1:], reply.bad_blocks, chars):
                return None
        return ScanData(req, ts, ranges)
    if reply.bad_blocks:
        return None  # multi-echo: the decoder never keeps one with bad blocks; a caller might
    group = 6 if cmd in WITH_INTENSITY else 3
    r, it = _split_echoes(data, group)
    if len(r) != req.count:
        return None
    k = max(len(x) for x in r) if r else 1
    echoes = np.zeros((len(r), k), dtype=np.int64)
    for j, x in enumerate(r):
        echoes[j, : len(x)] = x
    intens = np.array([x[0] for x in it], dtype=np.int64) if group == 6 else None
    return ScanData(req, ts, echoes[:, 0].copy(), intens, echoes)


def _blanked(values: np.ndarray, lines: list[bytes], bad: tuple[int, ...], chars: int) -> bool:
    """Set the steps whose characters lie in a bad data line to 0 ("no return"), in place.
    False when the lines are not the 64-character blocks the device sends (a flipped LF joins
    or splits lines): then no step's position can be trusted."""
    total = len(values) * chars
    if [len(ln) for ln in lines] != data_line_sizes(total):
        return False
    for b in bad:
        lo, hi = b * LINE_MAX, min(total, (b + 1) * LINE_MAX)
        values[lo // chars:(hi + chars - 1) // chars] = 0
    return True


def encode_scan(req: ScanRequest, status: str, timestamp_ms: int, ranges_mm: np.ndarray,
                intensities: np.ndarray | None = None, echoes_mm: np.ndarray | None = None) -> bytes:
    """Device side: the reply bytes of one scan for request ``req``."""
    cmd = req.command
    if cmd in ("MD", "MS", "GD", "GS"):
        data = encode_values(ranges_mm, req.chars)
    else:
        with_int = cmd in WITH_INTENSITY
        ech = echoes_mm if echoes_mm is not None else np.asarray(ranges_mm)[:, None]
        inten = np.zeros(len(ech), dtype=np.int64) if intensities is None else np.asarray(intensities)
        parts = []
        for j in range(len(ech)):
            vals = [v for v in ech[j] if v > 0] or [0]
            for e, v in enumerate(vals):
                parts.append((b"&" if e else b"") + encode_int(v, 3)
                             + (encode_int(inten[j] if e == 0 else 0, 3) if with_int else b""))
        data = b"".join(parts)
    return (req.echo() + b"\n" + line(status.encode())
            + line(encode_int(timestamp_ms % TIMESTAMP_MODULUS, 4)) + data_lines(data) + b"\n")


# --------------------------------------------------------------------------- device model


@dataclass(frozen=True)
class ScannerParams:
    """What PP reports, plus the identity VV/II report."""

    model: str
    dmin_mm: int
    dmax_mm: int
    ares: int
    amin: int
    amax: int
    afrt: int
    scan_rpm: int
    vendor: str = "Hokuyo Automatic Co.,Ltd."
    product: str = ""
    firmware: str = ""
    serial: str = "H0000000"
    intensity: bool = False
    error_below_mm: int = 20  # values below are error codes, not ranges

    def angle_of(self, step: float) -> float:
        """REP-103 angle (rad, counter-clockwise, 0 ahead) of a step."""
        return (step - self.afrt) * 2.0 * math.pi / self.ares

    @property
    def scan_time_s(self) -> float:
        return 60.0 / self.scan_rpm

    def pp_fields(self) -> list[tuple[str, str]]:
        return [("MODL", self.model), ("DMIN", str(self.dmin_mm)), ("DMAX", str(self.dmax_mm)),
                ("ARES", str(self.ares)), ("AMIN", str(self.amin)), ("AMAX", str(self.amax)),
                ("AFRT", str(self.afrt)), ("SCAN", str(self.scan_rpm))]

    def vv_fields(self) -> list[tuple[str, str]]:
        return [("VEND", self.vendor), ("PROD", self.product), ("FIRM", self.firmware),
                ("PROT", "SCIP 2.0"), ("SERI", self.serial)]

    @classmethod
    def from_pp(cls, pp: dict[str, str], base: ScannerParams) -> ScannerParams:
        def num(k: str, default: int) -> int:
            try:
                return int(pp.get(k, default))
            except ValueError:
                return default

        return ScannerParams(
            model=pp.get("MODL", base.model), dmin_mm=num("DMIN", base.dmin_mm),
            dmax_mm=num("DMAX", base.dmax_mm), ares=max(1, num("ARES", base.ares)),
            amin=num("AMIN", base.amin), amax=num("AMAX", base.amax), afrt=num("AFRT", base.afrt),
            scan_rpm=max(1, num("SCAN", base.scan_rpm)), vendor=base.vendor,
            product=base.product, firmware=base.firmware, serial=base.serial,
            intensity=base.intensity, error_below_mm=base.error_below_mm)


MODELS: dict[str, ScannerParams] = {
    # URG-04LX: 240°, 682 readings (steps 44..725), front 384, 1024 per turn, 10 Hz
    "URG-04LX": ScannerParams("URG-04LX", 20, 5600, 1024, 44, 725, 384, 600,
                              product="SOKUIKI Sensor URG-04LX", firmware="3.4.03"),
    "URG-04LX-UG01": ScannerParams("URG-04LX-UG01(Simple-URG)(Hokuyo Automatic Co.,Ltd.)", 20,
                                   5600, 1024, 44, 725, 384, 600,
                                   product="SOKUIKI Sensor URG-04LX-UG01", firmware="3.4.03"),
    # UST-10LX: 270°, 1081 readings, 0.25°, 40 Hz, Ethernet 192.168.0.10:10940, intensity
    "UST-10LX": ScannerParams("UST-10LX", 20, 30000, 1440, 0, 1080, 540, 2400,
                              product="Scanning Laser Range Finder UST-10LX", firmware="1.0.4",
                              intensity=True),
    "UTM-30LX": ScannerParams("UTM-30LX", 23, 60000, 1440, 0, 1080, 540, 2400,
                              product="SOKUIKI Sensor TOP-URG UTM-30LX", firmware="1.20",
                              intensity=True),
}


def scan_to_laserscan(scan: ScanData, params: ScannerParams, *, stamp_ns: int, recv_ns: int,
                      frame_id: str, device_time: int | None = None) -> LaserScan:
    """Device units to a REP-103 LaserScan. ``stamp_ns`` is the time of the first reported step.

    Ranges below DMIN (error codes) or above DMAX are NaN; each cluster takes the angle of
    its first step (as urg_library does).
    """
    req = scan.request
    ranges = scan.ranges_mm.astype(np.float32) / 1000.0
    bad = (scan.ranges_mm < max(params.dmin_mm, params.error_below_mm)) | (scan.ranges_mm > params.dmax_mm)
    ranges[bad] = np.nan
    step_s = params.scan_time_s / params.ares
    echoes = None
    if scan.echoes_mm is not None and scan.echoes_mm.shape[1] > 1:
        echoes = scan.echoes_mm.astype(np.float32) / 1000.0
        echoes[(scan.echoes_mm < params.dmin_mm) | (scan.echoes_mm > params.dmax_mm)] = np.nan
    return LaserScan(
        stamp_ns=stamp_ns, recv_ns=recv_ns, frame_id=frame_id,
        angle_min=params.angle_of(req.first),
        angle_increment=req.cluster * 2.0 * math.pi / params.ares,
        time_increment_s=req.cluster * step_s, scan_time_s=params.scan_time_s,
        range_min=params.dmin_mm / 1000.0, range_max=params.dmax_mm / 1000.0,
        ranges=ranges,
        intensities=None if scan.intensities is None else scan.intensities.astype(np.float32),
        echoes=echoes, device_time=device_time if device_time is not None else scan.timestamp_ms)


def laserscan_to_steps(scan: LaserScan | None, params: ScannerParams,
                       req: ScanRequest) -> tuple[np.ndarray, np.ndarray | None]:
    """Device side: a LaserScan resampled onto the requested steps, in mm (0 = no return).

    Works for any source scan (another scanner's angles, a foreign bag): each step takes the
    nearest source beam; steps outside the source's field of view report no return; a
    cluster of steps reports the smallest valid range among them (as the device does).
    """
    n, c = req.count, max(1, req.cluster)
    if scan is None or len(scan.ranges) == 0:
        return np.zeros(n, dtype=np.int64), None
    # every underlying step of every cluster; a cluster reports the smallest of its steps
    steps = (req.first + c * np.arange(n))[:, None] + np.arange(c)[None, :]
    steps = np.minimum(steps, req.last)
    angles = (steps - params.afrt) * 2.0 * math.pi / params.ares
    idx = np.round((angles - scan.angle_min) / scan.angle_increment).astype(np.int64)
    inside = (idx >= 0) & (idx < len(scan.ranges))
    r = np.full(idx.shape, np.nan)
    r[inside] = np.asarray(scan.ranges, dtype=np.float64)[idx[inside]]
    mm_all = np.where(np.isfinite(r), np.round(r * 1000.0), 0).astype(np.int64)
    mm_all[(mm_all < params.dmin_mm) | (mm_all > params.dmax_mm)] = 0
    valid = mm_all > 0
    pick = np.argmin(np.where(valid, mm_all, np.iinfo(np.int64).max), axis=1)
    rows = np.arange(n)
    mm = np.where(valid.any(axis=1), mm_all[rows, pick], 0)
    inten = None
    if scan.intensities is not None:
        it = np.zeros(idx.shape, dtype=np.int64)
        it[inside] = np.round(np.asarray(scan.intensities)[idx[inside]]).astype(np.int64)
        inten = it[rows, pick]
    return mm, inten


def encode_laserscan(scan: LaserScan, params: ScannerParams, req: ScanRequest,
                     timestamp_ms: int, status: str | None = None) -> bytes:
    """Pure encoder for replay/re-encoding: a LaserScan as one SCIP scan reply for ``req``."""
    mm, inten = laserscan_to_steps(scan, params, req)
    if status is None:
        status = "99" if req.command in CONTINUOUS else "00"
    return encode_scan(req, status, timestamp_ms, mm, inten)
