"""Where the leader is: robust depth inside its box, back-projection, mount → base_link.

Seed 004 §2.3 reads the cab's rear-window centre from the ZED 2's depth point cloud. Here:

1. the box is shrunk about its centre (``shrink`` of its width and height are kept), so
   edge pixels (background, stereo occlusion holes at the silhouette) stay out;
2. depth = the median of the valid depth pixels in it, refined as the mean of *inverse* depth
   over the pixels within ``k_mad`` robust SDs of that median. Stereo noise is Gaussian in
   disparity (∝ 1/z, ``agrihil.sim.stereo``), so a mean of 1/z is unbiased where a mean of z
   is not (Jensen), and it averages over the disparity quantisation steps (1/8 px on an OAK:
   0.36 m of depth at 10 m) that a median would snap to;
3. the box centre's ray (the mean of the cached, distortion-aware pixel rays of the shrunk
   box, ``agrihil.fusion.depth_cloud.pixel_rays``) times that depth gives the point in the
   optical frame, and the camera mount takes it into base_link (x longitudinal, y lateral).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from agrihil.fusion.depth_cloud import pixel_rays
from agrihil.messages import CameraIntrinsics, Pose, camera_optical_to_base
from agrihil.perception.leader.detector import Detection

MAD_TO_SD = 1.4826


@dataclass(frozen=True, slots=True)
class Position:
    """The box's reference point: base_link (x, y, z), optical depth, pixels that voted."""

    base: tuple[float, float, float]
    depth_m: float
    pixels: int


def _span(lo: float, hi: float, shrink: float, size: int) -> tuple[int, int]:
    """Pixel indices [a, b) of the middle ``shrink`` of [lo, hi), centred exactly: the pixel
    count has the parity that puts the span's centre on the box's (pixel i spans [i, i+1))."""
    twice_centre = int(round(lo + hi - 1))  # 2 × the centre's pixel index
    n = max(1, int(round((hi - lo) * shrink)))
    if (n % 2 == 1) != (twice_centre % 2 == 0):
        n += 1
    a = (twice_centre - n + 1) // 2
    a, b = max(a, 0), min(a + n, size)
    return a, max(b, a + 1) if a < size else (size - 1, size)


def shrunk(det: Detection, shrink: float, intr: CameraIntrinsics) -> tuple[int, int, int, int]:
    """Integer pixel bounds (u0, v0, u1, v1) of the box shrunk about its centre, in the image."""
    u0, u1 = _span(det.u0, det.u1, shrink, intr.width)
    v0, v1 = _span(det.v0, det.v1, shrink, intr.height)
    return u0, v0, u1, v1


def robust_depth(values: np.ndarray, k_mad: float = 2.5, floor_m: float = 0.02) -> tuple[float, int]:
    """(depth, inliers) of the valid (finite, > 0) depths ``values``; (NaN, 0) if none."""
    z = values[np.isfinite(values) & (values > 0)]
    if z.size == 0:
        return math.nan, 0
    med = float(np.median(z))
    mad = float(np.median(np.abs(z - med))) * MAD_TO_SD
    keep = z[np.abs(z - med) <= max(k_mad * mad, floor_m)]
    return float(1.0 / np.mean(1.0 / keep)), int(keep.size)


def locate(depth: np.ndarray, det: Detection, intr: CameraIntrinsics, mount: Pose,
           shrink: float = 0.5, min_pixels: int = 5) -> Position | None:
    """The base_link point of the box's centre at its robust depth; None without enough depth.
    A detection that measured its own point (``optical_point``) is only moved into base_link."""
    if det.optical_point is not None:
        p = camera_optical_to_base(mount) @ np.append(np.asarray(det.optical_point, float), 1.0)
        return Position((float(p[0]), float(p[1]), float(p[2])), float(det.optical_point[2]), 0)
    u0, v0, u1, v1 = shrunk(det, shrink, intr)
    z, n = robust_depth(depth[v0:v1, u0:u1].ravel())
    if n < min_pixels:
        return None
    rx, ry = pixel_rays(intr)
    ray = np.array([float(rx[v0:v1, u0:u1].mean()), float(ry[v0:v1, u0:u1].mean()), 1.0])
    p = camera_optical_to_base(mount) @ np.append(ray * z, 1.0)
    return Position((float(p[0]), float(p[1]), float(p[2])), z, n)
