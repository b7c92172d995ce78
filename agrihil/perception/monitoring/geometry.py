"""Camera geometry of seed 002 §4.2–4.3: area from registered depth (eq. 5), the depth share q
of a mask (eq. 9), back-projection to the world, and reprojection of a mask from one frame into
another with the vehicle's motion (eqs. 7–8).

Axes: pixels (u right, v down) and the camera's optical frame (x right, y down, z forward, as
``RgbdFrame`` carries depth); the seed's E (camera extrinsics to the odometry frame) is
``camera_optical_to_base(mount)`` and its W_ij (wheel odometry from frame i to j) is
``T_world←base_j⁻¹ · T_world←base_i`` from any pose source (fusion's pose or odometry).
"""

from __future__ import annotations

import numpy as np

from agrihil.messages import CameraIntrinsics


def area_m2(depth: np.ndarray, fx: float, fy: float) -> float:
    """Seed 002 eq. 5: A = Σ dᵢ² / (fx·fy) over a mask's valid depth pixels (metres)."""
    d = depth[np.isfinite(depth)]
    return float(np.sum(d.astype(np.float64) ** 2) / (fx * fy))


def depth_share_pct(depth: np.ndarray, lo_m: float, hi_m: float) -> float:
    """Seed 002 eq. 9: q = 100/P · Σ g(dᵢ), g = 1 inside [τ_l, τ_h]; P counts every mask pixel
    (a pixel with no depth is not inside the band)."""
    if depth.size == 0:
        return 0.0
    inside = (depth >= lo_m) & (depth <= hi_m)
    return float(100.0 * np.count_nonzero(inside) / depth.size)


def back_project(u: np.ndarray, v: np.ndarray, d: np.ndarray, k: CameraIntrinsics) -> np.ndarray:
    """π⁻¹: pixels with depth (z along the optical axis) → (N, 3) points in the optical frame."""
    x = (u - k.cx) / k.fx * d
    y = (v - k.cy) / k.fy * d
    return np.stack([x, y, d], axis=1)


def project(p: np.ndarray, k: CameraIntrinsics) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """π: (N, 3) optical-frame points → (u, v, in_front)."""
    z = p[:, 2]
    ok = z > 1e-6
    zs = np.where(ok, z, 1.0)
    return k.fx * p[:, 0] / zs + k.cx, k.fy * p[:, 1] / zs + k.cy, ok


def camera_motion(world_base_i: np.ndarray, world_base_j: np.ndarray,
                  base_cam: np.ndarray) -> np.ndarray:
    """Seed 002 eq. 7: H_ij = E⁻¹ W_ij E — points in camera i's optical frame into camera j's.

    ``world_base_*``: 4×4 poses of base_link in the world at frames i and j; ``base_cam``: E,
    the 4×4 optical frame → base_link transform."""
    w_ij = np.linalg.inv(world_base_j) @ world_base_i  # base_i → base_j
    return np.linalg.inv(base_cam) @ w_ij @ base_cam


def reproject_pixels(u: np.ndarray, v: np.ndarray, d: np.ndarray, k: CameraIntrinsics,
                     h_ij: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Seed 002 eq. 8: m_j = π(H_ij π⁻¹(m_i, d)) for every mask pixel; returns (u, v, valid)."""
    p = back_project(u, v, d, k)
    q = p @ h_ij[:3, :3].T + h_ij[:3, 3]
    uj, vj, ok = project(q, k)
    return uj, vj, ok & np.isfinite(uj) & np.isfinite(vj)
