"""Where `agrihil decode` reads its bytes: a capture file, standard input (``-``), or a live
port (``--port serial:///dev/ttyUSB0?baudrate=115200``, ``tcp://host:port``) listened to for
``--seconds`` through the stack's own transport ``Link`` — so a port opens exactly as a driver
opens it, and a receiver can be checked without a vehicle file."""

from __future__ import annotations

import sys
from pathlib import Path

from agrihil.errors import UserError
from agrihil.runtime import Component


class PortTap(Component):
    """The host end of one port, keeping every byte that arrives."""

    def __init__(self, url: str) -> None:
        from agrihil.drivers.transport import Link, LinkError

        super().__init__("decode")
        try:
            self.link = Link(url, "decode", "host", record=False)
        except LinkError as exc:
            raise UserError(f"--port {url}: {exc}") from None
        self.data = bytearray()
        self.opened = False

    def on_start(self) -> None:
        from agrihil.drivers.transport import LinkState

        self.link.open(self, lambda data, _recv_ns: self.data.extend(data),
                       lambda state: setattr(self, "opened", self.opened or state == LinkState.OPEN))

    def on_stop(self) -> None:
        self.link.close()


def read_port(url: str, seconds: float) -> bytes:
    """Everything ``url`` sent in ``seconds``; UserError when it never opened."""
    from agrihil.drivers.transport import redact
    from agrihil.runtime import Runtime

    rt = Runtime("live")
    tap = rt.add(PortTap(url))
    try:
        rt.run_for(seconds)
    finally:
        rt.stop()
    if not tap.opened:
        raise UserError(f"--port {redact(url)}: cannot open ({tap.link.last_error})")
    return bytes(tap.data)


def read_input(file: Path | None, port: str | None, seconds: float) -> bytes:
    """The bytes to decode from exactly one of FILE, ``-`` (stdin) and ``--port``."""
    if port is not None:
        if file is not None:
            raise UserError("give a FILE or --port, not both")
        return read_port(port, seconds)
    if file is None:
        raise UserError("give a capture FILE, - for standard input, or --port URL")
    if str(file) == "-":
        return sys.stdin.buffer.read()
    try:
        return file.read_bytes()
    except OSError as exc:
        raise UserError(f"cannot read {file}: {exc.strerror}") from None
