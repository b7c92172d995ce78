"""Instance segmentation for crop monitoring (seed 002 §4.1): the interface every segmenter
implements, and the classical segmenter that ships.

Seed 002 uses a Mask R-CNN with a super-class head (plant or fruit) and a parallel sub-class
head (species or ripeness). :class:`Segmenter` is that contract: ``segment(frame)`` returns
:class:`Instance` masks with a super-class and a sub-class, so a learned segmenter plugs in
behind the same call. :class:`ClassicalSegmenter` needs no training:

1. vegetation by the excess-green index ExG = 2g − r − b on chromaticities (Woebbecke 1995),
   fruit by red dominance, both on pixels bright enough for a colour to mean something;
2. specks dropped: pixels whose group (the mask closed by one pixel, so the broken 1-px
   blades of one rice plant stay one group) holds fewer than ``speck_px`` pixels. This
   replaced a 3×3 opening and closing, which erased blades thinner than the kernel (rice:
   vegetation recall 18 %, now 79 %) and whose closing added the soil between a plant's
   blades to its mask (rice precision 71 % without the opening); connected components
   (OpenCV) then make the instances, small ones dropped;
3. touching plants split at their stems: every pixel of a component goes to the ground
   (depth, intrinsics and mount), its visible area (eq. 5's d²/(fx·fy)) is binned from above,
   and the peaks of that density are the stems — leaves spread from the stem, so seen from
   above a plant's area is densest over it; each pixel joins the stem whose basin of that
   density holds it on the ground (the stem its bin reaches by steepest ascent: a split in
   the field, not in the image, where the plants' leaves cross). A basin's border follows the
   density's valley between two plants, so a large plant keeps its leaves that reach past the
   midpoint toward a small one. Hand-written: scipy's ``watershed_ift`` floods by the highest
   point on the way, which ties every bin below the two plants' saddle and hands them out in
   queue order (a 30 cm² plant 16 cm from a 200 cm² one took 144 cm² of it; steepest ascent
   7 cm², the nearest stem 17 cm²). This replaced the nearest stem (a Voronoi split), which
   gave a large plant's outer leaves to its smaller neighbour: on
   strawberry seed 13 plant 131, cut by the image's edge, lent 326 pixels to plant 132, whose
   mask then touched the border and never passed the field-of-view check (22 frames, never
   counted; dynamic radius with reprojection, seed 13: μNAE 0.052 → 0.024, maize seed 12 0.040
   → 0.030). Held out, strawberry seed 7 got worse (0.028 → 0.053): a large plant's leaf tip
   with a density peak of its own kept only the tip, whose centre stands 8.7 cm along the
   row from the plant's, past splits.py's 8 cm, so it counted twice. So the stems' basins
   (a peak that is not a stem goes with the stem nearest it) then join, lowest peak first,
   the neighbour over their highest saddle when that saddle stands above ``tip_saddle``
   (90 %) of the peak and the basin holds less than ``tip_share`` (a tenth) of the
   neighbour's area: the tip's leaf is a ridge back to its plant, while the stem test's
   straight line crosses bare ground beside it. Both values were chosen on the tuning seeds'
   frames (maize 12, strawberry 13; every stem basin beside a higher one, against the
   simulator's plant ids): on strawberry 13 such a join is right (both basins one plant) 55
   times and wrong 3, on maize 12 wrong 13 times (pieces of 10-40 cm²); at 70 % and any area
   it joined 497 different maize plants for 61 right. Masks per plant-frame, branch → this:
   maize 12 doubles 547 → 545, plant-frames with no mask 215 → 217; strawberry 13 1105 →
   1066, 65 → 66. Strawberry 7 and rice 11 were held out: seed 7 was only scored, never
   used to choose a value (dynamic radius with reprojection 0.053 → 0.028, skips 0.081 →
   0.056; two earlier forms of this join with the same values, non-stem peaks joining by
   saddle or basins joining per peak, scored 0.079 and 0.053 there). The Voronoi split itself
   replaced a height/distance-transform watershed in the image, which cut the crossing maize
   leaves into fragments (30 % of a plant per mask); without depth a component stays whole.
   The stems are the prominent local maxima of the density smoothed by σ 2 cm: taken
   highest first, a peak is a stem if toward every higher stem within ``dip_reach_m`` the
   density dips to ``stem_dip`` (70 %) of its height or below (a bump on one plant's own
   slope does not dip). Hand-written: scipy's ``find_peaks`` prominence is 1-D, and an
   h-maxima transform's absolute depth cannot serve a 30 cm² and a 200 cm² plant at once.
   This replaced every local maximum of 11 cm windows of the density smoothed by
   σ 3 cm, which turned a smaller plant 12–14 cm from a larger one, under its leaves, into a
   shoulder of the larger one's peak: the plant had no mask of its own for 6–18 frames
   (maize seed 12: 5 plants never counted);
4. sub-class by colour: plants by their median red/green ratio against the crop's in the same
   light (weeds are yellower than the crop), fruit by hue (red = ripe, orange = turning). The
   crop's ratio is the median over the frame's plants (the crop outnumbers the weeds in a
   row), carried from the last frame with at least ``ref_min_plants`` of them. This replaced
   a fixed ratio (0.70), which the light and white balance move: after the simulator's camera
   realism change the maize crop sits at 0.76 (weeds 0.83, strawberry crop 0.76, weeds 0.90)
   and every plant was a weed (held-out maize seed 12: 4 of 89 plants counted). Each mask
   keeps its ratio (``Instance.colour_rel``): a counted track's class is then decided from its
   colour and its size together (subclass.py).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol

import cv2
import numpy as np
from scipy import ndimage

from agrihil.messages import RgbdFrame, camera_optical_to_base

PLANT, FRUIT = "plant", "fruit"


@dataclass
class Instance:
    """One segmented object: its pixels (sorted linear indices into the image, row-major),
    classes and, for a plant the classical segmenter found, its median R/G over the crop's
    (step 4; NaN: no colour measured)."""

    pixels: np.ndarray
    width: int
    super_class: str
    sub_class: str
    score: float = 1.0
    colour_rel: float = float("nan")

    @property
    def u(self) -> np.ndarray:
        return self.pixels % self.width

    @property
    def v(self) -> np.ndarray:
        return self.pixels // self.width

    def bbox(self) -> tuple[int, int, int, int]:
        """(u0, v0, u1, v1), inclusive."""
        u, v = self.u, self.v
        return int(u.min()), int(v.min()), int(u.max()), int(v.max())


class Segmenter(Protocol):
    """What the monitoring pipeline needs of a segmenter (classical or learned)."""

    name: str

    def segment(self, frame: RgbdFrame) -> list[Instance]: ...


@dataclass
class ClassicalConfig:
    exg_threshold: float = 0.12  # ExG on chromaticities: crop ≈ 0.5, soil ≈ 0, water ≈ 0.02
    min_brightness: int = 25  # R+G+B below 3× this: too dark for a colour (mulch foil)
    fruit_red_ratio: float = 1.6  # R > ratio·G and R > ratio·B
    min_pixels: int = 30
    speck_px: int = 10  # a colour group smaller than this is noise, not a plant
    min_spacing_m: float = 0.10  # step 3 bins the ground at a tenth of this
    join_px: int = 4  # closing radius that joins the leaves of one plant into one component
    peak_ratio: float = 0.1  # a stem's area density is at least this share of the densest
    # step 3: the density smoothed by this many bins; a peak is a stem of its own if the
    # density dips to stem_dip × its height toward every higher stem within dip_reach_m
    stem_sigma_bins: float = 2.0
    stem_dip: float = 0.7
    dip_reach_m: float = 0.30
    # a stem's basin joins its neighbour (a leaf tip) over a saddle above tip_saddle × its
    # peak when it holds less than tip_share of the neighbour's area (step 3)
    tip_saddle: float = 0.9
    tip_share: float = 0.1
    # weed: median R/G above this × the crop's (the frame's median plant); crop and weed
    # albedos differ by ×1.11, rendered by ×1.09 (maize) to ×1.19 (strawberry)
    weed_rg_rel: float = 1.07
    ref_min_plants: int = 5  # plants a frame needs to set the crop's R/G
    turning_rg_ratio: float = 2.2  # fruit R/G below this: turning, above: ripe


class ClassicalSegmenter:
    """Colour thresholds, connected components and a split at the stems (see module doc)."""

    name = "classical"

    def __init__(self, config: ClassicalConfig | None = None) -> None:
        self.cfg = config or ClassicalConfig()
        self.crop_rg: float | None = None  # the crop's R/G in the last well-filled frame

    def segment(self, frame: RgbdFrame) -> list[Instance]:
        rgb = frame.rgb.astype(np.float32)
        veg, fruit = self.masks(rgb)
        ground = self._ground(frame)
        w = frame.rgb.shape[1]
        plants = [(pix, _rg(rgb, pix)) for pix in self._instances(veg, frame, ground)]
        ref = self._crop_rg_of([rg for _, rg in plants])
        out = [Instance(pix, w, PLANT, "weed" if rg > self.cfg.weed_rg_rel * ref else "crop",
                        colour_rel=rg / ref) for pix, rg in plants]
        for pix in self._instances(fruit, frame, ground):
            out.append(Instance(pix, w, FRUIT, "ripe" if _rg(rgb, pix) > self.cfg.turning_rg_ratio
                                else "turning"))
        return out

    def _crop_rg_of(self, ratios: list[float]) -> float:
        """The crop's R/G in this frame's light (module doc, step 4)."""
        if len(ratios) >= self.cfg.ref_min_plants or (self.crop_rg is None and ratios):
            ref = float(np.median(ratios))
            if len(ratios) >= self.cfg.ref_min_plants:
                self.crop_rg = ref
            return ref
        return self.crop_rg if self.crop_rg is not None else 1.0

    def masks(self, rgb: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(vegetation, fruit) boolean masks of an RGB image (float)."""
        c = self.cfg
        s = rgb.sum(axis=2)
        bright = s > 3 * c.min_brightness
        with np.errstate(divide="ignore", invalid="ignore"):
            chrom = rgb / np.maximum(s, 1.0)[..., None]
        exg = 2 * chrom[..., 1] - chrom[..., 0] - chrom[..., 2]
        r, g, b = rgb[..., 0], rgb[..., 1], rgb[..., 2]
        fruit = bright & (r > c.fruit_red_ratio * g) & (r > c.fruit_red_ratio * b)
        veg = bright & (exg > c.exg_threshold) & ~fruit
        return self._despeck(veg), self._despeck(fruit)

    def _despeck(self, mask: np.ndarray) -> np.ndarray:
        """The mask without its specks (see module doc, step 2): an area filter rather than an
        opening, so a plant's thinnest blades survive whatever their width in pixels."""
        grouped = cv2.morphologyEx(mask.astype(np.uint8), cv2.MORPH_CLOSE,
                                   np.ones((3, 3), np.uint8))
        n, lab, stats, _ = cv2.connectedComponentsWithStats(grouped, connectivity=8)
        keep = stats[:, cv2.CC_STAT_AREA] >= self.cfg.speck_px
        keep[0] = False
        return keep[lab] & mask

    def _ground(self, frame: RgbdFrame) -> np.ndarray | None:
        """Per pixel (H, W, 3): x, y in base_link of the point it sees, and its area d²/(fx·fy)
        (NaN without depth)."""
        d = frame.depth
        if d is None or d.shape != frame.rgb.shape[:2] or not np.isfinite(d).any():
            return None
        k = frame.intrinsics
        h, w = d.shape
        v, u = np.mgrid[0:h, 0:w]
        x = (u - k.cx) / k.fx * d
        y = (v - k.cy) / k.fy * d
        e = camera_optical_to_base(frame.mount)
        out = np.empty((h, w, 3), np.float32)
        for i in range(2):
            out[..., i] = e[i, 0] * x + e[i, 1] * y + e[i, 2] * d + e[i, 3]
        out[..., 2] = d * d / (k.fx * k.fy)
        return out

    def _instances(self, mask: np.ndarray, frame: RgbdFrame,
                   ground: np.ndarray | None) -> list[np.ndarray]:
        # components of the mask closed over small breaks (a leaf crossing another plant's),
        # then each instance keeps only the pixels the colour rule found
        r = self.cfg.join_px
        k = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * r + 1, 2 * r + 1))
        joined = cv2.morphologyEx(mask.astype(np.uint8), cv2.MORPH_CLOSE, k)
        n, comp, stats, _ = cv2.connectedComponentsWithStats(joined, connectivity=8)
        out: list[np.ndarray] = []
        w = mask.shape[1]
        for i in range(1, n):
            if stats[i, cv2.CC_STAT_AREA] < self.cfg.min_pixels:
                continue
            x0, y0 = stats[i, cv2.CC_STAT_LEFT], stats[i, cv2.CC_STAT_TOP]
            x1, y1 = x0 + stats[i, cv2.CC_STAT_WIDTH], y0 + stats[i, cv2.CC_STAT_HEIGHT]
            sub = (comp[y0:y1, x0:x1] == i) & mask[y0:y1, x0:x1]
            gs = None if ground is None else ground[y0:y1, x0:x1]
            for part in self._split(sub, gs):
                vv, uu = np.nonzero(part)
                if len(vv) >= self.cfg.min_pixels:
                    out.append(np.sort((vv + y0) * w + (uu + x0)).astype(np.int64))
        return out

    def _split(self, sub: np.ndarray, ground: np.ndarray | None) -> list[np.ndarray]:
        """One component → its plants: stems are the peaks of the component's visible area
        seen from above (leaves spread from the stem, so area is densest over it; see
        :func:`stems_on_ground`); every pixel goes to the stem whose basin of that density
        holds it on the ground (:func:`stem_basins`)."""
        c = self.cfg
        if ground is None or sub.sum() < 2 * c.min_pixels:
            return [sub]
        g = ground[sub]
        ok = np.isfinite(g).all(axis=1)
        if ok.sum() < c.min_pixels:
            return [sub]
        xy, area = g[ok, :2].astype(np.float64), g[ok, 2].astype(np.float64)
        density = _density(xy, area, c)  # both steps below read the same one
        stems = stems_on_ground(xy, area, c, density)
        if len(stems) <= 1:
            return [sub]
        lab = np.zeros(sub.shape, np.int32)
        vv, uu = np.nonzero(sub)
        lab[vv[ok], uu[ok]] = stem_basins(xy, area, stems, c, density) + 1
        if not ok.all():  # pixels without depth: the label of the nearest pixel with one
            idx = ndimage.distance_transform_edt(lab == 0, return_distances=False,
                                                 return_indices=True)
            lab = lab[idx[0], idx[1]]
        return [sub & (lab == j) for j in range(1, len(stems) + 1)]


# the smoothed area density, each point's bin, the grid's origin (m), the bin size (m)
Density = tuple[np.ndarray, np.ndarray, np.ndarray, float]


def stems_on_ground(xy: np.ndarray, area: np.ndarray, cfg: ClassicalConfig,
                    density: Density | None = None) -> np.ndarray:
    """(n, 2) stem positions (m) among one component's points on the ground ``xy`` (m) of
    visible areas ``area`` (m², eq. 5's d²/(fx·fy)), binned at a tenth of ``min_spacing_m``
    (module doc, step 3): the prominent local maxima of that density, smoothed. Empty: too
    small to split. ``density``: :func:`_density` of the same points, if already built."""
    dens, ij, lo, res = density or _density(xy, area, cfg)
    if max(dens.shape) < 5:
        return np.empty((0, 2))
    cand = _local_maxima(dens, 5, cfg.peak_ratio)
    cand = cand[np.argsort(-dens[cand[:, 0], cand[:, 1]], kind="stable")]
    reach = int(round(cfg.dip_reach_m / res))
    stems: list[tuple[int, int]] = []
    for q in cand:  # highest first: a lower peak must dip toward every higher stem near it
        if _dips_between(dens, q, stems, cfg.stem_dip, reach):
            stems.append(tuple(q))
    return lo + (np.array(stems, float).reshape(-1, 2) + 0.5) * res


def stem_basins(xy: np.ndarray, area: np.ndarray, stems: np.ndarray,
                cfg: ClassicalConfig, density: Density | None = None) -> np.ndarray:
    """Index into ``stems`` (n, 2) of each point ``xy``: the stem its bin climbs to on the
    smoothed area density (the one :func:`stems_on_ground` finds the stems in), every bin
    stepping to its highest 8-neighbour until none is higher; a peak that is not a stem goes
    with the stem nearest it. A leaf tip's basin then joins its plant's over their saddle
    (:func:`_join_basins`; module doc, step 3). ``density`` as in :func:`stems_on_ground`."""
    dens, ij, lo, res = density or _density(xy, area, cfg)
    w = dens.shape[1]
    flat = ij[:, 0] * w + ij[:, 1]
    sij = np.clip(np.floor((stems - lo) / res).astype(int), 0, np.array(dens.shape) - 1)
    sflat = sij[:, 0] * w + sij[:, 1]
    top = _climb(dens)
    peaks = np.union1d(top[flat], sflat)
    stem_of = np.full(len(peaks), -1)
    stem_of[np.searchsorted(peaks, sflat)] = np.arange(len(stems))
    other = stem_of < 0  # a peak that is not a stem: the stem nearest it
    at = lo + (np.column_stack([peaks // w, peaks % w]) + 0.5) * res
    stem_of[other] = np.argmin(((at[other][:, None] - stems[None]) ** 2).sum(2), 1)
    label = stem_of[np.searchsorted(peaks, top[flat])]
    grid = np.full(dens.size, -1)
    grid[flat] = label
    grid[sflat] = np.arange(len(stems))
    mass = np.bincount(label, weights=area, minlength=len(stems))
    return _join_basins(dens, grid.reshape(dens.shape), dens.ravel()[sflat], mass, cfg)[label]


def _join_basins(dens: np.ndarray, basin: np.ndarray, height: np.ndarray, mass: np.ndarray,
                 cfg: ClassicalConfig) -> np.ndarray:
    """Basins (``basin``: per bin, an index into the peaks' ``height`` and area ``mass``; -1
    empty), lowest peak first, each into the neighbour over its highest saddle (the higher of
    the lower sides of the touching bin pairs) if that saddle stands above ``tip_saddle`` ×
    its peak and it holds less than ``tip_share`` of the neighbour's area: a large plant's
    leaf tip with a peak of its own, whose leaf is a ridge back to the plant (module doc,
    step 3). Per basin, the basin it ends in."""
    n = len(height)
    sad = np.full((n, n), -np.inf)
    for a, b, da, db in ((basin[1:], basin[:-1], dens[1:], dens[:-1]),
                         (basin[:, 1:], basin[:, :-1], dens[:, 1:], dens[:, :-1]),
                         (basin[1:, 1:], basin[:-1, :-1], dens[1:, 1:], dens[:-1, :-1]),
                         (basin[1:, :-1], basin[:-1, 1:], dens[1:, :-1], dens[:-1, 1:])):
        cut = (a != b) & (a >= 0) & (b >= 0)
        np.maximum.at(sad, (a[cut], b[cut]), np.minimum(da, db)[cut])
    sad = np.maximum(sad, sad.T)
    owner, mass = np.arange(n), mass.copy()
    for k in np.argsort(height, kind="stable"):
        j = int(np.argmax(sad[k]))
        if (not np.isfinite(sad[k, j]) or sad[k, j] <= cfg.tip_saddle * height[k]
                or mass[k] >= cfg.tip_share * mass[j]):
            continue
        owner[owner == k] = j
        mass[j] += mass[k]
        sad[j] = np.maximum(sad[j], sad[k])
        sad[:, j] = sad[j]
        sad[k], sad[:, k], sad[j, j] = -np.inf, -np.inf, -np.inf
    return owner


def _climb(dens: np.ndarray) -> np.ndarray:
    """Per bin (flat index), the flat index of the local maximum that steepest ascent over the
    8-neighbours reaches from it (pointer jumping: log₂ of the longest path in rounds)."""
    h, w = dens.shape
    pad = np.pad(dens, 1, constant_values=-np.inf)
    steps = [(a, b) for a in (-1, 0, 1) for b in (-1, 0, 1)]
    around = np.stack([pad[1 + a:1 + a + h, 1 + b:1 + b + w] for a, b in steps])
    best = np.where(around.max(0) > dens, np.argmax(around, 0), steps.index((0, 0)))
    da, db = np.array(steps).T
    ii, jj = np.mgrid[0:h, 0:w]
    ptr = ((ii + da[best]) * w + jj + db[best]).ravel()
    while True:
        nxt = ptr[ptr]
        if np.array_equal(nxt, ptr):
            return ptr
        ptr = nxt


def _density(xy: np.ndarray, area: np.ndarray, cfg: ClassicalConfig) -> Density:
    """The visible area ``area`` at ``xy`` binned at a tenth of ``min_spacing_m`` and smoothed:
    (density, each point's bin, the grid's origin (m), the bin size (m))."""
    res = cfg.min_spacing_m / 10
    lo = xy.min(0)
    ij = np.floor((xy - lo) / res).astype(int)
    dens = np.zeros(tuple(ij.max(0) + 1))
    np.add.at(dens, (ij[:, 0], ij[:, 1]), area)
    return ndimage.gaussian_filter(dens, sigma=cfg.stem_sigma_bins, mode="constant"), ij, lo, res


def _local_maxima(dens: np.ndarray, size: int, ratio: float) -> np.ndarray:
    """(n, 2) bins that are the maximum of their size × size window and above ``ratio`` × the
    densest bin."""
    peaks = (dens >= ndimage.maximum_filter(dens, size=size, mode="constant")) & \
        (dens > ratio * dens.max())
    return np.argwhere(peaks)


def _dips_between(dens: np.ndarray, q: np.ndarray, stems: list[tuple[int, int]], dip: float,
                  reach: int) -> bool:
    """Whether, on the straight line from bin ``q`` to every stem within ``reach`` bins, the
    density falls to ``dip`` × its height at ``q`` or below: q's own peak, not a bump on a
    neighbour's slope (a relative prominence of at least 1 − dip)."""
    if not stems:
        return True
    st = np.asarray(stems, float)
    st = st[np.hypot(*(st - q).T) <= reach]
    if len(st) == 0:
        return True
    s = np.linspace(0.0, 1.0, reach + 2)
    pts = q[None, None, :] + s[None, :, None] * (st - q)[:, None, :]
    line = ndimage.map_coordinates(dens, pts.reshape(-1, 2).T, order=1).reshape(len(st), -1)
    return bool((line.min(axis=1) <= dip * dens[q[0], q[1]]).all())


def _rg(rgb: np.ndarray, pix: np.ndarray) -> float:
    """Median red/green ratio of a mask's pixels."""
    flat = rgb.reshape(-1, 3)[pix]
    return float(np.median(flat[:, 0] / np.maximum(flat[:, 1], 1.0)))
