"""Wire a driver to its emulator: the one place that knows the URL conventions for HIL runs.

- lockstep: both ends on ``mem://<device name>`` (optionally ``?latency_ms=..&baudrate=..``),
  in the same Runtime; bytes move through the scheduler, no threads.
- real-time: the emulator opens ``pty:///<dir>/<device name>`` (a pseudo-terminal plus a
  symlink at that path that survives replugs) and the driver opens the same ``pty://`` URL,
  which on the host side means "open this path as a serial port"; or ``tcp://127.0.0.1:0``
  (the emulator listens on a free port and the driver connects to ``emulator.where``).

The emulator's component is named ``<device>/emulator``, so both ends live in one Runtime.
"""

from __future__ import annotations

import os
import tempfile
from typing import Any, Literal

from agrihil.config import Device
from agrihil.drivers.registry import build_driver, build_emulator
from agrihil.drivers.sources import SampleSource
from agrihil.drivers.transport import PTY_DIR_PREFIX

Wire = Literal["mem", "pty", "tcp"]


def mem_url(name: str, latency_ms: float = 0.0, baudrate: float = 0.0) -> str:
    # .15g, not g: 12e6 must read 12000000, since a '+' in "1.2e+07" decodes as a space
    q = "&".join(f"{k}={v:.15g}" for k, v in (("latency_ms", latency_ms), ("baudrate", baudrate)) if v)
    return f"mem://{name}" + (f"?{q}" if q else "")


def pty_url(name: str, directory: str | None = None) -> str:
    """``pty://<directory>/<name>``; without a directory, one of its own in the temp dir,
    named now but made only when the emulator opens the pty (``PtyEndpoint.connect``) and
    removed when it closes: a pair built but never started (a failed start, a build timed
    for a benchmark) left an empty ``agrihil-pty-*`` directory behind for good."""
    d = directory or os.path.join(tempfile.gettempdir(), PTY_DIR_PREFIX + os.urandom(6).hex())
    return "pty://" + os.path.join(os.path.abspath(d), name)


def build_pair(name: str, device: Device, source: SampleSource | None, wire: Wire = "mem",
               *, url: str | None = None, rt: Any = None) -> tuple[Any, Any]:
    """(driver, emulator) for one device on the chosen wire. For ``tcp`` the emulator must start
    first (it picks a port); pass ``rt`` and the emulator is added and started there, and the
    driver is built on the port it got. Add the driver (and, for mem/pty, the emulator) to
    the Runtime yourself."""
    if url is None:
        url = {"mem": lambda: mem_url(name), "pty": lambda: pty_url(name),
               "tcp": lambda: "tcp://127.0.0.1:0"}[wire]()
    emu_dev = device.model_copy(update={"url": url})
    emulator = build_emulator(name, emu_dev, source)
    if wire == "tcp":
        if rt is None:
            raise ValueError("a tcp pair needs rt= so the emulator can pick its port first")
        rt.add(emulator)
        rt.start()
        url = emulator.where
    driver = build_driver(name, device.model_copy(update={"url": url}))
    return driver, emulator
