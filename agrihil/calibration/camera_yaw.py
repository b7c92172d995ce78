"""The camera's yaw in `calibrate camera-ground`: the direction of the crop rows (or beds) on
the ground plane, in the camera's own levelled frame, while the vehicle drives straight
along them.

A plane gives pitch and roll only; the rows give the missing axis. Driving straight along a
row, the row's direction *is* base_link's x axis, so the angle θ at which the rows run in the
camera's levelled frame is minus the camera's yaw (the camera's x axis projected on the
ground is at yaw ψ from base_link's x, R = Rz·Ry·Rx). Per depth image, the points standing
out of the ground plane (plants, beds) are projected on the plane and θ is the direction
along which their cross-row coordinate is sharpest: the sum of squares of its 1 cm histogram
peaks when every row collapses into a few bins (rows are straight lines, and unlike a
principal axis this does not lean towards the oblique edges of the field of view). The yaw
is the trimmed mean of −θ over the frames of a straight drive (GNSS speed above
``min_speed_mps``, its track within ``max_track_spread_deg``).

The drive is taken to be parallel to the row: an angle between them goes into the yaw,
which is why the procedure says to drive along a row (autosteer, or a row followed by eye).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from agrihil.calibration.verdict import Check, Refusal, robust_mean

YAW_TOLERANCE_DEG = 0.2  # the issue gives none for yaw; twice its 0.1° for pitch and roll


@dataclass(frozen=True)
class YawSettings:
    min_height_m: float = 0.05  # above the ground plane: a plant or a bed
    max_height_m: float = 1.5
    min_points: int = 150
    search_deg: float = 15.0  # |θ| searched (a camera more than this off is mis-mounted)
    min_contrast_ratio: float = 1.15  # best sharpness / median sharpness: a row, not clutter
    min_speed_mps: float = 0.3
    max_track_spread_deg: float = 2.0
    min_frames: int = 5


def _sharpness(u: np.ndarray, v: np.ndarray, theta: np.ndarray, bin_m: float = 0.01) -> np.ndarray:
    """Per candidate direction θ: the sum of squared counts of the 1 cm histogram of the
    coordinate across θ."""
    out = np.empty(len(theta))
    for i, t in enumerate(theta):
        w = -math.sin(t) * u + math.cos(t) * v
        h = np.bincount(((w - w.min()) / bin_m).astype(np.int64))
        out[i] = float(h.astype(np.float64) @ h)
    return out


def row_angle(u: np.ndarray, v: np.ndarray, s: YawSettings) -> float | None:
    """The rows' direction (rad) in the plane coordinates (u forward, v left) of the points
    standing out of the ground, or None when they show no row."""
    if len(u) < s.min_points:
        return None
    coarse = np.radians(np.arange(-s.search_deg, s.search_deg + 1e-9, 0.25))
    sc = _sharpness(u, v, coarse)
    if sc.max() < s.min_contrast_ratio * float(np.median(sc)):
        return None
    fine = coarse[int(np.argmax(sc))] + np.radians(np.arange(-0.5, 0.5 + 1e-9, 0.01))
    smooth = np.convolve(_sharpness(u, v, fine), np.ones(9) / 9, mode="same")  # bin aliasing
    return float(fine[4:-4][int(np.argmax(smooth[4:-4]))])


def plane_coordinates(p: np.ndarray, n: np.ndarray, d: float, s: YawSettings
                      ) -> tuple[np.ndarray, np.ndarray]:
    """(u, v) on the ground plane (u: the camera's x axis projected on it, v: left) of the
    body-frame points ``p`` between ``min_height_m`` and ``max_height_m`` above the plane
    n·p + d = 0 (n up)."""
    h = p @ n + d
    q = p[(h > s.min_height_m) & (h < s.max_height_m)]
    e1 = np.array([1.0, 0.0, 0.0]) - n[0] * n
    e1 /= np.linalg.norm(e1)
    e2 = np.cross(n, e1)
    return q @ e1, q @ e2


def straight_drive(speed: np.ndarray, track: np.ndarray, s: YawSettings) -> np.ndarray:
    """Which frames were taken driving at speed on one straight track (the longest run of
    moving frames, its track within ``max_track_spread_deg`` of its median)."""
    moving = np.isfinite(speed) & (speed > s.min_speed_mps) & np.isfinite(track)
    if not moving.any():
        return moving
    tr = np.unwrap(np.where(moving, track, 0.0))
    med = float(np.median(tr[moving]))
    return moving & (np.abs(tr - med) <= math.radians(s.max_track_spread_deg / 2))


def yaw(angles: list[float | None], speed: np.ndarray | None, track: np.ndarray | None,
        device: str, s: YawSettings = YawSettings()) -> tuple[float, list[Check], dict[str, float]]:
    """The camera yaw (deg) from the per-frame row angles, its checks and residuals."""
    if speed is None or track is None:
        raise Refusal(f"{device}: no GNSS speed and track in the recording to tell a straight "
                      "drive; drive straight along a row with the GNSS running (or --no-yaw)")
    have = np.array([a is not None for a in angles])
    if have.sum() < s.min_frames:
        raise Refusal(f"{device}: no crop row in view ({int(have.sum())} of {len(angles)} depth "
                      "images show one); drive along a row of plants or a bed (or --no-yaw)")
    straight = straight_drive(speed, track, s)
    use = have & straight
    if use.sum() < s.min_frames:
        raise Refusal(f"{device}: no straight drive along a row ({int(use.sum())} depth images "
                      f"taken moving above {s.min_speed_mps:g} m/s on one straight track with a row "
                      "in view); drive 10 m straight along a row (or --no-yaw)")
    ys = -np.degrees([a for a, u in zip(angles, use) if u and a is not None])
    half = len(ys) // 2
    est = robust_mean(ys)
    checks = [Check("halves_yaw_deg", abs(robust_mean(ys[:half]) - robust_mean(ys[half:])),
                    YAW_TOLERANCE_DEG)]
    return est, checks, {"yaw_sigma_deg": float(np.std(ys)), "yaw_frames_count": float(len(ys))}
