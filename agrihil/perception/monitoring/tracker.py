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
  the current frame with the vehicle's motion and its depth.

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
            pairs = self._greedy(self._scores(world_base, dets))
            used = set()
            for ti, mi in pairs:
                self.live[ti].detections.append(dets[mi])
                self.live[ti].last_frame = frame
                used.add(mi)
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
        return len(t.detections) >= self.cfg.min_matches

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

    def _scores(self, world_base: np.ndarray, dets: list[Detection]) -> np.ndarray:
        """Score matrix (tracklets × masks), higher is better, -inf where Φ rejects the pair."""
        s = np.full((len(self.live), len(dets)), -np.inf)
        if not dets:
            return s
        W = self.k.width
        new = [d.instance.pixels for d in dets]
        centres = np.array([[np.mean(p % W), np.mean(p // W)] for p in new])
        boxes = np.array([d.instance.bbox() for d in dets])
        motions: dict[bytes, np.ndarray] = {}
        for ti, t in enumerate(self.live):
            prior = self._prior(t, world_base, motions)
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
    def _greedy(s: np.ndarray) -> list[tuple[int, int]]:
        """Algorithm 1's while-loop: the best remaining pair, then both leave the pool."""
        s = s.copy()
        pairs = []
        while s.size and np.isfinite(s).any():
            ti, mi = np.unravel_index(int(np.argmax(s)), s.shape)
            pairs.append((int(ti), int(mi)))
            s[ti, :] = -np.inf
            s[:, mi] = -np.inf
        return pairs


def _common(a: np.ndarray, b: np.ndarray) -> int:
    """How many values two sorted arrays of unique pixel indices share (a binary search of b in
    a: no sort of both, which ``np.intersect1d`` does on every call)."""
    i = np.minimum(np.searchsorted(a, b), len(a) - 1)
    return int(np.count_nonzero(a[i] == b))
