"""The terminal as a ``KeySource`` for ``agrihil drive``: stdin in cbreak mode, read without
blocking, bytes decoded to key names (``w``, ``up``, ``left`` ...).

cbreak (``tty.setcbreak``) rather than full raw mode: keys arrive one by one without echo,
but Ctrl-C still raises ``KeyboardInterrupt`` and output newlines still return the carriage,
so the status line and an interrupted run behave as anywhere else. The terminal's settings
are restored on exit, whatever ended the session.
"""

from __future__ import annotations

import os
import select
import termios
import tty
from types import TracebackType

ESC = 0x1B
ARROWS = {ord("A"): "up", ord("B"): "down", ord("C"): "right", ord("D"): "left"}


def decode_keys(data: bytes) -> tuple[list[str], bytes]:
    """Key names in ``data`` and the bytes of an escape sequence cut off at its end.

    Arrows are ``ESC [ A``…``D`` (``ESC O A`` in the terminal's application mode); other
    escape sequences (function keys, ``ESC [ 1 ; 5 A``) are skipped whole.
    """
    keys: list[str] = []
    i = 0
    while i < len(data):
        b = data[i]
        if b != ESC:
            keys.append("ctrl-c" if b == 0x03 else chr(b) if b < 0x80 else "?")
            i += 1
            continue
        if i + 1 >= len(data):
            return keys, data[i:]
        if data[i + 1] not in (ord("["), ord("O")):
            keys.append("esc")
            i += 1
            continue
        j = i + 2
        while j < len(data) and not 0x40 <= data[j] <= 0x7E:  # CSI parameter bytes
            j += 1
        if j >= len(data):
            return keys, data[i:]
        if j == i + 2 and data[j] in ARROWS:
            keys.append(ARROWS[data[j]])
        i = j + 1
    return keys, b""


class TerminalKeys:
    """Keys typed on the terminal ``fd`` (stdin); a context manager that sets cbreak mode."""

    def __init__(self, fd: int) -> None:
        self.fd = fd
        self.pending = b""
        self._saved: list | None = None  # type: ignore[type-arg]

    def __enter__(self) -> TerminalKeys:
        self._saved = termios.tcgetattr(self.fd)
        tty.setcbreak(self.fd)
        return self

    def __exit__(self, kind: type[BaseException] | None, exc: BaseException | None,
                 tb: TracebackType | None) -> None:
        if self._saved is not None:
            termios.tcsetattr(self.fd, termios.TCSADRAIN, self._saved)

    def read(self) -> list[str]:
        carried = self.pending
        data = carried
        while select.select([self.fd], [], [], 0)[0]:
            chunk = os.read(self.fd, 1024)
            if not chunk:  # the terminal hung up: quit rather than drive blind
                return ["q"]
            data += chunk
        keys, self.pending = decode_keys(data)
        if self.pending and data == carried:  # a cut-off sequence got no more bytes: ESC alone
            keys.append("esc")
            self.pending = b""
        return keys
