"""Stereo depth as an OAK-D (or any block-matching stereo camera) measures it, from the true
depth of every pixel: what the colour camera's aligned depth image would hold.

The model works in disparity, the quantity the device matches, at the stereo imagers' own
resolution (OAK: 640×400, f = 320 / tan(hfov/2)):

- d = f·b / z; matching noise σd (subpixel matching ≈ 0.1 px on texture) grows where the
  image has little texture, so σz = z²·σd / (f·b) — the error grows with z²;
- d is quantised to the matcher's step (OAK subpixel mode: 3 fractional bits, 1/8 px; without
  subpixel: 1 px), so depth comes in steps that widen with z²;
- invalid (NaN) where one imager cannot see the point (occlusion edges: :func:`occluded`,
  the left/right check on the colour camera's own depth), where the disparity falls below one step or the depth
  beyond ``max_depth_m`` (the matcher's range), closer than ``min_depth_m``, and where the
  matching cost exceeds the confidence threshold;
- the cost (depthai's confidence map: 0 = sure, 255 = unsure) rises as local contrast falls:
  sky, water and shadowed dull soil are where real stereo fails; a device drops pixels whose
  cost is above ``confidence_threshold`` (200 in our configs).

Numbers: ``sigma_z(z)`` is the formula a test checks the noisy output against.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from statistics import NormalDist

import numpy as np


@dataclass(frozen=True)
class StereoModel:
    focal_px: float  # focal length of the stereo imagers at their resolution
    baseline_m: float
    sigma_px: float  # disparity noise on well-textured surfaces
    step_px: float  # disparity quantisation (0: continuous)
    min_depth_m: float
    max_depth_m: float
    confidence_threshold: int = 255  # 255 keeps every matched pixel
    hole_ratio: float = 0.0  # random dropouts on top
    contrast_ref: float = 0.04  # local grey-level std-dev (0..1) at which texture is "enough"

    @property
    def fb(self) -> float:
        return self.focal_px * self.baseline_m

    def sigma_z(self, z: np.ndarray | float) -> np.ndarray:
        """Depth noise σz = z²·σd/(f·b) on a well-textured surface (no quantisation)."""
        z = np.asarray(z, float)
        return z * z * self.sigma_px / self.fb

    def cost(self, contrast: np.ndarray) -> np.ndarray:
        """Matching cost 0..255 from the local contrast (std-dev of grey, 0..1). The
        exponential through OpenCV: numpy's float32 ``exp`` is the stereo model's costliest
        step (0.9 vs 0.2 ms at 640×400)."""
        import cv2

        c = np.asarray(contrast, np.float32) * np.float32(-1 / self.contrast_ref)
        cv2.exp(c, c)
        c *= np.float32(255.0)
        return c

    def measure(self, z: np.ndarray, seen_by_both: np.ndarray, contrast: np.ndarray,
                normals: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(depth float32 with NaN where invalid, confidence uint8) from the true depth ``z``
        (inf or 0 where nothing was hit); ``normals``: (3, H, W) standard normal draws
        (cost noise, disparity noise, dropouts), e.g. from a :class:`NormalPool`. One compiled
        pass per pixel (:func:`stereo_kernels.measure_pixels`); the cost's exponential stays
        OpenCV's, so the figures are those of the numpy steps of before, bit for bit."""
        from agrihil.sim.stereo_kernels import measure_pixels

        f32 = np.float32
        z = np.ascontiguousarray(z, f32)
        depth = np.empty(z.shape, f32)
        conf = np.empty(z.shape, np.uint8)
        fin = math.isfinite(self.max_depth_m)
        min_d = max(self.step_px, self.fb / self.max_depth_m if fin else 0.0)
        hole_q = NormalDist().inv_cdf(1.0 - self.hole_ratio) if self.hole_ratio > 0 else np.inf
        step = self.step_px if self.step_px > 0 else 0.0
        measure_pixels(z, np.ascontiguousarray(seen_by_both, bool),
                       np.ascontiguousarray(self.cost(contrast), f32),
                       *(np.ascontiguousarray(n, f32) for n in normals[:3]),
                       f32(self.fb), f32(2.0 * self.sigma_px / 255.0), f32(self.sigma_px),
                       f32(1 / step) if step else f32(0), f32(step), f32(min_d),
                       f32(self.min_depth_m), f32(self.max_depth_m if fin else np.inf),
                       f32(self.confidence_threshold), f32(hole_q), depth, conf)
        return depth, conf


class NormalPool:
    """Standard normal draws for per-pixel noise at the cost of a slice: one pool drawn once
    from ``rng``, and each call a window of it at an offset drawn from ``rng``.

    Why not ``rng.standard_normal`` per frame: at 640×400 three fields cost ~20 ms, most of
    the stereo model's time. Within a frame the values are independent draws; two frames see
    the same pool at different offsets, so each pixel's noise still changes from frame to
    frame (what a detector can observe); the run stays seeded and deterministic."""

    SLACK = 1 << 20  # offsets to choose from

    def __init__(self, rng: np.random.Generator) -> None:
        self.rng = rng
        self.values = np.zeros(0, np.float32)

    def normals(self, shape: tuple[int, ...]) -> np.ndarray:
        n = math.prod(shape)
        if len(self.values) < n + self.SLACK:
            self.values = self.rng.standard_normal(n + self.SLACK, dtype=np.float32)
        o = int(self.rng.integers(0, len(self.values) - n + 1))
        return self.values[o:o + n].reshape(shape)


def occluded(z: np.ndarray, fx_px: float, baseline_m: float, tol_px: float = 0.25) -> np.ndarray:
    """Pixels of a depth image (optical axis, inf/0 = nothing) that the left or the right
    imager (±baseline/2 along x) cannot see: the left/right check of a stereo matcher.

    Seen from the right imager, pixel u lands at x = u − d/2 (d = fx·b/z in this image's
    pixels); a surface further right that lands left of it has crossed over it, and being
    closer (larger d) hides it. So u is hidden from the right iff the minimum of x over the
    pixels to its right is below x(u), and from the left (mirror image) iff the maximum of
    u + d/2 over the pixels to its left is above it.

    Both running extremes in one compiled pass per row (:func:`stereo_kernels.hidden_rows`;
    before: OpenCV's erode/dilate over a window of (max d − min d)/2 pixels, the same
    result, at 4× the time)."""
    from agrihil.sim.stereo_kernels import hidden_rows

    hidden = np.empty(z.shape, bool)
    hidden_rows(np.ascontiguousarray(z, np.float32), np.float32(fx_px * baseline_m / 2),
                np.float32(tol_px), hidden)
    return hidden


def local_contrast(grey: np.ndarray, window: int = 5) -> np.ndarray:
    """Std-dev of grey levels (0..1) in a ``window``² box around each pixel (the texture a
    block matcher sees); ``grey`` float in 0..1 or uint8 (0..255). uint8 goes through
    OpenCV's box and squared-box filters straight from the bytes (no float copy first)."""
    import cv2

    k = (window, window)
    if grey.dtype == np.uint8:
        m = cv2.boxFilter(grey, cv2.CV_32F, k)
        m2 = cv2.sqrBoxFilter(grey, cv2.CV_32F, k)
        scale = np.float32(1 / 255)
    else:
        g = grey.astype(np.float32)
        m = cv2.blur(g, k)
        m2 = cv2.blur(g * g, k)
        scale = np.float32(1)
    m *= m
    m2 -= m
    np.maximum(m2, 0.0, out=m2)
    np.sqrt(m2, out=m2)
    m2 *= scale
    return m2
