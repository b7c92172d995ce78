"""Row centre-line segmentation behind one interface (seed 000 §2.2 i), picked by name.

A segmenter takes an RGB image (H, W, 3) uint8 and returns a binary mask (H, W) uint8 0/255
of crop-row pixels, in the image's own pixel grid. ``classical`` needs no training: excess
green ExG = 2g − r − b on chromaticity-normalised channels, Otsu's threshold on it (OpenCV),
an opening against speckle; then, since the line stage wants *centre lines* like the
network's masks, each horizontal band's column profile of vegetation is smoothed and its
peaks (scipy ``find_peaks``) are the row centres, joined band to band into a thin mask. A
component-per-plant mask would make every seedling its own "row"; the profile does not care
whether the crop is separate seedlings or a closed canopy. ``deeplab`` is the trained
DeepLabv3+ (``deeplab.py``), predicting centre lines directly.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from functools import cache

import cv2
import numpy as np
from scipy.ndimage import gaussian_filter1d

Segmenter = Callable[[np.ndarray], np.ndarray]


@dataclass
class ClassicalConfig:
    """ExG + Otsu, then centre lines from band profiles; sizes are fractions of the image, so
    any image size works."""

    open_frac: float = 0.006  # speckle: weeds' specks, single pixels
    min_exg: float = 0.02  # Otsu on a frame with no green at all must not invent rows
    bands: int = 30  # centre-line bands over the image height
    sigma_frac: float = 0.012  # profile smoothing (of the width): about a row's half width
    prominence: float = 0.12  # of the band's plant fraction, what a row peak must stand out
    min_fill: float = 0.05  # a band needs this much plant fraction at a peak
    link_frac: float = 0.03  # peaks of adjacent bands this close (of the width) are one line
    line_frac: float = 0.008  # drawn centre-line width (of the width)


def exg(rgb: np.ndarray) -> np.ndarray:
    """Excess green 2g − r − b on r, g, b = channel / (R + G + B), in [−1, 2]."""
    f = rgb.astype(np.float32)
    r, g, b = f[..., 0], f[..., 1], f[..., 2]
    return (2.0 * g - r - b) / (r + g + b + 1e-6)  # one division, not three


def exg_byte(e: np.ndarray) -> np.ndarray:
    """ExG [−1, 2] → [0, 255] (uint8), the scale Otsu's threshold works on."""
    return np.clip((e + 1.0) * 85.0, 0, 255).astype(np.uint8)


@cache
def _exg_byte_table() -> np.ndarray:
    """:func:`exg_byte` of :func:`exg` for every (2g − r − b, r + g + b): index
    (2g − r − b + 510)·766 + r + g + b = 1533g − 765(r + b) + 390660, computed with exg's
    own float32 operations (numerator and sum are exact in float32), so each entry is the
    byte exg gives; 782 kB, built once (~20 ms, in the detector's warm-up)."""
    num = np.arange(-510, 511, dtype=np.float32)[:, None]
    den = np.arange(766, dtype=np.float32)[None, :]
    return exg_byte(num / (den + np.float32(1e-6))).ravel()


def exg8(rgb: np.ndarray) -> np.ndarray:
    """``exg_byte(exg(rgb))`` by one table look-up per pixel on integer channel sums: the
    same bytes (every one of the 2²⁴ colours), at 60–80 % of the float pipeline's cost."""
    r, g, b = cv2.split(rgb)  # contiguous planes (numpy's channel views are strided)
    rb = cv2.add(r, b, dtype=cv2.CV_32S)  # exact in int32
    rb *= -765
    i = g.astype(np.int32)
    i *= 1533
    i += rb
    i += 390660
    return np.take(_exg_byte_table(), i)


def plant_mask(rgb: np.ndarray, cfg: ClassicalConfig | None = None) -> np.ndarray:
    """ExG, Otsu's threshold (OpenCV), an opening: the vegetation pixels (0/255)."""
    cfg = cfg or ClassicalConfig()
    thr, mask = cv2.threshold(exg8(rgb), 0, 255, cv2.THRESH_BINARY + cv2.THRESH_OTSU)
    if thr / 85.0 - 1.0 < cfg.min_exg:
        mask = (exg(rgb) > cfg.min_exg).astype(np.uint8) * 255
    k = max(1, int(round(cfg.open_frac * rgb.shape[0])))
    if k > 1:
        mask = cv2.morphologyEx(mask, cv2.MORPH_OPEN, np.ones((k, k), np.uint8))
    return mask


def band_peaks(mask: np.ndarray, cfg: ClassicalConfig) -> list[tuple[float, np.ndarray]]:
    """Per horizontal band: (band centre y, x of the row centres): peaks of the band's
    smoothed column profile of vegetation — a row is where plants are densest across it,
    whether the crop is sparse seedlings or a closed canopy."""
    from scipy.signal import find_peaks  # here: scipy.signal's ~2 s import, only when used

    h, w = mask.shape
    edges = np.linspace(0, h, cfg.bands + 1).round().astype(int)
    sigma = max(1.0, cfg.sigma_frac * w)
    # every band's column profile at once: integer sums over each band's rows, from
    # OpenCV's integral image (the same counts as numpy's reduceat over the band rows, at a
    # tenth of its cost); an empty band (an image lower than ``bands`` rows) sums nothing
    span = np.diff(edges)
    counts = np.diff(np.diff(cv2.integral((mask > 0).view(np.uint8))[edges], axis=0), axis=1)
    prof = gaussian_filter1d(counts / np.maximum(span, 1)[:, None], sigma, axis=1,
                             mode="nearest")
    # one find_peaks call for all bands (its Python overhead is most of its cost on a
    # 320-px profile): the profiles end to end, each followed by a run of a value above any
    # profile. The run stops the prominence search like the array's end does, its own
    # "peaks" fail the height bound, and it is ``distance`` long, so no band's peak can
    # suppress another band's. The distance rule ranks peaks by height with an unstable
    # sort, so where two peaks of one band are exactly as high (symmetric renders) the
    # order of a long array may differ from a band's own: those bands get their own call,
    # and per band the peaks are exactly what one call per band finds.
    distance = max(1, int(2 * sigma))
    wall = 4.0  # profiles are plant fractions in [0, 1]
    stride = w + distance
    padded = np.full((cfg.bands, stride), wall)
    padded[:, :w] = prof
    floor = cfg.prominence * np.maximum(prof.max(axis=1), 1e-6)  # each band's own bar
    flat = padded.ravel()
    height = (cfg.min_fill, wall / 2)
    peaks, _ = find_peaks(flat, prominence=(np.repeat(floor, stride), None), height=height,
                          distance=distance)
    cand, c = find_peaks(flat, height=height)  # what the distance rule ranks
    order = np.lexsort((c["peak_heights"], cand // stride))
    hb, hh = (cand // stride)[order], c["peak_heights"][order]
    tied = set(hb[1:][(hb[1:] == hb[:-1]) & (hh[1:] == hh[:-1])].tolist())
    band, x = np.divmod(peaks, stride)
    split = np.searchsorted(band, np.arange(cfg.bands + 1)).tolist()
    x = x.astype(np.float64)
    out = []
    for k, (e0, e1) in enumerate(zip(edges[:-1].tolist(), edges[1:].tolist())):
        if e1 <= e0:
            continue
        if k in tied:
            p = prof[k]
            xs, _ = find_peaks(p, prominence=cfg.prominence * max(p.max(), 1e-6),
                               height=cfg.min_fill, distance=distance)
            out.append((0.5 * (e0 + e1), xs.astype(np.float64)))
        else:
            out.append((0.5 * (e0 + e1), x[split[k]:split[k + 1]]))
    return out


def centre_lines(mask: np.ndarray, cfg: ClassicalConfig | None = None) -> np.ndarray:
    """A centre-line mask from a vegetation mask: each band's peaks joined to the nearest
    peak of the band below (within ``link_frac``), drawn ``line_frac`` wide; the mask runs
    from the top band's centre to the bottom band's."""
    cfg = cfg or ClassicalConfig()
    h, w = mask.shape
    out = np.zeros((h, w), np.uint8)
    thick = max(1, int(round(cfg.line_frac * w)))
    link = cfg.link_frac * w
    bands = band_peaks(mask, cfg)
    if len(bands) < 2:
        return out
    # a peak with no partner in the band below (or above) is a weed or a clod, not a row.
    # Every band's peaks at once (a loop over ~30 band pairs made ~8 numpy calls each): a
    # band's peaks ascend in x, so a peak's nearest in the band below is one of the two
    # that bracket it there; of two as near, the left one (argmin's first)
    ys = np.array([y for y, _ in bands])
    xs = np.concatenate([x for _, x in bands])
    k = np.repeat(np.arange(len(bands)), [len(x) for _, x in bands])  # each peak's band
    start = np.searchsorted(k, np.arange(len(bands) + 1))  # band b: xs[start[b]:start[b + 1]]
    key = k * (w + 1.0) + xs  # ascending: bands in order, x in [0, w) within each
    a = np.flatnonzero(k < len(bands) - 1)  # peaks with a band below
    lo, hi = start[k[a] + 1], start[k[a] + 2]  # the band below's peaks
    right = np.searchsorted(key, (k[a] + 1) * (w + 1.0) + xs[a])
    left = right - 1
    d_left = np.where(left >= lo, np.abs(xs[a] - xs[np.clip(left, 0, None)]), np.inf)
    d_right = np.where(right < hi, np.abs(xs[a] - xs[np.minimum(right, len(xs) - 1)]), np.inf)
    j = np.where(d_left <= d_right, left, right)
    ok = np.minimum(d_left, d_right) < link
    a, j = a[ok], j[ok]
    if len(a):  # one polylines call draws each 2-point segment exactly as cv2.line does
        ends = np.column_stack([xs[a], ys[k[a]], xs[j], ys[k[j]]])
        ends = np.rint(ends).astype(np.int32)  # half to even, as round()
        # an (N, 2, 2) array is N polylines to OpenCV, as a list of N arrays is, without
        # N array views made for the list
        cv2.polylines(out, ends.reshape(-1, 2, 2), False, 255, thick)
    return out


def classical(rgb: np.ndarray, cfg: ClassicalConfig | None = None) -> np.ndarray:
    """ExG + Otsu + opening, then the rows' centre lines (a mask like the network's)."""
    cfg = cfg or ClassicalConfig()
    return centre_lines(plant_mask(rgb, cfg), cfg)


def deeplab() -> Segmenter:
    """The shipped DeepLabv3+ checkpoint (``agrihil/models/rowseg_deeplab.pt``); torch is
    imported only when it is picked."""
    from agrihil.perception.rows_camera.deeplab import DeepLabSegmenter

    return DeepLabSegmenter()


SEGMENTERS: dict[str, Callable[[], Segmenter]] = {"classical": lambda: classical,
                                                  "deeplab": deeplab}


def segmenter(name: str) -> Segmenter:
    """The segmenter called ``name``."""
    if name not in SEGMENTERS:
        raise ValueError(f"segmentation {name!r}: expected one of {', '.join(SEGMENTERS)}")
    return SEGMENTERS[name]()
