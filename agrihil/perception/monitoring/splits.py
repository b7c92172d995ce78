"""One plant counted once although the segmenter cut it in pieces.

The stem split (segmenter step 3) takes the peaks of a component's visible area seen from
above as stems. A large plant whose crown hides under its leaves (strawberry: 30–40 cm across)
has several such peaks, and its pieces — either side of the row line, over the same frames —
became tracklets that each counted (strawberry seed 13: 10 of 47 centre-row counts). Asking
for a density valley between two peaks also merged the touching discs of the segmenter's
test, at every saddle ratio tried; over a tracklet's life the pieces tell themselves apart
instead. Counted tracklets are pieces of one plant when, over their lives,

- they are seen in the same frames (at least ``min_shared`` of the shorter one's), or one hands
  over to the other: the frames they share are the tail of one life and the head of the
  other. A maize plant far ahead is often cut at a leaf; when it comes closer it is one mask,
  whose centre lies beyond the leaf's dynamic radius, so it starts a tracklet of its own while
  the leaf's tracklet lives on for a few frames (maize seed 12: 3 such doubles, 2–4 frames
  shared, touching in all of them),
- their masks touch (within ``touch_px``) in at least ``min_touching`` of those frames —
  pieces of one component, not two plants of neighbouring rows, whose leaves seldom meet —,
- they stand closer along the driving direction (base_link x, the same frame) than
  ``along_m``: two plants of a row stand further apart along it (the simulated rows: 8.4 cm
  at the closest, 12–14 cm at the 10th percentile).

A plant also counts once when it is lost for more than the tracker's α frames and found
again: two counted tracklets that do not overlap in time, the second starting within
``reentry_s`` of the first's end, whose median world positions stand closer than ``along_m``
(two plants cannot). Its masks are missing meanwhile (a strawberry hidden by a neighbour's
leaves or out of the depth band; strawberry seed 7: 2 of 40 counts, 8–9 frames lost, 2–5 cm
apart).

Each group counts as its longest tracklet. The pairs are tested one by one over the counted
tracklets that overlap in time (re-entries: follow within ``reentry_s``) and stand within
``near_m``.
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
    near_m: float = 1.0  # pieces of one plant stand closer than this in the world (a prefilter)
    reentry_s: float = 1.0  # a plant lost for longer than α frames, seen again within this


def touching(a: Detection, b: Detection, gap_px: int,
             boxes: tuple[tuple[int, int, int, int], tuple[int, int, int, int]] | None = None
             ) -> bool:
    """Whether two masks of one frame come within ``gap_px`` pixels of each other (``boxes``:
    their bounding boxes, when known)."""
    (au0, av0, au1, av1), (bu0, bv0, bu1, bv1) = boxes or (a.instance.bbox(), b.instance.bbox())
    if au0 > bu1 + gap_px or bu0 > au1 + gap_px or av0 > bv1 + gap_px or bv0 > av1 + gap_px:
        return False
    u0, v0 = min(au0, bu0), min(av0, bv0)
    m = np.zeros((max(av1, bv1) - v0 + 1, max(au1, bu1) - u0 + 1), np.uint8)
    m[a.instance.v - v0, a.instance.u - u0] = 1
    near = cv2.dilate(m, np.ones((2 * gap_px + 1, 2 * gap_px + 1), np.uint8))
    return bool(near[b.instance.v - v0, b.instance.u - u0].any())


@dataclass
class _Life:
    """A tracklet's detections by stamp (sorted) and their base_link x, for the pair tests."""

    stamps: np.ndarray
    along: np.ndarray
    dets: list[Detection]
    boxes: list[tuple[int, int, int, int]]
    sub_class: str

    @classmethod
    def of(cls, t: Tracklet) -> _Life:
        dets = sorted(t.detections, key=lambda d: d.stamp_ns)
        return cls(np.array([d.stamp_ns for d in dets], np.int64),
                   np.array([d.base_xyz[0] for d in dets]), dets,
                   [d.instance.bbox() for d in dets], t.majority("sub_class"))


def pieces_of_one_plant(s: _Life, t: _Life, cfg: SplitConfig) -> bool:
    """Whether two tracklets are pieces of one plant (module doc)."""
    if s.sub_class != t.sub_class:
        return False
    _, i, j = np.intersect1d(s.stamps, t.stamps, assume_unique=True, return_indices=True)
    if len(i) == 0 or (len(i) < cfg.min_shared * min(len(s.stamps), len(t.stamps))
                       and not handover(s.stamps, t.stamps)):
        return False
    if np.median(np.abs(s.along[i] - t.along[j])) >= cfg.along_m:
        return False
    touch = sum(touching(s.dets[a], t.dets[b], cfg.touch_px, (s.boxes[a], t.boxes[b]))
                for a, b in zip(i, j))
    return touch >= cfg.min_touching * len(i)


def handover(a: np.ndarray, b: np.ndarray) -> bool:
    """Whether one life ends inside the other's and the other starts inside the first's: the
    frames they share are the tail of one and the head of the other."""
    first, second = (a, b) if a[0] <= b[0] else (b, a)
    return first[0] < second[0] <= first[-1] < second[-1]


def merge_split_plants(tracks: list[Tracklet], cfg: SplitConfig | None = None) -> list[Tracklet]:
    """The counted tracklets with each plant's pieces (module doc) counted once, as its
    longest tracklet; order kept."""
    keep = {max(g, key=lambda i: len(tracks[i].detections)) for g in plant_groups(tracks, cfg)}
    return [t for i, t in enumerate(tracks) if i in keep]


def plant_groups(tracks: list[Tracklet], cfg: SplitConfig | None = None) -> list[list[int]]:
    """The tracklets' indices grouped into plants (module doc), each group in order."""
    cfg = cfg or SplitConfig()
    if len(tracks) < 2:
        return [[i] for i in range(len(tracks))]
    lives = [_Life.of(t) for t in tracks]
    parent = list(range(len(tracks)))

    def root(i: int) -> int:
        while parent[i] != i:
            i = parent[i]
        return i

    xy = np.array([np.median([d.world_xyz[:2] for d in t.detections], axis=0) for t in tracks])
    first = np.array([lf.stamps[0] for lf in lives])
    last = np.array([lf.stamps[-1] for lf in lives])
    near = (np.linalg.norm(xy[:, None] - xy[None], axis=2) < cfg.near_m) & \
        (first[:, None] <= last[None]) & (first[None] <= last[:, None])
    for i, j in zip(*np.nonzero(np.triu(near, 1))):
        if root(i) != root(j) and pieces_of_one_plant(lives[i], lives[j], cfg):
            parent[root(j)] = root(i)
    gap = np.maximum(first[:, None] - last[None], first[None] - last[:, None])
    again = (np.linalg.norm(xy[:, None] - xy[None], axis=2) < cfg.along_m) & (gap > 0) & \
        (gap <= cfg.reentry_s * 1e9)
    for i, j in zip(*np.nonzero(np.triu(again, 1))):
        if root(i) != root(j) and lives[i].sub_class == lives[j].sub_class:
            parent[root(j)] = root(i)
    groups: dict[int, list[int]] = {}
    for i in range(len(tracks)):
        groups.setdefault(root(i), []).append(i)
    return list(groups.values())
