"""NTRIP client (v1 and v2): fetch RTCM3 corrections from a caster and hand them to the GNSS
driver, which forwards them to its receiver. Sends the receiver's own GGA for VRS
mountpoints; reconnects with backoff; credentials never reach a log, a Diagnostic or a
recording (only ``redact``-ed URLs are reported and the request is never published).

URL: ``ntrip://user:password@caster.example:2101/MOUNTPOINT``; to share a vehicle file, leave
the password out (``ntrip://user@caster:2101/MOUNT``) and name where it is kept:
``password_env: NTRIP_PASSWORD`` or ``password_file: ~/.config/agrihil/ntrip``. v1 asks ``GET /MOUNT HTTP/1.0``
and expects ``ICY 200 OK``; v2 asks ``HTTP/1.1`` with ``Ntrip-Version: Ntrip/2.0`` and reads
a (usually chunked) ``HTTP/1.1 200 OK`` body. Written on plain sockets: the protocol is a
single HTTP request followed by a byte stream, which no maintained Python library covers
with incremental hand-off to a scheduler.

Live mode only (it needs a network socket and a reader thread); in lockstep it reports that
and stays idle — lockstep runs feed corrections through the emulator instead.
"""

from __future__ import annotations

import base64
import os
import socket
from collections.abc import Callable
from typing import Literal
from urllib.parse import unquote, urlsplit

from pydantic import BaseModel, ConfigDict, Field, model_validator

from agrihil.clock import NS_PER_S, WallClock
from agrihil.drivers.transport import redact
from agrihil.errors import UserError
from agrihil.messages import DiagnosticLevel
from agrihil.runtime import Component


class NtripOptions(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)
    url: str = Field(description="ntrip://user:password@host:port/MOUNTPOINT")
    version: Literal[1, 2] = 2
    gga_interval_s: float = Field(10.0, ge=0, description="0: never send GGA (non-VRS mount)")
    timeout_s: float = Field(5.0, gt=0)
    max_backoff_s: float = Field(30.0, gt=0)
    password_env: str | None = Field(None, description="environment variable holding the password")
    password_file: str | None = Field(None, description="file holding the password (first line)")

    @model_validator(mode="after")
    def _one_password_source(self) -> NtripOptions:
        given = [n for n, v in (("the URL", urlsplit(self.url).password),
                                ("password_env", self.password_env),
                                ("password_file", self.password_file)) if v]
        if len(given) > 1:
            raise ValueError(f"the password comes from {' and '.join(given)}; give it once")
        return self

    def password(self) -> str:
        """The caster password from the URL, the environment or the file; UserError if the
        named variable or file is not there."""
        if self.password_env:
            if self.password_env not in os.environ:
                raise UserError(f"NTRIP password_env: environment variable {self.password_env} "
                                "is not set")
            return os.environ[self.password_env]
        if self.password_file:
            path = os.path.expanduser(self.password_file)
            try:
                with open(path, encoding="utf-8") as f:
                    return f.readline().rstrip("\r\n")
            except OSError as exc:
                raise UserError(f"NTRIP password_file {path}: {exc.strerror}") from None
        return unquote(urlsplit(self.url).password or "")


class ChunkedDecoder:
    """HTTP/1.1 chunked transfer coding, incrementally."""

    def __init__(self) -> None:
        self._buf = bytearray()
        self._left = 0  # bytes left in the current chunk (+2 for its CRLF once read)
        self.done = False

    def feed(self, data: bytes) -> bytes:
        self._buf += data
        out = bytearray()
        while self._buf and not self.done:
            if self._left > 0:
                take = min(self._left, len(self._buf))
                out += self._buf[:take]
                del self._buf[:take]
                self._left -= take
                if self._left == 0:
                    self._left = -2  # expect CRLF
                continue
            if self._left == -2:
                if len(self._buf) < 2:
                    break
                del self._buf[:2]
                self._left = 0
                continue
            end = self._buf.find(b"\r\n")
            if end < 0:
                break
            size = int(bytes(self._buf[:end]).split(b";")[0] or b"0", 16)
            del self._buf[:end + 2]
            if size == 0:
                self.done = True
            self._left = size
        return bytes(out)


def build_request(options: NtripOptions, mount: str | None = None) -> tuple[tuple[str, int], bytes]:
    """The caster's address and the request bytes (holding the credentials: never log them).
    ``mount=""`` asks for the caster's sourcetable (``GET /``) instead of the URL's mount."""
    u = urlsplit(options.url)
    if u.scheme != "ntrip" or not u.hostname or not u.path.strip("/"):
        raise ValueError(f"NTRIP URL {redact(options.url)} must look like ntrip://user:pass@host:port/MOUNT")
    mount = u.path.lstrip("/") if mount is None else mount
    lines = [f"GET /{mount} HTTP/{'1.0' if options.version == 1 else '1.1'}",
             "User-Agent: NTRIP agrihil/0.1"]
    if options.version == 2:
        lines += [f"Host: {u.hostname}:{u.port or 2101}", "Ntrip-Version: Ntrip/2.0", "Connection: close"]
    if u.username is not None:
        cred = f"{unquote(u.username)}:{options.password()}".encode()
        lines.append("Authorization: Basic " + base64.b64encode(cred).decode())
    return (u.hostname, u.port or 2101), ("\r\n".join(lines) + "\r\n\r\n").encode()


class NtripClient(Component):
    """Corrections in, via ``on_rtcm(bytes)`` on the scheduler thread; GGA out via ``gga()``."""

    def __init__(self, name: str, options: NtripOptions, on_rtcm: Callable[[bytes], None],
                 gga: Callable[[], bytes | None]) -> None:
        super().__init__(name)
        self.options = options
        self.on_rtcm = on_rtcm
        self.gga = gga
        self.where = redact(options.url)
        self.connected = False
        self.connects = 0
        self.failures = 0
        self.rtcm_bytes = 0
        self.gga_sent = 0
        self._sock: socket.socket | None = None
        self._stopped = False
        self.addr, self._request = build_request(options)

    def on_start(self) -> None:
        if self.runtime.mode != "live":
            self.report(DiagnosticLevel.WARN, f"NTRIP {self.where} needs live mode; idle in lockstep")
            return
        self._stopped = False
        self.runtime.spawn(self._loop, f"{self.name}-reader")
        if self.options.gga_interval_s > 0:
            self.every(self.options.gga_interval_s, self._send_gga)

    def on_stop(self) -> None:
        self._stopped = True
        sock = self._sock
        if sock is not None:
            try:
                sock.shutdown(socket.SHUT_RDWR)
            except OSError:
                pass

    # -- scheduler side --------------------------------------------------------------
    def _send_gga(self) -> None:
        sock, gga = self._sock, self.gga()
        if sock is None or not gga or not self.connected:
            return
        try:
            sock.sendall(gga if gga.endswith(b"\r\n") else gga.rstrip() + b"\r\n")
            self.gga_sent += 1
        except OSError:
            pass  # the reader thread notices and reconnects

    def _got(self, data: bytes) -> None:
        self.rtcm_bytes += len(data)
        self.on_rtcm(data)

    def _up(self) -> None:
        self.connected = True
        self.connects += 1
        self.report(DiagnosticLevel.OK, f"NTRIP connected to {self.where}", connects=self.connects)
        self._send_gga()

    def _down(self, reason: str, retry_s: float) -> None:
        self.connected = False
        self.failures += 1
        self.report(DiagnosticLevel.WARN, f"NTRIP {self.where}: {reason}; retry in {retry_s:.1f} s",
                    failures=self.failures)

    # -- reader thread ---------------------------------------------------------------
    def _loop(self) -> None:
        sched = self.runtime.scheduler
        backoff = 0.5
        while not self._stopped:
            reason = self._session(sched)
            if self._stopped:
                break
            sched.call_soon(self._down, reason, backoff)
            waited = 0.0
            while waited < backoff and not self._stopped:
                WallClock.sleep_ns(NS_PER_S // 10)
                waited += 0.1
            backoff = min(backoff * 2, self.options.max_backoff_s)
            if reason == "stream ended":
                backoff = 0.5

    def _session(self, sched) -> str:  # type: ignore[no-untyped-def]
        try:
            sock = socket.create_connection(self.addr, timeout=self.options.timeout_s)
        except OSError as exc:
            return f"cannot connect ({exc.strerror or exc})"
        self._sock = sock
        try:
            sock.sendall(self._request)
            head = b""
            while b"\r\n\r\n" not in head:
                part = sock.recv(4096)
                if not part:
                    return "caster closed the connection before answering"
                head += part
                if len(head) > 16384:
                    return "caster answer header too long"
            header, _, body = head.partition(b"\r\n\r\n")
            status = header.split(b"\r\n", 1)[0].decode("latin-1")
            if not (status.startswith("ICY 200") or (status.startswith("HTTP/") and " 200" in status)):
                return f"caster refused: {status[:60]}"
            chunked = b"transfer-encoding: chunked" in header.lower()
            dechunk = ChunkedDecoder() if chunked else None
            sched.call_soon(self._up)
            sock.settimeout(0.5)
            idle = 0.0
            while not self._stopped:
                data = body
                body = b""
                if not data:
                    try:
                        data = sock.recv(65536)
                    except TimeoutError:
                        idle += 0.5
                        if idle > self.options.timeout_s * 4:
                            return "no corrections for too long"
                        continue
                    if not data:
                        return "stream ended"
                idle = 0.0
                if dechunk is not None:
                    data = dechunk.feed(data)
                if data:
                    sched.call_soon(self._got, data)
            return "stopped"
        except OSError as exc:
            return f"connection lost ({exc.strerror or exc})"
        finally:
            self._sock = None
            try:
                sock.close()
            except OSError:
                pass
