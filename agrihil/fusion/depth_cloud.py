"""Depth image to point cloud: back-projection, mount transform, pass-through ROI, voxel grid.

The steps of seed 003 §3.1.1 on an :class:`~agrihil.messages.RgbdFrame`:

1. back-project every valid depth pixel through the pinhole model into the camera's optical
   frame. Lens distortion is handled by undistorting the pixel grid once per intrinsics with
   OpenCV (``cv2.undistortPoints`` iterated to convergence for ``plumb_bob`` /
   ``rational_polynomial``, ``cv2.fisheye.undistortPoints`` for ``equidistant``, the forward
   formula for RealSense's ``inverse_brown_conrady``) and caching the unit-depth rays, so a
   frame costs one multiply per pixel;
2. transform into ``base_link`` through the camera mount (the optical → REP-103 body
   rotation is ``agrihil.messages.camera_optical_to_base``; it is not repeated here);
3. pass-through ROI in base_link (seed 003: 3 m ahead, ±2 m to the sides, below 3 m height);
4. voxel grid with the **centroid** of the points in each voxel (seed 003: "all points located
   inside the same grid element will be approximated with their centroid").

Written with numpy rather than open3d's ``create_from_rgbd_image`` + ``voxel_down_sample``
because the ROI must be applied in base_link between the two, open3d needs a copy into its own
types at each step, and the numpy path is faster on this machine at 640×400 and 1280×720
(``benchmarks/bench_camera.py`` measures both side by side). The voxel grid here is anchored
at base_link's origin (voxel ``i`` spans ``[i·leaf, (i+1)·leaf)``) so voxels do not move
between frames; pass ``origin=`` to anchor it elsewhere (open3d anchors at the cloud's minimum
minus half a leaf, which the benchmark uses to check both give the same centroids).

Imports only messages, numpy, OpenCV and (for its compiled passes, ``depth_cloud_kernels``) numba
(fusion layer).
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass

import numpy as np

from agrihil.messages import CameraIntrinsics, PointCloud, Pose, RgbdFrame, camera_optical_to_base

BASE_FRAME = "base_link"


@dataclass(frozen=True, slots=True)
class Roi:
    """Axis-aligned pass-through box in base_link, metres.

    Defaults are seed 003 §3.1.1: "3 m in direction of travel and -2 m and +2 m in
    x-direction" — the seed's x is lateral, which is base_link y here — and "points higher
    than the expected maximum plant height of 3 m will also be cut off".
    """

    x_min: float = 0.0
    x_max: float = 3.0
    y_min: float = -2.0
    y_max: float = 2.0
    z_min: float = -math.inf
    z_max: float = 3.0

    def mask(self, points: np.ndarray) -> np.ndarray:
        """Which of (N, 3) points lie inside the box (bounds included)."""
        return self.mask_xyz(points[:, 0], points[:, 1], points[:, 2])

    def mask_xyz(self, x: np.ndarray, y: np.ndarray, z: np.ndarray) -> np.ndarray:
        m = (x >= self.x_min) & (x <= self.x_max)
        m &= y >= self.y_min
        m &= y <= self.y_max
        if self.z_min > -math.inf:
            m &= z >= self.z_min
        if self.z_max < math.inf:
            m &= z <= self.z_max
        return m


# --------------------------------------------------------------------------- rays


def _undistort_normalised(uv: np.ndarray, intr: CameraIntrinsics) -> np.ndarray:
    """Pixel coordinates (N, 2) → undistorted normalised image coordinates (N, 2)."""
    import cv2

    k = intr.matrix()
    d = np.asarray(intr.distortion, dtype=np.float64)
    pts = uv.reshape(-1, 1, 2).astype(np.float64)
    if intr.distortion_model == "inverse_brown_conrady":
        # RealSense: the coefficients map pixel → ideal, i.e. the forward Brown–Conrady
        # formula applied to the distorted point (as rs2_deproject_pixel_to_point does)
        xy = (uv - (intr.cx, intr.cy)) / (intr.fx, intr.fy)
        obj = np.concatenate([xy, np.ones((len(xy), 1))], axis=1).reshape(-1, 1, 3)
        out, _ = cv2.projectPoints(obj, np.zeros(3), np.zeros(3), np.eye(3), d[:5])
        return out.reshape(-1, 2)
    if intr.distortion_model == "equidistant":
        out = cv2.fisheye.undistortPoints(pts, k, d[:4],
                                          criteria=(cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS,
                                                    30, 1e-10))
    else:
        # the default 5 fixed-point iterations leave ~0.1 px at the corners of a wide lens
        out = cv2.undistortPoints(pts, k, d, criteria=(
            cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 40, 1e-10))
    return out.reshape(-1, 2)


def has_distortion(intr: CameraIntrinsics) -> bool:
    return intr.distortion_model != "none" and any(c != 0.0 for c in intr.distortion)


@functools.lru_cache(maxsize=16)
def pixel_rays(intr: CameraIntrinsics) -> tuple[np.ndarray, np.ndarray]:
    """Unit-depth rays (x/z, y/z), each (H, W) float32, for every pixel centre of ``intr``.

    Pixel (u, v) is the centre of column u, row v (OpenCV/ROS convention: the centre of the
    top-left pixel is (0, 0)). Cached per intrinsics: a camera's stream re-uses one grid.
    """
    u = np.arange(intr.width, dtype=np.float64)
    v = np.arange(intr.height, dtype=np.float64)
    if not has_distortion(intr):
        rx = np.broadcast_to((u - intr.cx) / intr.fx, (intr.height, intr.width))
        ry = np.broadcast_to(((v - intr.cy) / intr.fy)[:, None], (intr.height, intr.width))
    else:
        uu, vv = np.meshgrid(u, v)
        n = _undistort_normalised(np.stack([uu.ravel(), vv.ravel()], axis=1), intr)
        rx = n[:, 0].reshape(intr.height, intr.width)
        ry = n[:, 1].reshape(intr.height, intr.width)
    rx = np.ascontiguousarray(rx, dtype=np.float32)
    ry = np.ascontiguousarray(ry, dtype=np.float32)
    rx.flags.writeable = False
    ry.flags.writeable = False
    return rx, ry


# --------------------------------------------------------------------------- back-projection


def _check_shape(depth: np.ndarray, intr: CameraIntrinsics) -> None:
    if depth.shape != (intr.height, intr.width):
        raise ValueError(f"depth is {depth.shape[1]}x{depth.shape[0]} but intrinsics are "
                         f"{intr.width}x{intr.height}")


def _valid_index(depth: np.ndarray, stride: int, min_depth_m: float, max_depth_m: float
                 ) -> np.ndarray:
    """Flat indices (into the full image) of pixels with a usable depth."""
    with np.errstate(invalid="ignore"):
        if stride == 1:
            ok = (depth > max(min_depth_m, 0.0)) & (depth <= max_depth_m)  # NaN is False
            return np.flatnonzero(ok)
        sub = depth[::stride, ::stride]
        ok = (sub > max(min_depth_m, 0.0)) & (sub <= max_depth_m)
    rows, cols = np.nonzero(ok)
    return (rows * stride) * depth.shape[1] + cols * stride


def backproject(depth: np.ndarray, intr: CameraIntrinsics, *, stride: int = 1,
                min_depth_m: float = 0.0, max_depth_m: float = math.inf
                ) -> tuple[np.ndarray, np.ndarray]:
    """Valid depth pixels → (N, 3) float32 points in the optical frame, and their flat pixel
    indices into the full-resolution image (so colours can be picked).

    ``depth`` is metres along the optical axis (z, as every stereo camera reports it, not the
    ray length); NaN, non-positive and out-of-range pixels are skipped. ``stride`` keeps every
    stride-th row and column.
    """
    _check_shape(depth, intr)
    rx, ry = pixel_rays(intr)
    index = _valid_index(depth, stride, min_depth_m, max_depth_m)
    z = depth.ravel()[index].astype(np.float32, copy=False)
    pts = np.empty((z.size, 3), dtype=np.float32)
    np.multiply(rx.ravel()[index], z, out=pts[:, 0])
    np.multiply(ry.ravel()[index], z, out=pts[:, 1])
    pts[:, 2] = z
    return pts, index.astype(np.int64, copy=False)


@functools.lru_cache(maxsize=16)
def base_rays(intr: CameraIntrinsics, mount: Pose) -> tuple[np.ndarray, np.ndarray]:
    """Per pixel, the base_link displacement of one metre of optical depth, (3, H·W) float32,
    and the camera origin in base_link (3,): ``p = origin + depth · rays[:, pixel]``.

    Folding the mount rotation into the cached rays makes a frame's transform one
    multiply-add per coordinate instead of a 3x3 product per point.
    """
    rx, ry = pixel_rays(intr)
    t = camera_optical_to_base(mount)
    r = t[:3, :3]
    rays = (r[:, 0:1] * rx.ravel()[None, :].astype(np.float64)
            + r[:, 1:2] * ry.ravel()[None, :].astype(np.float64) + r[:, 2:3])
    rays = np.ascontiguousarray(rays, dtype=np.float32)
    rays.flags.writeable = False
    origin = t[:3, 3].astype(np.float32)
    origin.flags.writeable = False
    return rays, origin


def depth_to_base_xyz(depth: np.ndarray, intr: CameraIntrinsics, mount: Pose, *, stride: int = 1,
                      min_depth_m: float = 0.0, max_depth_m: float = math.inf
                      ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Back-project straight into base_link: contiguous x, y, z (float32) and pixel indices."""
    _check_shape(depth, intr)
    return pixels_to_base_xyz(depth, _valid_index(depth, stride, min_depth_m, max_depth_m),
                              intr, mount)


def pixels_to_base_xyz(depth: np.ndarray, index: np.ndarray, intr: CameraIntrinsics, mount: Pose
                       ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """The pixels at flat ``index`` (valid depths) into base_link: x, y, z (float32), index."""
    rays, o = base_rays(intr, mount)
    z = depth.ravel()[index].astype(np.float32, copy=False)
    xyz = []
    for a in range(3):
        c = rays[a][index]
        c *= z
        c += o[a]
        xyz.append(c)
    return xyz[0], xyz[1], xyz[2], index


def depth_to_base(depth: np.ndarray, intr: CameraIntrinsics, mount: Pose, **kw: float
                  ) -> tuple[np.ndarray, np.ndarray]:
    """Back-project and transform into base_link through the camera mount: (N, 3), indices."""
    x, y, z, index = depth_to_base_xyz(depth, intr, mount, **kw)  # type: ignore[arg-type]
    return np.stack([x, y, z], axis=1), index


# --------------------------------------------------------------------------- voxel grid

# a dense grid (bincount over every cell) beats sorting the voxel keys while the grid has at
# most this many cells per point (plus a small floor); beyond it, np.unique is faster and keeps
# memory bounded. The floor was 2M cells once: a 2,600-point ground cloud at 2 cm then filled a
# 500k-cell grid, 12 ms where np.unique takes 0.6 ms (same voxels, same order)
_DENSE_CELLS_PER_POINT = 8
_DENSE_CELLS_FLOOR = 16_384


def _group(idx: list[np.ndarray], n: int) -> tuple[np.ndarray, np.ndarray]:
    """Voxel number of every point (voxels in ascending (i, j, k) order) and points per voxel,
    from non-negative integer voxel coordinates."""
    dims = [int(i.max()) + 1 for i in idx]
    cells = dims[0] * dims[1] * dims[2]  # a Python int: cannot overflow
    if cells >= 2**62:  # one int64 key per voxel would overflow: sort the index rows instead
        _, inverse, counts = np.unique(np.stack(idx, axis=1), axis=0, return_inverse=True,
                                       return_counts=True)
        return inverse.ravel(), counts
    key = idx[0] * dims[1]
    key += idx[1]
    key *= dims[2]
    key += idx[2]
    if cells <= max(_DENSE_CELLS_FLOOR, _DENSE_CELLS_PER_POINT * n):
        full = np.bincount(key, minlength=cells)
        occupied = np.flatnonzero(full)
        lookup = np.empty(cells, dtype=np.int64)
        lookup[occupied] = np.arange(len(occupied))
        return lookup[key], full[occupied]
    _, inverse, counts = np.unique(key, return_inverse=True, return_counts=True)
    return inverse.ravel(), counts


def voxel_downsample(points: np.ndarray, leaf_m: float, colors: np.ndarray | None = None,
                     origin: np.ndarray | tuple[float, float, float] | None = None,
                     ) -> tuple[np.ndarray, np.ndarray | None, np.ndarray]:
    """Voxel grid with the centroid of each voxel (seed 003 §3.1.1).

    Returns ``(centroids (M, 3) float32, mean colours (M, 3) uint8 or None, counts (M,))``,
    voxels in ascending order of their (i, j, k) index. Voxel ``(i, j, k)`` spans
    ``origin + [i, i+1)·leaf`` etc.; ``origin`` defaults to (0, 0, 0).
    """
    # per coordinate on contiguous columns: reductions over an (N, 3) array's axis 0 are
    # strided and several times slower
    return _voxel_columns([np.ascontiguousarray(points[:, a]) for a in range(3)], leaf_m,
                          colors, origin)


def _voxel_columns(cols: list[np.ndarray], leaf_m: float, colors: np.ndarray | None,
                   origin: np.ndarray | tuple[float, float, float] | None,
                   ) -> tuple[np.ndarray, np.ndarray | None, np.ndarray]:
    """:func:`voxel_downsample` of points given as three contiguous x, y, z columns."""
    if leaf_m <= 0:
        raise ValueError(f"voxel leaf size must be positive, got {leaf_m}")
    if len(cols[0]) == 0:
        return (np.zeros((0, 3), np.float32), None if colors is None else
                np.zeros((0, 3), np.uint8), np.zeros(0, np.int64))
    o = None if origin is None else np.asarray(origin, dtype=np.float64)
    if o is None and all(c.dtype == np.float32 and c.flags.c_contiguous for c in cols):
        from agrihil.fusion.depth_cloud_kernels import voxel_index

        idx = [np.empty(len(c), np.int64) for c in cols]
        for c, i in zip(cols, idx):
            voxel_index(c, 1.0 / leaf_m, i)  # the loop below, compiled: the same integers
        return _centroids(cols, idx, colors)
    idx = []
    for a in range(3):
        # no copy of float64 columns and no subtraction of a zero origin: the same floors
        f = np.asarray(cols[a], np.float64) if o is None else cols[a].astype(np.float64) - o[a]
        f = f * (1.0 / leaf_m)
        i = np.floor(f, out=f).astype(np.int64)
        i -= i.min()
        idx.append(i)
    return _centroids(cols, idx, colors)


def _centroids(cols: list[np.ndarray], idx: list[np.ndarray], colors: np.ndarray | None,
               ) -> tuple[np.ndarray, np.ndarray | None, np.ndarray]:
    """Centroids, mean colours and counts of the voxels at integer coordinates ``idx``."""
    inverse, counts = _group(idx, len(cols[0]))
    m = len(counts)
    # sums in float64 (bincount's weights): float32 over ~10^4 points per voxel loses ~0.1 mm
    cent = np.empty((m, 3), dtype=np.float32)
    for a in range(3):
        cent[:, a] = np.bincount(inverse, weights=cols[a], minlength=m) / counts
    out_colors = None
    if colors is not None:
        out_colors = np.empty((m, 3), dtype=np.uint8)
        for a in range(3):
            s = np.bincount(inverse, weights=colors[:, a], minlength=m) / counts
            out_colors[:, a] = np.clip(np.rint(s), 0, 255).astype(np.uint8)
    return cent, out_colors, counts


# --------------------------------------------------------------------------- whole frame


@dataclass(frozen=True, slots=True)
class CloudSettings:
    """What :func:`rgbd_to_cloud` does; ``leaf_m=None`` skips the voxel grid."""

    roi: Roi | None = Roi()
    leaf_m: float | None = 0.05
    stride: int = 1
    min_depth_m: float = 0.2
    max_depth_m: float = 20.0
    colors: bool = True


def rgbd_to_cloud(frame: RgbdFrame, settings: CloudSettings = CloudSettings()) -> PointCloud:
    """One RGB-D frame → a base_link cloud: back-project, mount, ROI, voxel centroids."""
    if settings.roi is not None and settings.stride == 1 and frame.depth.dtype == np.float32:
        x, y, z, index = _roi_xyz(frame, settings)  # one compiled pass, the same points
    else:
        x, y, z, index = depth_to_base_xyz(frame.depth, frame.intrinsics, frame.mount,
                                           stride=settings.stride,
                                           min_depth_m=settings.min_depth_m,
                                           max_depth_m=settings.max_depth_m)
        if settings.roi is not None:
            keep = settings.roi.mask_xyz(x, y, z)
            x, y, z, index = x[keep], y[keep], z[keep], index[keep]
    colors = None
    if settings.colors and frame.rgb is not None and frame.rgb.ndim == 3 \
            and frame.rgb.shape[:2] == frame.depth.shape:
        colors = frame.rgb.reshape(-1, 3)[index]
    if settings.leaf_m is not None:  # from the columns: no (N, 3) stack to split again
        pts, colors, _ = _voxel_columns([x, y, z], settings.leaf_m, colors, None)
    else:
        pts = np.stack([x, y, z], axis=1)
    return PointCloud(frame.stamp_ns, BASE_FRAME, pts, colors=colors)


def _roi_xyz(frame: RgbdFrame, settings: CloudSettings
             ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """:func:`depth_to_base_xyz` then the ROI (a float32 depth, stride 1) in one numba pass:
    kept x, y, z (float32) and flat pixel indices, as the numpy steps give them."""
    from agrihil.fusion.depth_cloud_kernels import roi_points

    _check_shape(frame.depth, frame.intrinsics)
    rays, o = base_rays(frame.intrinsics, frame.mount)
    roi = settings.roi
    assert roi is not None
    f32 = np.float32  # NumPy 2 compares a float32 array with a Python float in float32
    lo = np.array([roi.x_min, roi.y_min, roi.z_min], f32)
    hi = np.array([roi.x_max, roi.y_max, roi.z_max], f32)
    n_px = frame.depth.size
    x, y, z = (np.empty(n_px, f32) for _ in range(3))
    index = np.empty(n_px, np.int64)
    n = roi_points(np.ascontiguousarray(frame.depth).ravel(), rays, o,
                   f32(max(settings.min_depth_m, 0.0)), f32(settings.max_depth_m), lo, hi,
                   roi.z_min > -math.inf, roi.z_max < math.inf, x, y, z, index)
    return x[:n], y[:n], z[:n], index[:n]
