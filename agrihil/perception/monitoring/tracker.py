"""Tracking-via-segmentation, seed 002 Algorithm 1 (§4.3), so each plant is counted once.

Per frame: the masks fully inside the field of view (and, with depth filtering, q > 50 %,
eq. 9) are matched greedily to the live tracklets by the criterion Φ — the best pair first,
then both leave the pool — while the pair passes the criterion; unmatched masks start
tracklets; a tracklet not updated for α frames ends (Ψ). A tracklet counts once it holds
``min_matches`` masks (10; 3 with five-frame skips, §5.2.3).

Criteria:

- ``iou`` (eq. 6): IoU of the tracklet's last mask and the new mask, kept above γ = 0.1;
- ``dynamic_radius`` (§4.3.2): centres of mass; a mask matches inside a radius of half the
  larger side of the tracklet mask's bounding box × ``radius_weight`` (1.0, the seed's best),
  the closest centre first;
- either ``…_reprojection`` (§4.3.3, eqs. 7–8): the tracklet's last mask is first moved into
  the current frame with the vehicle's motion and its depth. Where a mask then holds two
  plants' tracklets (the segmenter merged them in this frame), the one Φ pairs with it takes
  it and the other is seen without a mask (:class:`_Merged`): it takes no other mask. Not
  the seed's: with five-frame skips the tracklet of a plant merged into its neighbour's mask
  took a new plant's mask within its radius meanwhile (maize seed 12, plant 1012).

Hand-written: Algorithm 1 is a dozen lines, and its greedy order and FOV rule are the seed's
(a Hungarian assignment, ``scipy.optimize.linear_sum_assignment``, would be a different
tracker).
"""

from __future__ import annotations

from collections import Counter
from dataclasses import dataclass, field

import cv2
import numpy as np

from agrihil.messages import CameraIntrinsics
from agrihil.perception.monitoring.geometry import camera_motion, reproject_pixels
from agrihil.perception.monitoring.segmenter import Instance

CRITERIA = ("iou", "iou_reprojection", "dynamic_radius", "dynamic_radius_reprojection")


def in_view(bbox: tuple[int, int, int, int], k: CameraIntrinsics, margin_px: int) -> bool:
    """Algorithm 1's FOV operator: the mask's box (u0, v0, u1, v1, inclusive) keeps
    ``margin_px`` from every image border, so the object is fully visible."""
    u0, v0, u1, v1 = bbox
    return u0 >= margin_px and v0 >= margin_px and u1 < k.width - margin_px and \
        v1 < k.height - margin_px


@dataclass
class Detection:
    """A measured mask: its instance, per-pixel depth (holes filled with the mask's median),
    visible area (eq. 5), depth share (eq. 9), world position and the pose of its frame."""

    instance: Instance
    stamp_ns: int
    depth: np.ndarray
    area_m2: float
    depth_share_pct: float
    world_xyz: np.ndarray
    world_base: np.ndarray  # 4×4 base_link in the world at this frame
    base_xyz: np.ndarray = field(default_factory=lambda: np.zeros(3))  # position in base_link
    truth_id: int = -1  # the simulator's plant under the mask (evaluation only)
    # base_link at this frame in the frame reprojection moves masks with (seed 002 eq. 7's W:
    # wheel odometry, smooth from frame to frame); None: world_base
    motion_base: np.ndarray | None = None

    @property
    def moved_base(self) -> np.ndarray:
        return self.world_base if self.motion_base is None else self.motion_base


@dataclass
class Tracklet:
    id: int
    last_frame: int  # the tracker's frame count when it was last updated
    detections: list[Detection] = field(default_factory=list)
    # classes decided over the whole track (subclass.py), which override the masks' vote
    decided: dict[str, str] = field(default_factory=dict)
    hidden: int = 0  # frames its plant was seen inside a neighbour's mask (_Merged)

    @property
    def last(self) -> Detection:
        return self.detections[-1]

    def majority(self, attr: str) -> str:
        """The track's class: its decided one, else the masks' vote."""
        return self.decided.get(attr) or self.vote(attr)

    def vote(self, attr: str) -> str:
        """The most frequent value; a tie goes to the value seen first (``max`` over a set
        broke it by string hash, which Python salts per process: two runs of one recording
        could count a plant as crop and as weed)."""
        return Counter(getattr(d.instance, attr) for d in self.detections).most_common(1)[0][0]


@dataclass
class TrackerConfig:
    criterion: str = "dynamic_radius_reprojection"
    gamma: float = 0.1  # IoU threshold (eq. 6)
    alpha: int = 5  # frames a tracklet may miss
    min_matches: int = 10  # masks before a tracklet counts (3 with skips)
    radius_weight: float = 1.0
    fov_margin_px: int = 1  # a mask this close to the border is not fully visible
    # reprojection: a mask holds a tracklet's plant when this share of the tracklet's moved
    # mask lies inside it, and two plants when their moved masks overlap less (_Merged)
    merged_share: float = 0.5
    merged_apart_m: float = 0.08  # two plants of a row stand further apart (splits.py's along_m)
    merged_counts: bool = False  # a frame seen in a merged mask counts as a match (_Merged)

    def __post_init__(self) -> None:
        if self.criterion not in CRITERIA:
            raise ValueError(f"criterion {self.criterion!r}: expected one of {', '.join(CRITERIA)}")


class Tracker:
    """Algorithm 1 over a stream of frames; ``finished`` and ``live`` hold the tracklets."""

    def __init__(self, config: TrackerConfig, intrinsics: CameraIntrinsics,
                 base_cam: np.ndarray) -> None:
        self.cfg = config
        self.k = intrinsics
        self.base_cam = base_cam
        self.live: list[Tracklet] = []
        self.finished: list[Tracklet] = []
        self._next_id = 1
        self.reproject = config.criterion.endswith("_reprojection")
        self.iou = config.criterion.startswith("iou")

    def in_fov(self, inst: Instance) -> bool:
        return in_view(inst.bbox(), self.k, self.cfg.fov_margin_px)

    def update(self, frame: int, world_base: np.ndarray, dets: list[Detection],
               motion_base: np.ndarray | None = None) -> list[Tracklet]:
        """One frame's detections (already FOV- and depth-filtered); ``frame`` counts the frames
        this tracker is given (skipped frames are not given); ``motion_base``: this frame's
        pose in the detections' ``motion_base`` frame (None: ``world_base``). Returns the
        tracklets that ended in this frame and count (for a live publisher)."""
        if motion_base is not None:
            world_base = motion_base
        if self.live:
            priors = self._priors(world_base)
            merged = _Merged(self, priors, dets, world_base) if self.reproject else None
            pairs, hidden = self._greedy(self._scores(priors, dets), merged)
            used = set()
            for ti, mi in pairs:
                self.live[ti].detections.append(dets[mi])
                self.live[ti].last_frame = frame
                used.add(mi)
            for ti in hidden:  # seen inside a neighbour's mask: its own last mask stays its prior
                self.live[ti].hidden += 1
                self.live[ti].last_frame = frame
            dets = [d for i, d in enumerate(dets) if i not in used]
        for d in dets:
            self.live.append(Tracklet(self._next_id, frame, [d]))
            self._next_id += 1
        return self._expire(frame)

    def close(self) -> list[Tracklet]:
        """End of the sequence: every live tracklet ends; returns those that count."""
        ended, self.live = self.live, []
        self.finished += ended
        return [t for t in ended if self.counts(t)]

    def counts(self, t: Tracklet) -> bool:
        seen = t.hidden if self.cfg.merged_counts else 0
        return len(t.detections) + seen >= self.cfg.min_matches

    def counted(self) -> list[Tracklet]:
        return [t for t in self.finished + self.live if self.counts(t)]

    def _expire(self, frame: int) -> list[Tracklet]:
        keep, ended = [], []
        for t in self.live:
            (ended if frame - t.last_frame >= self.cfg.alpha else keep).append(t)
        self.live = keep
        self.finished += ended
        return [t for t in ended if self.counts(t)]

    # -- Φ ----------------------------------------------------------------------------
    def _prior(self, t: Tracklet, world_base: np.ndarray,
               motions: dict[bytes, np.ndarray]) -> np.ndarray:
        """The tracklet's last mask as linear pixel indices in the current frame; ``motions``
        caches H per earlier pose (the tracklets updated in one frame share it)."""
        d = t.last
        if not self.reproject or np.array_equal(d.moved_base, world_base):
            return d.instance.pixels
        key = d.moved_base.tobytes()
        if key not in motions:
            motions[key] = camera_motion(d.moved_base, world_base, self.base_cam)
        v, u = np.divmod(d.instance.pixels, d.instance.width)
        u, v, ok = reproject_pixels(u.astype(float), v.astype(float), d.depth, self.k,
                                    motions[key])
        return self._raster(np.round(u[ok]).astype(int), np.round(v[ok]).astype(int))

    def _raster(self, u: np.ndarray, v: np.ndarray) -> np.ndarray:
        """Forward-mapped pixels → a hole-free mask (a 3×3 closing: an approaching plant grows)."""
        W, H = self.k.width, self.k.height
        inside = (u >= 0) & (u < W) & (v >= 0) & (v < H)
        u, v = u[inside], v[inside]
        if len(u) == 0:
            return np.zeros(0, np.int64)
        u0, v0 = int(u.min()), int(v.min())
        m = np.zeros((int(v.max()) - v0 + 3, int(u.max()) - u0 + 3), np.uint8)
        m[v - v0 + 1, u - u0 + 1] = 1
        m = cv2.morphologyEx(m, cv2.MORPH_CLOSE, np.ones((3, 3), np.uint8))
        vv, uu = np.nonzero(m)
        uu, vv = uu + u0 - 1, vv + v0 - 1
        ok = (uu >= 0) & (uu < W) & (vv >= 0) & (vv < H)
        return vv[ok].astype(np.int64) * W + uu[ok]  # row-major nonzero: sorted, unique

    def _priors(self, world_base: np.ndarray) -> list[np.ndarray]:
        """Every live tracklet's last mask in the current frame (:meth:`_prior`)."""
        motions: dict[bytes, np.ndarray] = {}
        return [self._prior(t, world_base, motions) for t in self.live]

    def _scores(self, priors: list[np.ndarray], dets: list[Detection]) -> np.ndarray:
        """Score matrix (tracklets × masks), higher is better, -inf where Φ rejects the pair."""
        s = np.full((len(self.live), len(dets)), -np.inf)
        if not dets:
            return s
        W = self.k.width
        new = [d.instance.pixels for d in dets]
        centres = np.array([[np.mean(p % W), np.mean(p // W)] for p in new])
        boxes = np.array([d.instance.bbox() for d in dets])
        for ti, prior in enumerate(priors):
            if len(prior) == 0:
                continue
            if self.iou:
                pu, pv = prior % W, prior // W
                overlap = (boxes[:, 0] <= pu.max()) & (boxes[:, 2] >= pu.min()) & \
                    (boxes[:, 1] <= pv.max()) & (boxes[:, 3] >= pv.min())
                for mi in np.flatnonzero(overlap):
                    p = new[mi]
                    inter = _common(prior, p)
                    iou = inter / (len(prior) + len(p) - inter)
                    if iou > self.cfg.gamma:
                        s[ti, mi] = iou
            else:
                pu, pv = prior % W, prior // W
                radius = self.cfg.radius_weight * max(pu.max() - pu.min(), pv.max() - pv.min()) / 2
                dist = np.hypot(centres[:, 0] - pu.mean(), centres[:, 1] - pv.mean())
                ok = dist <= max(radius, 1.0)
                s[ti, ok] = -dist[ok]
        return s

    @staticmethod
    def _greedy(s: np.ndarray, merged: _Merged | None = None
                ) -> tuple[list[tuple[int, int]], list[int]]:
        """Algorithm 1's while-loop: the best remaining pair, then both leave the pool; and
        with ``merged``, every tracklet whose plant the pair's mask also holds leaves it too
        (returned second: seen, merged with the pair's plant)."""
        s = s.copy()
        pairs: list[tuple[int, int]] = []
        hidden: list[int] = []
        while s.size and np.isfinite(s).any():
            ti, mi = (int(i) for i in np.unravel_index(int(np.argmax(s)), s.shape))
            pairs.append((ti, mi))
            s[ti, :] = -np.inf
            s[:, mi] = -np.inf
            for tj in merged.others(ti, mi) if merged else ():
                if tj not in hidden and all(tj != t for t, _ in pairs):
                    hidden.append(tj)
                    s[tj, :] = -np.inf
        return pairs, hidden


class _Merged:
    """Which tracklets a mask holds, with reprojection. The segmenter sometimes merges two
    plants of a row into one mask for a frame: the density between their stems dips to the
    stem test's line in one frame and not in the next (maize seed 12 plant 1008 has a mask of
    its own in every other frame, and shares its neighbour's between). A mask holds a
    tracklet's plant when most (``merged_share``) of the tracklet's moved mask lies inside it.
    Once Φ pairs a tracklet with a mask, each other tracklet the mask holds whose moved mask
    overlaps the pair's by less than that share and stands at least ``merged_apart_m`` from it
    along the row (two plants, not two pieces of one, which splits.py joins) is seen in this
    frame without a mask: it leaves the pool (no neighbour's mask within its radius), does not
    end, and its own last mask stays its prior (the merged one would put it between the two
    plants). Only a merge's first frame: after it the pair's moved mask is the merged one,
    which holds the other's too.

    Those frames do not count toward ``min_matches`` unless ``merged_counts``.

    The share is "most"; the 8 cm are splits.py's (the simulated rows' closest plants stand
    8.4 cm apart). On the tuning seeds (maize 12, strawberry 13) maize 12's five-frame skips
    go 0.071 → 0.058 (plant 1012 counted; strawberry 13 unchanged); a share of 0.3: 0.068,
    0.7: 0.071; without the distance test 0.058 too. With ``merged_counts`` 0.045 (plant
    1008 too: a mask of its own in 2 of its 5 skip frames). Of maize 12's such
    frames 22 of 26 are two plants (full rate), the rest two pieces of one plant 10–14 cm
    apart; strawberry 13: 3 of 3. Held out, strawberry seed 7 with ``merged_counts`` got
    worse (skips 0.056 → 0.081): a leaf tip of plant 255, 10–13 % of its plant's area and
    10–12 cm from it, seen as a plant in 3 frames, counts; nothing here tells it from a small
    plant beside a large one (maize 12's smallest right case: 15 %). So ``merged_counts`` is
    off: a choice seed 7 made, though no value was chosen on it."""

    def __init__(self, tracker: Tracker, priors: list[np.ndarray], dets: list[Detection],
                 world_base: np.ndarray) -> None:
        self.cfg, self.priors, self.dets = tracker.cfg, priors, dets
        inv = np.linalg.inv(world_base)
        self.along = np.array([_along(t.last, inv) for t in tracker.live])
        W = tracker.k.width
        # (u0, v0, u1, v1) of each moved mask; an empty one holds nothing (holds())
        self.boxes = np.array([((p % W).min(), p[0] // W, (p % W).max(), p[-1] // W)
                               if len(p) else (0, 0, -1, -1) for p in priors]).reshape(-1, 4)
        self.inside: dict[tuple[int, int], bool] = {}

    def holds(self, ti: int, mi: int) -> bool:
        """Whether mask ``mi`` holds most of tracklet ``ti``'s moved mask."""
        if (ti, mi) not in self.inside:
            p, m = self.priors[ti], self.dets[mi].instance.pixels
            self.inside[ti, mi] = len(p) > 0 and _common(m, p) >= self.cfg.merged_share * len(p)
        return self.inside[ti, mi]

    def others(self, ti: int, mi: int) -> list[int]:
        """The tracklets besides ``ti`` whose plants mask ``mi`` holds too (class doc)."""
        if not self.holds(ti, mi):
            return []
        u0, v0, u1, v1 = self.dets[mi].instance.bbox()
        b = self.boxes
        near = (np.abs(self.along - self.along[ti]) >= self.cfg.merged_apart_m) & \
            (b[:, 0] <= u1) & (b[:, 2] >= u0) & (b[:, 1] <= v1) & (b[:, 3] >= v0)
        near[ti] = False
        p = self.priors[ti]
        return [int(tj) for tj in np.flatnonzero(near) if self.holds(int(tj), mi) and
                _common(p, self.priors[tj]) < self.cfg.merged_share * min(len(p),
                                                                          len(self.priors[tj]))]


def _along(d: Detection, base_world: np.ndarray) -> float:
    """Where a mask's plant stands along the driving direction (base_link x) in the current
    frame's base_link (``base_world``: its inverse pose in the odometry's frame, in which
    reprojection moves masks)."""
    return float(base_world[0] @ (d.moved_base @ np.append(d.base_xyz, 1.0)))


def _common(a: np.ndarray, b: np.ndarray) -> int:
    """How many values two sorted arrays of unique pixel indices share (a binary search of b in
    a: no sort of both, which ``np.intersect1d`` does on every call)."""
    i = np.minimum(np.searchsorted(a, b), len(a) - 1)
    return int(np.count_nonzero(a[i] == b))
