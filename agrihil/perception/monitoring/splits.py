"""One plant counted once although the segmenter cut it in pieces.

The stem split (segmenter step 3) takes the peaks of a component's visible area seen from
above as stems. A large plant whose crown hides under its leaves (strawberry: 30–40 cm across)
has several such peaks, and its pieces — either side of the row line, over the same frames —
became tracklets that each counted (strawberry seed 13: 10 of 47 centre-row counts). Raising
the peak spacing or asking for a density valley between peaks also merges touching plants of
a row (the touching-discs test); the tracks tell them apart instead. Counted tracklets are
pieces of one plant when, over their lives,

- they are seen in the same frames (at least ``min_shared`` of the shorter one's),
- their masks touch (within ``touch_px``) in at least ``min_touching`` of those frames —
  pieces of one component, not two plants of neighbouring rows, whose leaves seldom meet —,
- they stand closer along the driving direction (base_link x, the same frame) than
  ``along_m``: two plants of a row stand further apart along it (the simulated rows: 8.4 cm
  at the closest, 12–14 cm at the 10th percentile).

Each group of pieces counts as its longest tracklet.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from agrihil.perception.monitoring.tracker import Detection, Tracklet


@dataclass
class SplitConfig:
    min_shared: float = 0.5
    min_touching: float = 0.6
    touch_px: int = 2
    along_m: float = 0.08


def touching(a: Detection, b: Detection, gap_px: int) -> bool:
    """Whether two masks of one frame come within ``gap_px`` pixels of each other."""
    w = a.instance.width
    (au0, av0, au1, av1), (bu0, bv0, bu1, bv1) = a.instance.bbox(), b.instance.bbox()
    if au0 > bu1 + gap_px or bu0 > au1 + gap_px or av0 > bv1 + gap_px or bv0 > av1 + gap_px:
        return False
    u0, v0 = min(au0, bu0), min(av0, bv0)
    shape = (max(av1, bv1) - v0 + 1, max(au1, bu1) - u0 + 1)
    m = np.zeros(shape, np.uint8)
    m[a.instance.v - v0, a.instance.u - u0] = 1
    k = np.ones((2 * gap_px + 1, 2 * gap_px + 1), np.uint8)
    near = cv2.dilate(m, k)
    return bool(near[b.instance.v - v0, b.instance.u - u0].any())


def pieces_of_one_plant(s: Tracklet, t: Tracklet, cfg: SplitConfig) -> bool:
    if s.majority("sub_class") != t.majority("sub_class"):
        return False
    ds = {d.stamp_ns: d for d in s.detections}
    dt = {d.stamp_ns: d for d in t.detections}
    shared = sorted(ds.keys() & dt.keys())
    if len(shared) < max(1, cfg.min_shared * min(len(ds), len(dt))):
        return False
    along = np.median([abs(ds[k].base_xyz[0] - dt[k].base_xyz[0]) for k in shared])
    if along >= cfg.along_m:
        return False
    touch = sum(touching(ds[k], dt[k], cfg.touch_px) for k in shared)
    return touch >= cfg.min_touching * len(shared)


def merge_split_plants(tracks: list[Tracklet], cfg: SplitConfig | None = None) -> list[Tracklet]:
    """The counted tracklets with each plant's pieces (module doc) counted once, as its
    longest tracklet; order kept."""
    cfg = cfg or SplitConfig()
    parent = list(range(len(tracks)))

    def root(i: int) -> int:
        while parent[i] != i:
            i = parent[i]
        return i

    for i, s in enumerate(tracks):
        for j in range(i + 1, len(tracks)):
            t = tracks[j]
            if s.detections[0].stamp_ns > t.detections[-1].stamp_ns or \
                    t.detections[0].stamp_ns > s.detections[-1].stamp_ns:
                continue
            if root(i) != root(j) and pieces_of_one_plant(s, t, cfg):
                parent[root(j)] = root(i)
    best: dict[int, int] = {}
    for i, t in enumerate(tracks):
        r = root(i)
        if r not in best or len(t.detections) > len(tracks[best[r]].detections):
            best[r] = i
    keep = set(best.values())
    return [t for i, t in enumerate(tracks) if i in keep]
