"""Conversions every camera backend shares: device depth units to metres, distortion models to
the stack's names, intrinsics scaling and a sanity check of a finished frame.

Pure functions on numpy arrays and tuples — no device, no clock — so they are tested alone.
"""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np

from agrihil.calibration_file import Intrinsics
from agrihil.messages import CameraIntrinsics, RgbdFrame

# distortion vector lengths OpenCV accepts for the pinhole model, shortest first
_PINHOLE_LENGTHS = (5, 8, 12, 14)


def depth_u16_to_m(depth: np.ndarray, scale_m: float = 0.001, max_depth_m: float = math.inf,
                   min_depth_m: float = 0.0) -> np.ndarray:
    """Integer depth (0 = no measurement) → float32 metres, NaN where invalid or out of range.

    ``scale_m`` is the size of one count: 1 mm for OAK and ROS ``16UC1``, the device's depth
    scale for RealSense (also 1 mm on a D435i by default).
    """
    m = depth.astype(np.float32) * np.float32(scale_m)
    m[(depth == 0) | (m > max_depth_m) | (m < min_depth_m)] = np.nan
    return m


def depth_f32_clean(depth: np.ndarray, max_depth_m: float = math.inf,
                    min_depth_m: float = 0.0) -> np.ndarray:
    """Float depth in metres (ROS ``32FC1``) with 0, ±inf and out-of-range values → NaN."""
    m = np.array(depth, dtype=np.float32, copy=True)
    with np.errstate(invalid="ignore"):
        m[~np.isfinite(m) | (m <= 0) | (m > max_depth_m) | (m < min_depth_m)] = np.nan
    return m


def normalise_distortion(model: str, coeffs: tuple[float, ...] | list[float]
                         ) -> tuple[str, tuple[float, ...]]:
    """A distortion model + coefficients → the stack's (model, coefficients).

    Models: ``none``, ``plumb_bob`` (k1 k2 p1 p2 k3), ``rational_polynomial`` (… k4 k5 k6, and
    OpenCV's thin-prism/tilt terms when a device has them: 12 or 14 values), ``equidistant``
    (k1..k4, OpenCV fisheye). Trailing zeros are trimmed to the shortest OpenCV length, and an
    all-zero vector means ``none`` — so a rectified or undistorted stream says so plainly.
    """
    c = [float(x) for x in coeffs]
    m = model.lower()
    if m in ("fisheye", "equidistant", "kannala_brandt"):
        c = (c + [0.0] * 4)[:4]
        return ("none", ()) if not any(c) else ("equidistant", tuple(c))
    if m in ("none", "") or not any(c):
        return "none", ()
    if m not in ("plumb_bob", "rational_polynomial", "perspective", "brown_conrady",
                 "inverse_brown_conrady", "modified_brown_conrady"):
        raise ValueError(f"unsupported distortion model {model!r}")
    last = max(i for i, x in enumerate(c) if x != 0.0) + 1
    n = next((k for k in _PINHOLE_LENGTHS if k >= last), None)
    if n is None:
        raise ValueError(f"{len(c)} distortion coefficients; at most 14 are defined")
    c = (c + [0.0] * n)[:n]
    return ("plumb_bob" if n == 5 else "rational_polynomial"), tuple(c)


def scale_intrinsics(intr: CameraIntrinsics, width: int, height: int) -> CameraIntrinsics:
    """Intrinsics of the same lens at another output size (pure scaling, no crop).

    Pixel centres scale about the image corner: (c + 0.5)·s − 0.5 keeps the half-pixel right.
    """
    sx, sy = width / intr.width, height / intr.height
    return replace(intr, width=width, height=height, fx=intr.fx * sx, fy=intr.fy * sy,
                   cx=(intr.cx + 0.5) * sx - 0.5, cy=(intr.cy + 0.5) * sy - 0.5)


def with_calibrated_intrinsics(frame: RgbdFrame, calibrated: Intrinsics | None) -> RgbdFrame:
    """The frame carrying the calibration file's intrinsics (``Device.intrinsics``, scaled to
    the frame's size) instead of the ones the device reported; unchanged without them."""
    if calibrated is None:
        return frame
    c = calibrated
    intr = CameraIntrinsics(c.width, c.height, c.fx, c.fy, c.cx, c.cy, c.distortion_model,
                            tuple(c.distortion))
    h, w = frame.rgb.shape[:2]
    return replace(frame, intrinsics=scale_intrinsics(intr, w, h))


def frame_problem(frame: RgbdFrame) -> str | None:
    """Why a frame is unusable (one line naming the field), or None if it is sound."""
    i = frame.intrinsics
    if frame.depth.ndim != 2 or frame.depth.dtype != np.float32:
        return f"depth: expected a 2-D float32 array in metres, got {frame.depth.dtype} {frame.depth.shape}"
    if frame.depth.shape != (i.height, i.width):
        return (f"depth: {frame.depth.shape[1]}x{frame.depth.shape[0]} does not match the "
                f"intrinsics' {i.width}x{i.height}")
    if frame.rgb.ndim != 3 or frame.rgb.shape[2] != 3 or frame.rgb.dtype != np.uint8:
        return f"rgb: expected HxWx3 uint8, got {frame.rgb.dtype} {frame.rgb.shape}"
    if frame.rgb.shape[:2] != frame.depth.shape:
        return (f"rgb: {frame.rgb.shape[1]}x{frame.rgb.shape[0]} is not aligned with depth "
                f"{frame.depth.shape[1]}x{frame.depth.shape[0]}")
    if not (i.fx > 0 and i.fy > 0):
        return f"intrinsics: focal lengths must be positive, got fx={i.fx} fy={i.fy}"
    if frame.confidence is not None and frame.confidence.shape != frame.depth.shape:
        return f"confidence: shape {frame.confidence.shape} differs from depth {frame.depth.shape}"
    return None
