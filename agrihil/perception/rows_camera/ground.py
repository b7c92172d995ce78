"""Image rows onto the ground, in base_link: camera mount + fusion's ground plane.

A pixel (u, v) is a ray from the camera's optical centre, d = ((u − cx)/fx, (v − cy)/fy, 1)
in the optical frame (z forward, x right, y down), turned into base_link by the camera mount
(``camera_optical_to_base``). It meets the ground plane z = a·x + b·y + c (base_link; fusion's
``ground_plane`` estimate, published in its diagnostics as plane_a, plane_b, plane_c_m; the
flat z = 0 until one arrives) at t = (a·oₓ + b·o_y + c − o_z)/(d_z − a·dₓ − b·d_y). Each image
row's sampled points land on the ground and a least-squares line lateral = y₀ + slope·x
through them is the row in base_link.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import lru_cache

import numpy as np

from agrihil.messages import CameraIntrinsics, Pose, camera_optical_to_base
from agrihil.perception.rows_camera.lines import RowFit


@dataclass(frozen=True)
class GroundLine:
    """A row on the ground in base_link: lateral y = y0 + slope·x, over [x_near, x_far]."""

    y0: float
    slope: float
    x_near: float
    x_far: float

    def at(self, x: float) -> float:
        return self.y0 + self.slope * x


@lru_cache(maxsize=16)
def optical_to_base(mount: Pose) -> np.ndarray:
    """``camera_optical_to_base`` of a mount, read-only and kept: a frame projects three times
    (search region, corridor, rows) through a mount that rarely changes, and building the
    transform cost a third of each projection."""
    T = camera_optical_to_base(mount)
    T.setflags(write=False)
    return T


def pixels_to_ground(uv: np.ndarray, intr: CameraIntrinsics, mount: Pose,
                     plane: tuple[float, float, float] = (0.0, 0.0, 0.0),
                     max_range_m: float = 15.0) -> np.ndarray:
    """(N, 2) pixels → (N, 3) base_link points on the plane; NaN where the ray misses it
    (above the horizon) or lands beyond ``max_range_m``."""
    uv = np.asarray(uv, float).reshape(-1, 2)
    T = optical_to_base(mount)
    d_opt = np.empty((len(uv), 3))
    d_opt[:, 0] = (uv[:, 0] - intr.cx) / intr.fx
    d_opt[:, 1] = (uv[:, 1] - intr.cy) / intr.fy
    d_opt[:, 2] = 1.0
    d = d_opt @ T[:3, :3].T
    o = T[:3, 3]
    a, b, c = plane
    den = d[:, 2] - a * d[:, 0] - b * d[:, 1]
    with np.errstate(divide="ignore", invalid="ignore"):
        t = (a * o[0] + b * o[1] + c - o[2]) / den
    p = o + t[:, None] * d
    bad = ~(t > 0)
    if max_range_m < math.inf:  # nothing lies beyond an infinite range (NaN included)
        bad |= np.hypot(p[:, 0], p[:, 1]) > max_range_m
    p[bad] = np.nan
    return p


def ground_to_pixels(p: np.ndarray, intr: CameraIntrinsics, mount: Pose) -> np.ndarray:
    """(N, 3) base_link points → (N, 2) pixels (u, v); NaN for points behind the camera."""
    T = optical_to_base(mount)
    q = (np.asarray(p, float).reshape(-1, 3) - T[:3, 3]) @ T[:3, :3]  # into the optical frame
    with np.errstate(divide="ignore", invalid="ignore"):
        uv = np.column_stack([intr.fx * q[:, 0] / q[:, 2] + intr.cx,
                              intr.fy * q[:, 1] / q[:, 2] + intr.cy])
    uv[q[:, 2] <= 0] = np.nan
    return uv


def ground_line(polyline: np.ndarray, intr: CameraIntrinsics, mount: Pose,
                plane: tuple[float, float, float] = (0.0, 0.0, 0.0)) -> GroundLine | None:
    """The least-squares ground line of an image polyline (x, y pixels); None if fewer than
    two of its points land on the ground."""
    return ground_lines([polyline], intr, mount, plane)[0]


def ground_lines(polylines: list[np.ndarray] | np.ndarray, intr: CameraIntrinsics, mount: Pose,
                 plane: tuple[float, float, float] = (0.0, 0.0, 0.0)) -> list[GroundLine | None]:
    """:func:`ground_line` of each polyline, all projected in one call (the mount's
    transform is built once a frame, not once a row); polylines of one length (an (R, n, 2)
    array, :func:`row_polylines`) are also fitted all at once: the same least squares, to
    the last bit or two (sums in another order)."""
    if not len(polylines):
        return []
    if isinstance(polylines, np.ndarray) and polylines.ndim == 3:
        return _ground_lines_even(polylines, intr, mount, plane)
    pts = pixels_to_ground(np.vstack(polylines), intr, mount, plane)
    out: list[GroundLine | None] = []
    for p in np.split(pts, np.cumsum([len(q) for q in polylines])[:-1]):
        p = p[np.isfinite(p[:, 0])]
        if len(p) < 2 or np.ptp(p[:, 0]) < 0.05:
            out.append(None)
            continue
        x, y = p[:, 0], p[:, 1]
        dx = x - x.mean()
        slope = float(dx @ (y - y.mean()) / (dx @ dx))  # least squares, as np.polyfit(x, y, 1)
        out.append(GroundLine(float(y.mean() - slope * x.mean()), slope, float(x.min()),
                              float(x.max())))
    return out


def _ground_lines_even(polylines: np.ndarray, intr: CameraIntrinsics, mount: Pose,
                       plane: tuple[float, float, float]) -> list[GroundLine | None]:
    """:func:`ground_lines` of (R, n, 2) polylines: a dozen rows a frame cost a dozen numpy
    calls each one by one, more than their arithmetic. A row's points that miss the ground
    (NaN) count as zeros in its sums, weighted out."""
    r, n = polylines.shape[:2]
    p = pixels_to_ground(polylines.reshape(-1, 2), intr, mount, plane).reshape(r, n, 3)
    ok = np.isfinite(p[..., 0])
    cnt = ok.sum(axis=1)
    x, y = np.where(ok, p[..., 0], 0.0), np.where(ok, p[..., 1], 0.0)
    with np.errstate(invalid="ignore", divide="ignore"):
        xm, ym = x.sum(axis=1) / cnt, y.sum(axis=1) / cnt
        dx = np.where(ok, x - xm[:, None], 0.0)
        slope = (dx * (y - ym[:, None])).sum(axis=1) / (dx * dx).sum(axis=1)
    x_near = np.where(ok, x, np.inf).min(axis=1)
    x_far = np.where(ok, x, -np.inf).max(axis=1)
    good = (cnt >= 2) & (x_far - x_near >= 0.05)
    return [GroundLine(float(ym[k] - slope[k] * xm[k]), float(slope[k]), float(x_near[k]),
                       float(x_far[k])) if good[k] else None for k in range(r)]


def row_polylines(rows: list[RowFit], n: int) -> np.ndarray:
    """(R, n, 2): ``np.stack([r.polyline(n) for r in rows])``, the same values, in a few
    array operations for all the rows: a row's x at y is ``RowFit.x_at`` (a quadratic goes
    on as its tangent beyond its ends; polyline points lie between them)."""
    if not rows:
        return np.zeros((0, n, 2))
    top = np.array([r.y_top for r in rows])
    bottom = np.array([r.y_bottom for r in rows])
    ys = np.linspace(top, bottom, n, axis=1)
    coef = np.array([r.coef if len(r.coef) == 3 else (0.0, *r.coef) for r in rows], float)
    c2, c1, c0 = (coef[:, k:k + 1] for k in range(3))
    curved = np.array([len(r.coef) == 3 for r in rows])[:, None]
    yc = np.clip(ys, top[:, None], bottom[:, None])
    xs = np.where(curved, ((c2 * yc + c1) * yc + c0) + (2 * c2 * yc + c1) * (ys - yc),
                  c1 * ys + c0)
    return np.stack([xs, ys], axis=2)


def near_top_row(intr: CameraIntrinsics, mount: Pose, plane: tuple[float, float, float],
                 far_m: float) -> int:
    """The topmost image row (of the intrinsics' pixels) whose ground, at the image's left
    edge, centre or right edge, lies within ``far_m`` ahead of base_link (x); rows above it
    see only farther ground or sky. 0 (the whole image) when no row's ground is that near."""
    x = pixels_to_ground(_edge_pixels(intr), intr, mount, plane, max_range_m=math.inf)[:, 0]
    near = np.flatnonzero(x <= far_m)  # NaN (no ground) compares false
    return int((near % intr.height).min()) if len(near) else 0


@lru_cache(maxsize=16)
def _edge_pixels(intr: CameraIntrinsics) -> np.ndarray:
    """Every image row at the left edge, the centre and the right edge (u, v): the pixels
    :func:`near_top_row` projects, built once per intrinsics."""
    v = np.arange(intr.height, dtype=float)
    uv = np.column_stack([np.repeat([0.0, intr.cx, intr.width - 1.0], len(v)), np.tile(v, 3)])
    uv.setflags(write=False)
    return uv


def heading(line: GroundLine) -> float:
    """Angle from base_link x to the row, counter-clockwise (DESIGN: heading_error_rad)."""
    return math.atan(line.slope)
