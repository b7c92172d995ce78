"""Several trackers over one segmented stream, as seed 002 Tables 5–7 compare them: each frame
is segmented and measured once, then every run (criterion × depth filter × frame skip) tracks
the same masks. ``agrihil monitor`` drives it from a recording."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from agrihil.messages import RgbdFrame, camera_optical_to_base
from agrihil.perception.monitoring.measure import FilterConfig, measure, passes
from agrihil.perception.monitoring.segmenter import Segmenter
from agrihil.perception.monitoring.splits import merge_split_plants
from agrihil.perception.monitoring.subclass import decide_run
from agrihil.perception.monitoring.tracker import (CRITERIA, Detection, Tracker, TrackerConfig,
                                                   Tracklet)


@dataclass(frozen=True)
class Run:
    criterion: str
    depth_filter: bool = True
    skip: int = 1  # track every skip-th frame (seed 002 §5.2.3: 5)

    @property
    def name(self) -> str:
        return self.criterion + ("" if self.depth_filter else "_no_depth_filter") + \
            ("" if self.skip == 1 else f"_skip{self.skip}")

    @property
    def min_matches(self) -> int:
        return 10 if self.skip == 1 else 3  # seed 002 §5.2, §5.2.3


def standard_runs(skip: int = 5) -> list[Run]:
    """Every criterion with depth filtering on and off, and with ``skip``-frame skips."""
    return [Run(c, f, s) for s in (1, skip) for f in (True, False) for c in CRITERIA]


class OfflineMonitor:
    def __init__(self, segmenter: Segmenter, runs: list[Run], filters: FilterConfig,
                 fov_margin_px: int = 1) -> None:
        self.segmenter = segmenter
        self.runs = runs
        self.filters = filters
        self.margin = fov_margin_px
        self.trackers: dict[str, Tracker] = {}
        self.frames = 0
        self.detections = 0

    def add(self, frame: RgbdFrame, world_base: np.ndarray,
            truth_instances: np.ndarray | None = None,
            motion_base: np.ndarray | None = None) -> list[Detection]:
        """Segment, measure and track one frame; returns its in-view detections (all depths).
        ``motion_base``: the frame's pose in the odometry frame that reprojection uses (None:
        ``world_base``)."""
        base_cam = camera_optical_to_base(frame.mount)
        if not self.trackers:
            for r in self.runs:
                cfg = TrackerConfig(r.criterion, min_matches=r.min_matches,
                                    fov_margin_px=self.margin)
                self.trackers[r.name] = Tracker(cfg, frame.intrinsics, base_cam)
        probe = next(iter(self.trackers.values()))
        dets = [measure(frame, i, world_base, base_cam, self.filters)
                for i in self.segmenter.segment(frame) if probe.in_fov(i)]
        dets = [d for d in dets if d is not None]
        for d in dets:
            d.motion_base = motion_base
        if truth_instances is not None:
            flat = truth_instances.reshape(-1)
            for d in dets:
                d.truth_id = majority_id(flat[d.instance.pixels])
        for r in self.runs:
            if self.frames % r.skip == 0:
                keep = [d for d in dets if not r.depth_filter or passes(d, self.filters)]
                self.trackers[r.name].update(self.frames // r.skip, world_base, keep, motion_base)
        self.frames += 1
        self.detections += len(dets)
        return dets

    def counted(self) -> dict[str, list[Tracklet]]:
        """Every run's counted tracklets, once the stream has ended, each plant the segmenter
        cut in pieces counted once (splits.py), each plant's sub-class decided over its track
        (subclass.py)."""
        for t in self.trackers.values():
            t.close()
        return {name: decide_run(merge_split_plants(t.counted()))
                for name, t in self.trackers.items()}


def majority_id(ids: np.ndarray, min_share: float = 0.5) -> int:
    """The object id covering at least ``min_share`` of a mask (0 = none), else −1."""
    if len(ids) == 0:
        return -1
    vals, counts = np.unique(ids, return_counts=True)
    i = int(np.argmax(counts))
    return int(vals[i]) - 1 if vals[i] > 0 and counts[i] >= min_share * len(ids) else -1
