"""The ``depth`` leader detector: the nearest large connected object in the driving corridor.

No training and no appearance model, so it finds any vehicle (or anything else big) ahead:

1. every ``stride``-th depth pixel into base_link (fusion's cached rays,
   ``depth_to_base_xyz``), kept inside the corridor: ``x_min_m``–``x_max_m`` ahead, within
   ``half_width_m`` of the centre line, ``z_min_m``–``z_max_m`` above the ground (the crop
   and the ground's bumps stay below ``z_min_m``);
2. the points into a bird's-eye occupancy grid (``cell_m``), cells with at least
   ``min_points`` points; one cell of dilation bridges the gaps stereo holes leave; connected
   components (OpenCV);
3. a component is *large* when it is at least ``min_width_m`` wide or ``min_height_m`` tall;
   the nearest large one (its 5th-percentile x) is the leader;
4. its image box (``tractor``), and the box of its upper rear face, where a cab's rear window
   is: points within ``face_depth_m`` of its nearest x and between ``window_top_m`` and
   ``window_bottom_m`` below its top (``cab_window``) — the leader's roof is its top.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from agrihil.fusion.depth_cloud import depth_to_base_xyz
from agrihil.messages import RgbdFrame
from agrihil.perception.leader.detector import CAB_WINDOW, TRACTOR, Detection


@dataclass
class DepthDetectorConfig:
    stride: int = 2
    x_min_m: float = 1.0
    x_max_m: float = 25.0
    half_width_m: float = 3.5
    z_min_m: float = 0.4
    z_max_m: float = 4.0
    cell_m: float = 0.25
    min_points: int = 2
    min_width_m: float = 0.8
    min_height_m: float = 1.0
    face_depth_m: float = 0.5
    window_top_m: float = 0.35
    window_bottom_m: float = 1.2


class DepthDetector:
    name = "depth"

    def __init__(self, config: DepthDetectorConfig | None = None) -> None:
        self.cfg = config or DepthDetectorConfig()

    def detect(self, frame: RgbdFrame) -> list[Detection]:
        c = self.cfg
        x, y, z, idx = depth_to_base_xyz(frame.depth, frame.intrinsics, frame.mount,
                                         stride=c.stride)
        keep = ((x >= c.x_min_m) & (x <= c.x_max_m) & (np.abs(y) <= c.half_width_m)
                & (z >= c.z_min_m) & (z <= c.z_max_m))
        if not keep.any():
            return []
        x, y, z, idx = x[keep], y[keep], z[keep], idx[keep]
        labels = self._components(x, y)
        best = self._nearest_large(x, y, z, labels)
        if best is None:
            return []
        sel = labels == best
        W = frame.intrinsics.width
        out = [self._box(idx[sel], W, TRACTOR, score=1.0)]
        xs, zs = x[sel], z[sel]
        top = float(np.percentile(zs, 99))
        face = ((xs <= np.percentile(xs, 5) + c.face_depth_m) & (zs <= top - c.window_top_m)
                & (zs >= top - c.window_bottom_m))
        if face.sum() >= 4:
            out.insert(0, self._box(idx[sel][face], W, CAB_WINDOW, score=1.0))
        return out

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
                       labels: np.ndarray) -> int | None:
        c = self.cfg
        best, best_x = None, np.inf
        for lab in np.unique(labels[labels > 0]):
            sel = labels == lab
            if sel.sum() < 8:
                continue
            ys, zs = y[sel], z[sel]
            wide = np.percentile(ys, 98) - np.percentile(ys, 2) >= c.min_width_m
            tall = np.percentile(zs, 98) - np.percentile(zs, 2) >= c.min_height_m
            near = float(np.percentile(x[sel], 5))
            if (wide or tall) and near < best_x:
                best, best_x = int(lab), near
        return best

    @staticmethod
    def _box(idx: np.ndarray, width: int, label: str, score: float) -> Detection:
        u, v = idx % width, idx // width
        return Detection(float(u.min()), float(v.min()), float(u.max() + 1), float(v.max() + 1),
                         score, label)
