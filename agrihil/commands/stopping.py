"""SIGTERM and SIGHUP stop a run the way Ctrl-C does: the scheduler stops, every component's
``on_stop`` runs (motor drivers take their drives out of OPERATIONAL, the recorder writes
its index and metadata), and the command exits 0.

systemd stops a service with SIGTERM, and closing the terminal or an ssh session sends
SIGHUP; with Python's default actions both killed the process mid-write (rc 143, a bag
without its index). The handler only asks the scheduler to stop (``request_stop``: a flag
and a wake-up), so it never runs stack code inside a signal handler.
"""

from __future__ import annotations

import signal
import threading
from types import FrameType, TracebackType
from typing import Any

STOP_SIGNALS = (signal.SIGTERM, signal.SIGHUP)


class StopOnSignals:
    """``with StopOnSignals(rt) as stop:`` — SIGTERM/SIGHUP ask ``rt`` to stop; ``stop.received``
    names the signal afterwards (None if none came). Previous handlers come back on exit."""

    def __init__(self, rt: Any) -> None:
        self.rt = rt
        self.received: str | None = None
        self._old: dict[int, Any] = {}

    def __enter__(self) -> StopOnSignals:
        if threading.current_thread() is threading.main_thread():  # signals reach only it
            for sig in STOP_SIGNALS:
                self._old[sig] = signal.signal(sig, self._handle)
        return self

    def __exit__(self, kind: type[BaseException] | None, exc: BaseException | None,
                 tb: TracebackType | None) -> None:
        for sig, old in self._old.items():
            signal.signal(sig, old)
        self._old.clear()

    def _handle(self, signum: int, frame: FrameType | None) -> None:
        self.received = signal.Signals(signum).name
        self.rt.scheduler.request_stop()
