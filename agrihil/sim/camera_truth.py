"""The simulated camera's per-pixel truth in one compiled pass over the rasteriser's buffers:
label and instance images, each plant's visible area (seed 002: A = Σ z²/(fx·fy) over its
pixels) and the leader's image boxes, for :class:`agrihil.sim.sensors.CameraSource`.

Why a hand-written loop (numba) and not numpy: as table lookups, masks, a weighted
``bincount`` and per-class ``flatnonzero`` they were ~7 passes over the image, ~6 ms a frame
at 640×400; one pass gives the same numbers (the area sums the same float32 weights in the
same pixel order in float64, as ``bincount`` does; min/max are exact), bit for bit.
"""

from __future__ import annotations

import numpy as np
from numba import njit

from agrihil.sim.world import Material

BOX_CLASSES = (Material.CAB_WINDOW, Material.TRACTOR_BODY)  # the leader's boxes, in order
_BODY, _CAB, _TYRE = int(Material.TRACTOR_BODY), int(Material.CAB_WINDOW), int(Material.TYRE)


@njit(cache=True, nogil=True, error_model="numpy")
def _pixels(prim: np.ndarray, z: np.ndarray, material: np.ndarray, inst_of: np.ndarray,
            label_of: np.ndarray, fxfy: np.float32, labels: np.ndarray, instances: np.ndarray,
            area: np.ndarray, box: np.ndarray, box_nan: np.ndarray
            ) -> None:  # pragma: no cover - compiled
    H, W = prim.shape
    for v in range(H):
        for u in range(W):
            m = material[v, u]
            i = inst_of[prim[v, u]]
            labels[v, u] = label_of[m]
            instances[v, u] = i + 1
            zz = z[v, u]
            if i >= 0:
                area[i] += np.float64(np.float32(zz * zz) / fxfy)
            if m == _BODY or m == _CAB or m == _TYRE:  # the leader
                for k in range(2):
                    if k == 1 or m == _CAB:  # box 0: the cab window, box 1: all of the leader
                        box[k, 0] = min(box[k, 0], u)
                        box[k, 1] = min(box[k, 1], v)
                        box[k, 3] = max(box[k, 3], u)
                        box[k, 4] = max(box[k, 4], v)
                        if zz != zz:
                            box_nan[k] = True
                        else:
                            box[k, 2] = min(box[k, 2], zz)
                            box[k, 5] = max(box[k, 5], zz)
                        box[k, 6] += 1


def frame_truth(prim: np.ndarray, z: np.ndarray, material: np.ndarray, inst_of: np.ndarray,
                label_of: np.ndarray, fxfy: float, n_plants: int
                ) -> tuple[np.ndarray, np.ndarray, np.ndarray, list[tuple[int, np.ndarray, int]]]:
    """(labels uint8, instances int32 = 1 + plant index or 0, visible area per plant
    (float64, ``n_plants``), leader boxes) of one frame: ``prim`` the rasteriser's ids
    (H, W), ``z`` optical depth (float32), ``material`` uint8, ``inst_of`` the plant
    index (-1 none) per prim, ``label_of`` the label per material. Leader boxes: per
    class of :data:`BOX_CLASSES` it shows, (class, corners [(u, v, z) min, (u, v, z)
    max + (1, 1, 0)] float32, pixel count); a NaN depth among its pixels makes its z NaN
    (as numpy's min/max)."""
    labels = np.empty(prim.shape, np.uint8)
    instances = np.empty(prim.shape, np.int32)
    area = np.zeros(n_plants, np.float64)
    box = np.zeros((2, 7), np.float64)  # per class: u, v, z min; u, v, z max; pixels
    box[:, :3], box[:, 3:6] = np.inf, -np.inf
    box_nan = np.zeros(2, np.bool_)
    _pixels(np.ascontiguousarray(prim), np.ascontiguousarray(z, np.float32),
            np.ascontiguousarray(material, np.uint8), np.ascontiguousarray(inst_of, np.int32),
            np.ascontiguousarray(label_of, np.uint8), np.float32(fxfy), labels, instances,
            area, box, box_nan)
    boxes = []
    for k, cls in enumerate(BOX_CLASSES):
        if box[k, 6] == 0:
            continue
        lo, hi = box[k, :3].copy(), box[k, 3:6].copy()
        hi[:2] += 1
        if box_nan[k]:
            lo[2] = hi[2] = np.nan
        boxes.append((int(cls), np.array([lo, hi], np.float32), int(box[k, 6])))
    return labels, instances, area, boxes
