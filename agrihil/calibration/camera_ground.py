"""`calibrate camera-ground`: a depth camera's pitch, roll and height above flat ground, from
its depth images while the vehicle stands (or drives) on that ground.

Per frame, the valid depth pixels up to ``max_depth_m`` are back-projected
(:func:`agrihil.fusion.depth_cloud.backproject`) and turned into the camera's REP-103 body
frame; fusion's seeded :func:`agrihil.fusion.ground_plane.ransac_plane` finds the ground
(plants and the horizon are its outliers; of
the two largest planes the lower one, so raised beds or boxes in view are not taken for it) and a total-least-squares fit on its inliers
refines it. The plane's upward unit normal in the body frame is the bottom row of
R = Rz·Ry·Rx, (−sin p, cos p·sin r, cos p·cos r), and its distance from the body origin is
the mount's height: pitch, roll and height follow directly. Yaw is not observable from a
plane; the rows seen while driving straight along them give it (:mod:`camera_yaw`).

Fusion's online ground-plane filter (``GroundPlaneEstimator``) tracks small corrections from
a prior inside a narrow gate; a calibration must also find a mount that is several degrees
off, so here every frame is fitted from scratch and the frames are averaged.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from agrihil.calibration import camera_yaw
from agrihil.calibration.verdict import Refusal, Result, height_pitch_roll
from agrihil.config import Mount
from agrihil.fusion.depth_cloud import backproject
from agrihil.fusion.ground_plane import ransac_plane
from agrihil.messages import R_BODY_OPTICAL, CameraIntrinsics


@dataclass(frozen=True)
class Settings:
    max_depth_m: float = 4.0
    inlier_m: float = 0.03
    iterations: int = 150
    min_ground_ratio: float = 0.2  # of the valid pixels
    min_points: int = 400
    max_points: int = 6000
    max_plane_rms_mm: float = 15.0
    seed: int = 0


@dataclass(frozen=True)
class FramePlane:
    height_m: float
    pitch_deg: float
    roll_deg: float
    rms_mm: float
    inlier_ratio: float
    row_rad: float | None = None  # the rows' direction on the plane (camera_yaw.row_angle)


def _lowest_plane(p: np.ndarray, s: Settings, rng: np.random.Generator) -> np.ndarray | None:
    """Inliers of the ground: of the two largest planes, the one farther below the camera
    (beds, boxes and a crop canopy can outnumber the ground in view, never lie under it)."""
    need = max(s.min_points, s.min_ground_ratio * len(p))
    model, inl = ransac_plane(p, s.inlier_m, s.iterations, rng)
    if len(inl) < s.min_points:
        return None
    rest = np.setdiff1d(np.arange(len(p)), inl)
    best = (abs(model[3]), inl)
    if len(rest) >= need:
        m2, inl2 = ransac_plane(p[rest], s.inlier_m, s.iterations, rng)
        parallel = abs(float(m2[:3] @ model[:3])) > math.cos(math.radians(10))
        if len(inl2) >= need and parallel and abs(m2[3]) > best[0]:
            best = (abs(m2[3]), rest[inl2])
    return best[1] if len(best[1]) >= need else None


def fit_frame(depth: np.ndarray, intr: CameraIntrinsics, s: Settings,
              rng: np.random.Generator, rows: camera_yaw.YawSettings | None = None
              ) -> FramePlane | None:
    """The mount one depth image implies, or None when no plane holds enough of it; with
    ``rows``, also the direction of the rows standing out of the plane."""
    pts, _ = backproject(depth, intr, min_depth_m=0.2, max_depth_m=s.max_depth_m)
    if len(pts) < s.min_points:
        return None
    p = pts.astype(np.float64) @ R_BODY_OPTICAL.T  # optical → camera body (x fwd, z up)
    if len(p) > s.max_points:
        p = p[rng.choice(len(p), s.max_points, replace=False)]
    inl = _lowest_plane(p, s, rng)
    if inl is None:
        return None
    g = p[inl]
    centre = g.mean(0)
    _, _, vt = np.linalg.svd(g - centre, full_matrices=False)
    n = vt[2]
    d = -float(n @ centre)  # n·p + d = 0 on the plane; d is the body origin's side
    if d < 0:
        n, d = -n, -d
    rms = float(np.sqrt(np.mean((g @ n + d) ** 2)))
    pitch = math.asin(max(-1.0, min(1.0, -n[0])))
    roll = math.atan2(n[1], n[2])
    row = None if rows is None else camera_yaw.row_angle(*camera_yaw.plane_coordinates(p, n, d, rows), rows)
    return FramePlane(d, math.degrees(pitch), math.degrees(roll), rms * 1000, len(inl) / len(p), row)


def calibrate(frames: list[tuple[np.ndarray, CameraIntrinsics]], device: str, configured: Mount,
              settings: Settings = Settings(), *, yaw: bool = False,
              motion: tuple[np.ndarray, np.ndarray] | None = None,
              yaw_settings: camera_yaw.YawSettings = camera_yaw.YawSettings()) -> Result:
    """Pitch, roll and height; with ``yaw``, also the yaw from the rows, which needs
    ``motion``: the GNSS (speed m/s, track rad) at each frame (None: the recording has none)."""
    if not frames:
        raise Refusal(f"{device}: the recording has no depth images of /{device}/rgbd")
    rng = np.random.default_rng(settings.seed)
    fits = [fit_frame(d, k, settings, rng, yaw_settings if yaw else None) for d, k in frames]
    good = [f for f in fits if f is not None and f.rms_mm <= 2 * settings.max_plane_rms_mm]
    if len(good) < max(3, len(frames) // 4):
        raise Refusal(f"{device}: no flat ground in view ({len(good)} of {len(frames)} depth images "
                      f"show a plane within {settings.max_depth_m:g} m); point the camera at "
                      "flat, bare ground")
    res = height_pitch_roll(
        "camera-ground", device, configured, np.array([f.height_m for f in good]),
        np.array([f.pitch_deg for f in good]), np.array([f.roll_deg for f in good]),
        np.array([f.rms_mm for f in good]), "plane_rms", settings.max_plane_rms_mm,
        "frames_count")
    res.residuals["ground_median_ratio"] = float(np.median([f.inlier_ratio for f in good]))
    if yaw:
        speed, track = motion if motion is not None else (None, None)
        est, checks, resid = camera_yaw.yaw([f.row_rad if f is not None else None for f in fits],
                                            speed, track, device, yaw_settings)
        res.estimates.update({"yaw_deg": est, "yaw_change_deg": est - configured.yaw_deg})
        res.mount = res.mount.model_copy(update={"yaw_deg": round(est, 4)})
        res.checks += checks
        res.residuals.update(resid)
    return res
