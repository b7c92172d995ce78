"""The live pipeline's lag window: a counted tracklet is published only once the pieces of its
plant have had time to end, so the live count merges split plants as the offline report does
(splits.py), and its world position comes from the poses seen by then (anchor.py).

The offline report sees every tracklet of the drive before it merges pieces; a live publisher
cannot wait for the drive to end. The pieces of one plant overlap in time (splits.py: they are
seen in the same frames, or one hands over to the other), so a tracklet that ended is held

- ``lag_s`` of data time at least (the anchor's fixes after it arrive meanwhile), and
- until no live tracklet that began before it ended is still tracked (a piece that may yet
  count), but never longer than ``max_hold_s``,

then the released ones are grouped with each other and with the tracklets published shortly
before (``keep_s``): a group already published publishes nothing more, any other publishes its
longest tracklet. Data time, not the clock, so lockstep and replay decide alike.
"""

from __future__ import annotations

from dataclasses import dataclass

from agrihil.perception.monitoring.splits import SplitConfig, plant_groups
from agrihil.perception.monitoring.tracker import Tracklet


@dataclass
class LagConfig:
    lag_s: float = 1.0
    max_hold_s: float = 5.0
    keep_s: float = 10.0


def _first(t: Tracklet) -> int:
    return min(d.stamp_ns for d in t.detections)


def _last(t: Tracklet) -> int:
    return max(d.stamp_ns for d in t.detections)


class LagWindow:
    def __init__(self, config: LagConfig | None = None, splits: SplitConfig | None = None
                 ) -> None:
        self.cfg = config or LagConfig()
        self.splits = splits
        self.held: list[Tracklet] = []
        self.published: list[Tracklet] = []
        self.merged = 0  # tracklets not published: pieces of a plant counted once

    def add(self, tracks: list[Tracklet]) -> None:
        self.held += tracks

    def take_all(self) -> list[Tracklet]:
        """Every held tracklet, taken out (the run ended: nothing more can join them)."""
        held, self.held = self.held, []
        return held

    def ready(self, now_ns: int, live: list[Tracklet]) -> list[Tracklet]:
        """The held tracklets whose window has passed at data time ``now_ns``, taken out."""
        lag, cap = int(self.cfg.lag_s * 1e9), int(self.cfg.max_hold_s * 1e9)
        starts = [_first(t) for t in live if t.detections]
        out, keep = [], []
        for t in self.held:
            end = _last(t)
            waited = now_ns - end
            (out if waited >= cap or (waited >= lag and not any(s <= end for s in starts))
             else keep).append(t)
        self.held = keep
        return out

    def release(self, ready: list[Tracklet], now_ns: int) -> list[Tracklet]:
        """Of ``ready``, the tracklets to publish: one per plant not published yet."""
        self.published = [t for t in self.published
                          if now_ns - _last(t) <= int(self.cfg.keep_s * 1e9)]
        if not ready:
            return []
        # the published tracklets a ready one may belong with: overlapping it in time, or
        # ending at most ``reentry_s`` before it began (a plant lost and found again)
        lo = min(_first(t) for t in ready) - int((self.splits or SplitConfig()).reentry_s * 1e9)
        hi = max(_last(t) for t in ready)
        recent = [t for t in self.published if _first(t) <= hi and _last(t) >= lo]
        pool = recent + ready
        out = []
        for g in plant_groups(pool, self.splits):
            new = [i for i in g if i >= len(recent)]
            if not new:
                continue
            if len(new) < len(g):  # the plant is out already
                self.merged += len(new)
                continue
            best = max(new, key=lambda i: len(pool[i].detections))
            self.merged += len(new) - 1
            out.append(pool[best])
        self.published += out
        return out
