"""What the two live camera drivers (OAK, RealSense) share: a reader thread on the wall clock,
frame and problem counters, and one-line reports of bad frames and device trouble."""

from __future__ import annotations

import threading

from agrihil.clock import WallClock
from agrihil.config import Device
from agrihil.messages import DiagnosticLevel
from agrihil.runtime import Component


class LiveCamera(Component):
    """Base of the camera drivers that read a real device on their own thread."""

    def __init__(self, name: str, device: Device, extra_counters: tuple[str, ...] = ()) -> None:
        super().__init__(name)
        self.device = device
        self.mount = device.mount.pose()
        self.topic = f"/{name}/rgbd"
        self._clock = WallClock()
        self._stop_evt = threading.Event()
        self.counts = {"frames": 0, "errors": 0, "bad_frames": 0,
                       **{c: 0 for c in extra_counters}}
        self._last_problem = ""

    def _bad(self, why: str) -> None:
        """A frame that cannot be used (wrong shape, no depth): counted, said, dropped."""
        self.counts["bad_frames"] += 1
        self.report(DiagnosticLevel.WARN, f"bad frame: {why}")

    def _problem(self, why: str) -> None:
        """The device itself is in trouble (not found, lost, refused a setting)."""
        self.counts["errors"] += 1
        self._last_problem = why
        self.report(DiagnosticLevel.ERROR, why)
