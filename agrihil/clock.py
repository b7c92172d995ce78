"""Time bases: the wall clock on the vehicle and a virtual clock for lockstep runs.

This is the only module that reads the operating system's time. Everything else asks a
``Clock`` for ``now_ns()`` and waits through the scheduler (``agrihil.runtime``), so the same
component runs on the tractor, in real-time HIL and in lockstep.
"""

from __future__ import annotations

import time
from abc import ABC, abstractmethod

NS_PER_S = 1_000_000_000
NS_PER_MS = 1_000_000


def seconds(ns: int) -> float:
    return ns / NS_PER_S


def to_ns(seconds_: float) -> int:
    return int(round(seconds_ * NS_PER_S))


class Clock(ABC):
    """A monotonic time base in integer nanoseconds."""

    @abstractmethod
    def now_ns(self) -> int: ...

    def now_s(self) -> float:
        return self.now_ns() / NS_PER_S


class WallClock(Clock):
    """The machine's monotonic clock (time.monotonic_ns); never jumps with NTP.

    ``start_ns``: what it reads now (None: the raw monotonic time). A simulator run on the
    wall clock starts its field time at 0 like a lockstep run."""

    def __init__(self, start_ns: int | None = None) -> None:
        self._offset = 0
        if start_ns is not None:
            self.set_now(start_ns)

    def set_now(self, t_ns: int) -> int:
        """Read ``t_ns`` from now on; returns how far the reading moved (ns)."""
        delta = t_ns - self.now_ns()
        self._offset += delta
        return delta

    def now_ns(self) -> int:
        return time.monotonic_ns() + self._offset

    @staticmethod
    def sleep_ns(ns: int) -> None:
        """Block the calling thread; only the live scheduler and transport threads use this."""
        if ns > 0:
            time.sleep(ns / NS_PER_S)

    @staticmethod
    def unix_ns() -> int:
        """Calendar time, for file names and metadata only — never for ordering."""
        return time.time_ns()


class SimClock(Clock):
    """Virtual time owned by the lockstep scheduler: it moves only when the scheduler says."""

    def __init__(self, start_ns: int = 0) -> None:
        self._now = int(start_ns)

    def now_ns(self) -> int:
        return self._now

    def advance_to(self, t_ns: int) -> None:
        if t_ns < self._now:
            raise ValueError(f"SimClock cannot go back in time: {t_ns} < {self._now}")
        self._now = int(t_ns)
