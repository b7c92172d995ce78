"""The leader-detector interface: an RGB-D frame in, image boxes of the leader out.

Every detector returns :class:`Detection` boxes in pixels of the frame's colour image (which
the depth is aligned to). ``label`` is ``cab_window`` (the box seed 004 positions the leader
by: the centre of the cab's rear window) or ``tractor`` (the whole machine). Detectors are
picked by name from the vehicle config (``leader.detector``); the registry is
``agrihil.perception.leader.component.DETECTORS``.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol

from agrihil.messages import RgbdFrame

CAB_WINDOW = "cab_window"
TRACTOR = "tractor"


@dataclass(frozen=True, slots=True)
class Detection:
    """An axis-aligned image box: columns [u0, u1), rows [v0, v1), pixels."""

    u0: float
    v0: float
    u1: float
    v1: float
    score: float
    label: str = CAB_WINDOW
    # where a detector measures the window centre itself (the marker board's pose), in the
    # camera's optical frame, metres; None: positioning reads the depth inside the box
    optical_point: tuple[float, float, float] | None = None
    # the leader's heading relative to base_link where the detector sees it (the rear face's
    # direction in plan view), radians counter-clockwise; None: the track's heading is used
    yaw_rad: float | None = None

    @property
    def centre(self) -> tuple[float, float]:
        return (self.u0 + self.u1) / 2, (self.v0 + self.v1) / 2

    @property
    def width(self) -> float:
        return self.u1 - self.u0

    @property
    def height(self) -> float:
        return self.v1 - self.v0


class Detector(Protocol):
    name: str

    def detect(self, frame: RgbdFrame) -> list[Detection]:
        """The leader's boxes in this frame, best first (empty: not seen)."""
        ...


def cab_windows(dets: list[Detection]) -> list[Detection]:
    return [d for d in dets if d.label == CAB_WINDOW]


def box_iou(a: tuple[float, float, float, float], b: tuple[float, float, float, float]) -> float:
    """Intersection over union of two (u0, v0, u1, v1) boxes (0 when either is empty)."""
    iw = max(0.0, min(a[2], b[2]) - max(a[0], b[0]))
    ih = max(0.0, min(a[3], b[3]) - max(a[1], b[1]))
    inter = iw * ih
    union = (a[2] - a[0]) * (a[3] - a[1]) + (b[2] - b[0]) * (b[3] - b[1]) - inter
    return inter / union if union > 0 else 0.0
