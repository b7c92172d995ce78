"""Instance segmentation for crop monitoring (seed 002 §4.1): the interface every segmenter
implements, and the classical segmenter that ships.

Seed 002 uses a Mask R-CNN with a super-class head (plant or fruit) and a parallel sub-class
head (species or ripeness). :class:`Segmenter` is that contract: ``segment(frame)`` returns
:class:`Instance` masks with a super-class and a sub-class, so a learned segmenter plugs in
behind the same call. :class:`ClassicalSegmenter` needs no training:

1. vegetation by the excess-green index ExG = 2g − r − b on chromaticities (Woebbecke 1995),
   fruit by red dominance, both on pixels bright enough for a colour to mean something;
2. opening/closing and connected components (OpenCV), small components dropped;
3. touching plants split by a marker watershed (``scipy.ndimage.watershed_ift``: unlike
   ``cv2.watershed`` it labels every pixel, so no boundary line is lost from the area) on the
   height above the ground from depth and the mount — a plant is highest at its stem — with a
   distance-transform term so frames without depth still split; markers are the local maxima
   at least ``min_spacing_m`` apart at the component's depth;
4. sub-class by colour: plants by their median red/green ratio (weeds are yellower than the
   crop), fruit by hue (red = ripe, orange = turning).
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
    """One segmented object: its pixels (sorted linear indices into the image, row-major) and
    classes."""

    pixels: np.ndarray
    width: int
    super_class: str
    sub_class: str
    score: float = 1.0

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
    min_spacing_m: float = 0.10  # closest two stems may stand
    height_weight: float = 1.0  # elevation = height m + weight_dt · distance m
    distance_weight: float = 0.3
    weed_rg_ratio: float = 0.70  # median R/G above this: weed (crop ≈ 0.61, weeds ≈ 0.78)
    turning_rg_ratio: float = 2.2  # fruit R/G below this: turning, above: ripe


class ClassicalSegmenter:
    """Colour thresholds, connected components and a height watershed (see module doc)."""

    name = "classical"

    def __init__(self, config: ClassicalConfig | None = None) -> None:
        self.cfg = config or ClassicalConfig()

    def segment(self, frame: RgbdFrame) -> list[Instance]:
        rgb = frame.rgb.astype(np.float32)
        veg, fruit = self.masks(rgb)
        height = self._height(frame)
        out = []
        for mask, sup in ((veg, PLANT), (fruit, FRUIT)):
            for pix in self._instances(mask, frame, height):
                out.append(Instance(pix, frame.rgb.shape[1], sup, self._sub_class(rgb, pix, sup)))
        return out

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
        k = np.ones((3, 3), np.uint8)
        clean = [cv2.morphologyEx(cv2.morphologyEx(m.astype(np.uint8), cv2.MORPH_OPEN, k),
                                  cv2.MORPH_CLOSE, k).astype(bool) for m in (veg, fruit)]
        return clean[0], clean[1]

    def _height(self, frame: RgbdFrame) -> np.ndarray | None:
        """Height above base_link's ground plane per pixel (NaN without depth)."""
        d = frame.depth
        if d is None or d.shape != frame.rgb.shape[:2] or not np.isfinite(d).any():
            return None
        k = frame.intrinsics
        h, w = d.shape
        v, u = np.mgrid[0:h, 0:w]
        e = camera_optical_to_base(frame.mount)
        # z in base_link of the optical ray point (x, y, d): row 2 of E applied per pixel
        x = (u - k.cx) / k.fx * d
        y = (v - k.cy) / k.fy * d
        return (e[2, 0] * x + e[2, 1] * y + e[2, 2] * d + e[2, 3]).astype(np.float32)

    def _instances(self, mask: np.ndarray, frame: RgbdFrame,
                   height: np.ndarray | None) -> list[np.ndarray]:
        n, comp, stats, _ = cv2.connectedComponentsWithStats(mask.astype(np.uint8), connectivity=8)
        out: list[np.ndarray] = []
        w = mask.shape[1]
        for i in range(1, n):
            if stats[i, cv2.CC_STAT_AREA] < self.cfg.min_pixels:
                continue
            x0, y0 = stats[i, cv2.CC_STAT_LEFT], stats[i, cv2.CC_STAT_TOP]
            x1, y1 = x0 + stats[i, cv2.CC_STAT_WIDTH], y0 + stats[i, cv2.CC_STAT_HEIGHT]
            sub = comp[y0:y1, x0:x1] == i
            hs = None if height is None else height[y0:y1, x0:x1]
            ds = None if frame.depth is None else frame.depth[y0:y1, x0:x1]
            for part in self._split(sub, hs, ds, frame.intrinsics.fx):
                vv, uu = np.nonzero(part)
                out.append(np.sort((vv + y0) * w + (uu + x0)).astype(np.int64))
        return out

    def _split(self, sub: np.ndarray, height: np.ndarray | None, depth: np.ndarray | None,
               fx: float) -> list[np.ndarray]:
        """One component → its plants, by a marker watershed on the elevation."""
        c = self.cfg
        d_med = np.nanmedian(depth[sub]) if depth is not None and np.isfinite(depth[sub]).any() \
            else np.nan
        if not np.isfinite(d_med):
            d_med = 2.0
        px_per_m = fx / d_med
        spacing_px = max(3, int(round(c.min_spacing_m * px_per_m)))
        if sub.sum() < 2 * c.min_pixels or max(sub.shape) < spacing_px:
            return [sub]
        dist = cv2.distanceTransform(np.pad(sub, 1).astype(np.uint8), cv2.DIST_L2, 3)[1:-1, 1:-1]
        elev = c.distance_weight * dist / px_per_m
        if height is not None:
            hm = np.where(sub & np.isfinite(height), height, np.nan)
            if np.isfinite(hm).any():
                elev = elev + c.height_weight * np.nan_to_num(hm - np.nanmin(hm), nan=0.0)
        elev = cv2.GaussianBlur(elev.astype(np.float32), (0, 0), max(spacing_px / 6, 0.8))
        elev[~sub] = -1.0
        size = spacing_px | 1
        peaks = sub & (elev >= ndimage.maximum_filter(elev, size=size)) & (dist >= 1.5)
        markers, n = ndimage.label(peaks)
        if n <= 1:
            return [sub]
        top = float(elev[sub].max())
        cost = np.where(sub, (top - elev) / max(top, 1e-6) * 60000, 65535).astype(np.uint16)
        markers[~sub] = n + 1  # the background floods from outside
        lab = ndimage.watershed_ift(cost, markers.astype(np.int32))
        parts = [lab == j for j in range(1, n + 1)]
        return [p for p in parts if p.sum() >= c.min_pixels] or [sub]

    def _sub_class(self, rgb: np.ndarray, pix: np.ndarray, sup: str) -> str:
        flat = rgb.reshape(-1, 3)[pix]
        rg = float(np.median(flat[:, 0] / np.maximum(flat[:, 1], 1.0)))
        if sup == FRUIT:
            return "ripe" if rg > self.cfg.turning_rg_ratio else "turning"
        return "weed" if rg > self.cfg.weed_rg_ratio else "crop"
