"""Where an emulator gets what its device would measure: the ``SampleSource`` interface.

An emulator (the device side of a wire protocol) never takes data from the driver. It asks a
source for the sample its device would produce at a time on the runtime's clock, then encodes
that sample in the device's own protocol. Sources are the simulator (closed loop), a recording
(replay) or a fixed list (tests). Samples are the stack's own message types — LaserScan for a
LiDAR, ImuSample for an AHRS, GnssFix/GnssHeading for a receiver, RgbdFrame for a camera — in
the device's frame and units before the device's quantisation.
"""

from __future__ import annotations

from collections.abc import Iterable, Iterator
from typing import Any, Protocol, runtime_checkable


@runtime_checkable
class SampleSource(Protocol):
    """Gives the sample a device measures at ``t_ns``, or None when it has nothing then."""

    def sample(self, t_ns: int) -> Any | None: ...


class SequenceSource:
    """Samples from a list in order, each handed out once its ``stamp_ns`` has come; for tests
    and for replaying decoded messages of a recording without raw traffic."""

    def __init__(self, samples: Iterable[Any]) -> None:
        self._it: Iterator[Any] = iter(samples)
        self._next: Any | None = next(self._it, None)

    def sample(self, t_ns: int) -> Any | None:
        """The latest sample due at or before ``t_ns`` that was not handed out yet."""
        out = None
        while self._next is not None and getattr(self._next, "stamp_ns", 0) <= t_ns:
            out, self._next = self._next, next(self._it, None)
        return out

    @property
    def exhausted(self) -> bool:
        return self._next is None
