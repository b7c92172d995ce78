"""The ``depth`` leader detector: the nearest large connected object in the driving corridor.

No training and no appearance model, so it finds any vehicle (or anything else big) ahead:

1. every ``stride``-th depth pixel into base_link (fusion's cached rays,
   ``depth_to_base_xyz``), kept inside the corridor: ``x_min_m``–``x_max_m`` ahead, within
   ``half_width_m`` of the centre line, ``z_min_m`` + ``z_min_slope``·x to ``z_max_m`` above
   the ground (the crop, the ground's bumps and the follower's pitch stay below it);
2. the points into a bird's-eye occupancy grid (``cell_m``), cells with at least
   ``min_points`` points; one cell of dilation bridges the gaps stereo holes leave; connected
   components (OpenCV);
3. a component is *large* when it is at least ``min_width_m`` wide or ``min_height_m`` tall;
   the nearest large one (its 5th-percentile x) is the leader;
4. its image box (``tractor``), and the box of its upper rear face, where a cab's rear window
   is (``cab_window``): at full resolution, the points within ``face_depth_m`` of its nearest
   x and between ``window_top_m`` and ``window_bottom_m`` below its top (the leader's roof
   is its top), less the cab's side face a turned leader shows (:meth:`DepthDetector._rear`);
5. from the rear face's points in plan view, the leader's heading relative to base_link
   (``yaw_rad``: a line fit, the face runs along the leader's y axis) and, once the side face
   is cut off, the face's centre (``optical_point``): the middle of the points' extent along
   that line, at the band's middle height. The box's centre ray misses a turned face's centre
   by perspective (its nearer half spans more pixels), and a side face left in the box pulls
   it sideways: on the S-curve (±35° between the two tractors) the ray put the window
   0.11 m sideways, the face's centre 0.05 m (``measure`` frames in the issue-19 note).
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import cv2
import numpy as np

from agrihil.fusion.depth_cloud import depth_to_base_xyz, pixels_to_base_xyz
from agrihil.messages import RgbdFrame, camera_optical_to_base
from agrihil.perception.leader.detector import CAB_WINDOW, TRACTOR, Detection


@dataclass
class DepthDetectorConfig:
    stride: int = 2
    x_min_m: float = 1.0
    x_max_m: float = 25.0
    half_width_m: float = 3.5
    z_min_m: float = 0.4
    # the floor rises with distance: on rough ground the follower's pitch (±1–2°) lifts the
    # far ground by a third of a metre at 20 m, which would join the leader to the ground
    z_min_slope: float = 0.03
    z_max_m: float = 4.0
    cell_m: float = 0.25
    min_points: int = 2
    min_width_m: float = 0.8
    min_height_m: float = 1.0
    face_depth_m: float = 1.6  # the cab's depth: a turned leader shows a side too
    bins: int = 16  # column strips that tell the rear face from a side face
    face_bend_deg: float = 25.0  # a segment bent less from the face's direction is rear face
    corner_deg: float = 50.0  # a one-strip side must bend this much (else: stereo noise)
    # a cab's rear window: its centre ~0.8 m below the roof (seed 004's tractors, ours: 0.8 m);
    # the band stays above the fenders and rear tyres, which are wider than the cab
    window_top_m: float = 0.5
    window_bottom_m: float = 1.1
    edge_pct: float = 1.0  # the box spans these percentiles of the points' columns


class DepthDetector:
    name = "depth"

    def __init__(self, config: DepthDetectorConfig | None = None) -> None:
        self.cfg = config or DepthDetectorConfig()

    def detect(self, frame: RgbdFrame) -> list[Detection]:
        c = self.cfg
        x, y, z, idx = depth_to_base_xyz(frame.depth, frame.intrinsics, frame.mount,
                                         stride=c.stride)
        keep = ((x >= c.x_min_m) & (x <= c.x_max_m) & (np.abs(y) <= c.half_width_m)
                & (z >= c.z_min_m + c.z_min_slope * x) & (z <= c.z_max_m))
        if not keep.any():
            return []
        x, y, z, idx = x[keep], y[keep], z[keep], idx[keep]
        labels = self._components(x, y)
        found = self._nearest_large(x, y, z, labels)
        if found is None:
            return []
        best, near, top = found
        W = frame.intrinsics.width
        body = self._box(idx[labels == best], W, TRACTOR, score=1.0)
        face = self._face(frame, body, near, top)
        return [face, body] if face is not None else [body]

    def _face(self, frame: RgbdFrame, body: Detection, near_x: float, top_z: float
              ) -> Detection | None:
        """The window band of the object's rear face, at full resolution inside its box (the
        coarse pass's stride would quantise the box's centre by ``stride`` pixels)."""
        c = self.cfg
        u0, v0, u1, v1 = (int(body.u0), int(body.v0), int(np.ceil(body.u1)), int(np.ceil(body.v1)))
        x, y, z, idx = _box_to_base_xyz(frame, u0, v0, u1, v1)
        band = ((x <= near_x + c.face_depth_m) & (x >= near_x - c.face_depth_m)
                & (z <= top_z - c.window_top_m) & (z >= top_z - c.window_bottom_m))
        if band.sum() < 4:
            return None
        W = frame.intrinsics.width
        keep, clean = self._rear(x[band], y[band], idx[band] % W)
        box = self._box(idx[band][keep], W, CAB_WINDOW, score=1.0, pct=c.edge_pct)
        fx, fy = x[band][keep], y[band][keep]
        box = dataclasses.replace(box, yaw_rad=self._face_yaw(fx, fy))
        # the face's own centre only where the band is one face: with a side face left in,
        # the points' extent runs along the side too and the ray is the better guess
        if not clean or box.yaw_rad is None:
            return box
        xc, yc = self._face_centre(fx, fy, c.edge_pct)
        zc = top_z - (c.window_top_m + c.window_bottom_m) / 2
        p = np.linalg.inv(camera_optical_to_base(frame.mount)) @ np.array([xc, yc, zc, 1.0])
        return dataclasses.replace(box, optical_point=(float(p[0]), float(p[1]), float(p[2])))

    @staticmethod
    def _face_centre(x: np.ndarray, y: np.ndarray, pct: float) -> tuple[float, float]:
        """The plan-view middle of a face's points: on the line x = a + b·y fitted to them,
        half-way between the ``pct`` and 100 − ``pct`` percentiles of y (stereo noise is
        along the line of sight, ~x, so y bounds the face)."""
        b, a = np.polyfit(y.astype(np.float64), x.astype(np.float64), 1)
        lo, hi = _percentile_sorted(np.sort(y), (pct, 100 - pct))
        yc = float(lo + hi) / 2
        return float(a + b * yc), yc

    @staticmethod
    def _face_yaw(x: np.ndarray, y: np.ndarray) -> float | None:
        """The leader's heading relative to base_link from its rear face in plan view: the
        face runs along the leader's y axis, x = a + b·y with b = −tan(heading)."""
        if len(x) < 20 or np.ptp(y) < 0.3:
            return None
        b = np.polyfit(y.astype(np.float64), x.astype(np.float64), 1)[0]
        return float(-np.arctan(b))

    def _rear(self, x: np.ndarray, y: np.ndarray, u: np.ndarray) -> tuple[np.ndarray, bool]:
        """Which band points lie on the rear face, not on a side face a turned leader shows,
        and whether the band was found to be one face (then the kept points are it).

        The band is cut into ``bins`` column strips; the mean (x, y) of each traces the
        visible surface in plan view. The segments between neighbouring strips run along the
        rear face (their median direction: the rear face is most of the band) or bend away
        from it by more than ``face_bend_deg`` (a side, square to the rear; the strip that
        holds the corner bends part-way); the strips next to a rear segment are rear. A side
        shows at one end of the band: when the flags split into a rear block (at least half
        the strips) and a side block with at most one stray strip, only the rear block is
        kept. A side block of one strip must bend by ``corner_deg`` (a corner, not noise).
        Else every point is kept, and the band counts as one face only if no segment bends.

        (The rear face was once told by its direction from base_link's y axis, within 45°:
        at the S-curve's 30–35° between the tractors, the corner strip's mixed direction
        passed as rear and the whole band, side and all, was kept.)"""
        c = self.cfg
        nb = c.bins
        edges = np.linspace(u.min(), u.max() + 1, nb + 1)
        k = np.clip(np.searchsorted(edges, u, side="right") - 1, 0, nb - 1)
        counts = np.bincount(k, minlength=nb)
        keep_all = np.ones(len(u), bool)
        if (counts < 5).sum() > nb // 4:
            return keep_all, False
        xm, ym = _strip_means(x, y, k, counts)
        alpha = np.arctan2(np.diff(xm), -np.diff(ym))  # 0: a face square to base_link x
        finite = np.isfinite(alpha)
        if finite.sum() < nb // 2:
            return keep_all, False
        ref = float(np.median(alpha[finite]))
        with np.errstate(invalid="ignore"):  # NaN (an empty strip) bends: not rear
            bend = np.abs((alpha - ref + np.pi / 2) % np.pi - np.pi / 2)
            flat = bend < np.radians(c.face_bend_deg)
            corner = bend > np.radians(c.corner_deg)
        rear = np.zeros(nb, bool)  # a strip next to a rear segment
        rear[:-1] |= flat
        rear[1:] |= flat
        # rear strips, then side strips (or the mirror): the split that fits the flags best,
        # one stray strip forgiven, a rear of at least half; else the whole band is kept
        best = (0, 0, 0)  # (agreement, split, side on the right?)
        # prefix counts of rear and side strips: each split's tally without a pass per split
        r = [0, *np.cumsum(rear).tolist()]
        sd = [i - ri for i, ri in enumerate(r)]
        for j in range(nb // 2, nb):
            n_side = nb - j
            if sd[nb] - sd[j] >= min(n_side, 2) and (n_side >= 2 or corner[-1]):
                best = max(best, (r[j] + sd[nb] - sd[j], j, 1))
            if sd[n_side] >= min(n_side, 2) and (n_side >= 2 or corner[0]):
                best = max(best, (r[nb] - r[n_side] + sd[n_side], j, 0))
        agree, j, side_right = best
        if agree < nb - 1:
            return keep_all, bool(flat[finite].all())
        return (k < j if side_right else k >= nb - j), True

    def _components(self, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        """Per point, the label of its connected component on the bird's-eye grid (0 = none)."""
        c = self.cfg
        nx = int(np.ceil((c.x_max_m - c.x_min_m) / c.cell_m)) + 1
        ny = int(np.ceil(2 * c.half_width_m / c.cell_m)) + 1
        i = ((x - c.x_min_m) / c.cell_m).astype(np.int32)
        j = ((y + c.half_width_m) / c.cell_m).astype(np.int32)
        counts = np.bincount(i * ny + j, minlength=nx * ny).reshape(nx, ny)
        occ = (counts >= c.min_points).astype(np.uint8)
        occ = cv2.dilate(occ, np.ones((3, 3), np.uint8))
        _, grid = cv2.connectedComponents(occ, connectivity=8)
        lab = grid[i, j]
        lab[counts[i, j] < c.min_points] = 0  # a lone point in a dilated cell is not the object
        return lab

    def _nearest_large(self, x: np.ndarray, y: np.ndarray, z: np.ndarray,
                       labels: np.ndarray) -> tuple[int, float, float] | None:
        """The nearest large component: its label, its near x (5th percentile) and its top
        (99th percentile of z)."""
        c = self.cfg
        best, best_x, best_top = None, np.inf, 0.0
        # every component's points by one stable sort of the labels
        order = np.argsort(labels, kind="stable")
        ids, starts, sizes = np.unique(labels[order], return_index=True, return_counts=True)
        xo, yo, zo = x[order], y[order], z[order]
        for lab, a, n in zip(ids, starts, sizes):
            if lab <= 0 or n < 8:
                continue
            # one sort per coordinate for all of its percentiles (see _percentile_sorted)
            ys, zs = np.sort(yo[a:a + n]), np.sort(zo[a:a + n])
            wide = _percentile_sorted(ys, (2, 98)) @ (-1, 1) >= c.min_width_m
            tall = _percentile_sorted(zs, (2, 98)) @ (-1, 1) >= c.min_height_m
            near = float(_percentile_sorted(np.sort(xo[a:a + n]), 5))
            if (wide or tall) and near < best_x:
                best, best_x, best_top = int(lab), near, float(_percentile_sorted(zs, 99))
        return None if best is None else (best, best_x, best_top)

    @staticmethod
    def _box(idx: np.ndarray, width: int, label: str, score: float, pct: float = 0.0
             ) -> Detection:
        """The box of the pixels ``idx``; ``pct`` trims stray points (stereo noise at the
        silhouette) off each side."""
        u, v = np.sort(idx % width), np.sort(idx // width)
        u0, u1 = _percentile_sorted(u, (pct, 100 - pct))
        v0, v1 = _percentile_sorted(v, (pct, 100 - pct))
        return Detection(float(u0), float(v0), float(u1 + 1), float(v1 + 1), score, label)


def _box_to_base_xyz(frame: RgbdFrame, u0: int, v0: int, u1: int, v1: int
                     ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """``depth_to_base_xyz`` of the pixels in columns u0:u1, rows v0:v1 only (the same
    points, in the same order, with full-image indices), without back-projecting a whole
    NaN-filled copy of the frame to find them."""
    with np.errstate(invalid="ignore"):
        rows, cols = np.nonzero(frame.depth[v0:v1, u0:u1] > 0.0)  # NaN is False
    index = (rows + v0) * frame.intrinsics.width + (cols + u0)
    return pixels_to_base_xyz(frame.depth, index, frame.intrinsics, frame.mount)


def _strip_means(x: np.ndarray, y: np.ndarray, k: np.ndarray, counts: np.ndarray
                 ) -> tuple[np.ndarray, np.ndarray]:
    """Per strip ``k``, the mean (x, y) of its points whose x lies within 0.4 m of the
    strip's median x (NaN for a strip without points).

    A mean near the median: depth comes in disparity steps (0.15 m at 6.5 m on an OAK) that
    a median snaps to, which would fold a flat face into false corners. Every strip at once:
    one sort by (strip, x) gives the medians (np.median's middle pair, to the bit), weighted
    bincounts the means (float64 sums: within 1e-7 of np.mean's float32 ones)."""
    nb = len(counts)
    xs = _sorted_by_group(x, k)
    full = counts > 0
    start = np.cumsum(counts) - counts
    med = np.zeros(nb, x.dtype)
    med[full] = (xs[(start + (counts - 1) // 2)[full]] + xs[(start + counts // 2)[full]]) / 2
    near = np.abs(x - med[k]) < 0.4
    kn = k[near]
    n = np.bincount(kn, minlength=nb)
    with np.errstate(invalid="ignore", divide="ignore"):  # 0/0: an empty strip is NaN
        return (np.bincount(kn, x[near], nb) / n, np.bincount(kn, y[near], nb) / n)


def _sorted_by_group(x: np.ndarray, k: np.ndarray) -> np.ndarray:
    """float32 ``x`` sorted by group ``k`` (small non-negative ints), then by value: one sort
    of 64-bit integer keys, the group above x's order-preserving bit pattern (a float32's
    bits, sign-flipped, sort as unsigned ints). np.lexsort((x, k)) gives the same values,
    ~8x slower on the ~10k points of a leader's face."""
    bits = x.astype(np.float32, copy=False).view(np.uint32)
    flip = np.where(bits >> np.uint32(31), np.uint32(0xFFFFFFFF), np.uint32(0x80000000))
    keys = np.sort((k.astype(np.uint64) << np.uint64(32)) | (bits ^ flip).astype(np.uint64))
    low = (keys & np.uint64(0xFFFFFFFF)).astype(np.uint32)
    unflip = np.where(low >> np.uint32(31), np.uint32(0x80000000), np.uint32(0xFFFFFFFF))
    return (low ^ unflip).view(np.float32)


def _percentile_sorted(s: np.ndarray, q: float | tuple[float, ...]) -> np.ndarray | np.generic:
    """``np.percentile(a, q)`` (method ``linear``) of ``s = np.sort(a)``, bit for bit:
    numpy's own virtual index and lerp (float32 results for a scalar ``q``, float64 for a
    tuple, as numpy's weak promotion gives). Hand-written because np.percentile partitions
    the array again per call (~0.5 ms on 10k points here, a sort is ~0.06 ms) and the
    detector takes nine percentiles of the same few arrays per frame."""
    qs = np.true_divide(q, 100)
    v = (len(s) - 1) * np.atleast_1d(qs)
    i = np.minimum(np.floor(v), len(s) - 1).astype(np.intp)
    top = v >= len(s) - 1
    j = np.where(top, len(s) - 1, i + 1)
    i = np.where(top, len(s) - 1, i)
    g = v - np.floor(v)
    a, b = s[i], s[j]
    d = b - a
    t = float(g[0]) if np.ndim(qs) == 0 else g  # numpy: a scalar q's gamma is a weak float
    out = np.where(g >= 0.5, b - d * (1 - t), a + d * t)
    return out[0] if np.ndim(qs) == 0 else out
