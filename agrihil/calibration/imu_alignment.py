"""`calibrate imu-alignment`: the AHRS's mounting rotation to base_link from a level
standstill followed by a straight drive-off.

Standing level (and driving straight at constant speed), the accelerometer measures gravity
alone: its mean direction is base_link's up (+z) seen from the sensor. Driving off straight
ahead adds a specific force along base_link's +x: the principal direction of the
accelerometer's horizontal part (gravity removed, so a constant bias cancels) is the forward
axis, up to its sign — taken so that the speed it integrates to is positive (the vehicle
drove forwards). Up and forward give the whole rotation R (base ← sensor), roll, pitch and
yaw of the mount.

What limits the roll and pitch is the accelerometer's own bias: fixed in the sensor's
frame, it tilts the measured "up" by bias / g (0.01 m/s² ≈ 0.06°) and no manoeuvre on level
ground separates it from the mount — turning the vehicle round about the vertical leaves
gravity where it was in the sensor's frame. (A second standstill facing the other way
cancels a sloped yard, not the bias.) The fit therefore finds the mount the AHRS's biased
"level" needs, which is what levelling with it wants, until the next power-on's bias.

Everything is numpy over the recorded samples; no library fits a frame from two observed
directions in fewer lines than the Gram–Schmidt step below.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from agrihil.calibration.verdict import Check, Refusal, Result
from agrihil.calibration_file import MountValues
from agrihil.config import Mount

TOLERANCE_DEG = 0.2
G = 9.80665


@dataclass(frozen=True)
class Settings:
    still_gyro_rad_s: float = 0.02
    still_window_s: float = 0.5
    still_accel_std_mps2: float = 0.05
    min_still_s: float = 1.0
    drive_accel_mps2: float = 0.2  # horizontal specific force that counts as driving off
    min_drive_s: float = 0.5


def rpy_of(R: np.ndarray) -> tuple[float, float, float]:
    """roll, pitch, yaw (rad) of R = Rz·Ry·Rx."""
    from scipy.spatial.transform import Rotation

    yaw, pitch, roll = Rotation.from_matrix(R).as_euler("ZYX")
    return float(roll), float(pitch), float(yaw)


def _rolling_std(x: np.ndarray, n: int) -> np.ndarray:
    """Standard deviation over a centred window of ``n`` samples (edges: the nearest full one)."""
    from numpy.lib.stride_tricks import sliding_window_view

    sd = sliding_window_view(x, min(n, len(x))).std(axis=1)
    lead = (len(x) - len(sd)) // 2
    return np.pad(sd, (lead, len(x) - len(sd) - lead), mode="edge")


def still_mask(t_s: np.ndarray, acc: np.ndarray, gyro: np.ndarray, s: Settings) -> np.ndarray:
    dt = float(np.median(np.diff(t_s))) if len(t_s) > 1 else 0.01
    n = max(3, int(round(s.still_window_s / dt)))
    norm = np.linalg.norm(acc, axis=1)
    quiet = (_rolling_std(norm, n) < s.still_accel_std_mps2) & (np.abs(norm - G) < 0.5)
    quiet &= np.linalg.norm(gyro, axis=1) < s.still_gyro_rad_s
    # the standstill is the first quiet stretch: a steady acceleration is quiet too
    idx = np.flatnonzero(quiet)
    out = np.zeros(len(quiet), bool)
    if len(idx):
        gaps = np.flatnonzero(np.diff(idx) > n // 4)
        end = idx[gaps[0]] if len(gaps) else idx[-1]
        out[idx[0]:end + 1] = quiet[idx[0]:end + 1]
        out[max(idx[0], end + 1 - n // 2):end + 1] = False  # the last half-window feels the drive-off
    return out


def calibrate(t_ns: np.ndarray, acc: np.ndarray, gyro: np.ndarray, device: str,
              configured: Mount, settings: Settings = Settings()) -> Result:
    if len(t_ns) < 10:
        raise Refusal(f"{device}: the recording has no IMU samples of /{device}/imu")
    t = (np.asarray(t_ns, np.int64) - int(t_ns[0])) / 1e9
    acc, gyro = np.asarray(acc, float), np.asarray(gyro, float)
    dt = float(np.median(np.diff(t)))
    still = still_mask(t, acc, gyro, settings)
    if still.sum() * dt < settings.min_still_s:
        raise Refusal(f"{device}: no level standstill ({still.sum() * dt:.1f} s still, "
                      f"{settings.min_still_s:g} s needed); stand still on level ground first")
    first_still = int(np.flatnonzero(still)[-1])
    up = acc[still].mean(0)
    up /= np.linalg.norm(up)
    horiz = acc - np.outer(acc @ up, up)
    after = np.arange(len(t)) > first_still  # after the standstill
    moving = after & (np.linalg.norm(horiz, axis=1) > settings.drive_accel_mps2) & \
        (np.linalg.norm(gyro, axis=1) < 5 * settings.still_gyro_rad_s)
    if moving.sum() * dt < settings.min_drive_s:
        raise Refusal(f"{device}: standing still throughout ({moving.sum() * dt:.1f} s of "
                      "acceleration found); the forward axis needs a straight drive-off")
    h = horiz[moving]
    w, v = np.linalg.eigh(h.T @ h)
    fwd = v[:, 2] - (v[:, 2] @ up) * up
    fwd /= np.linalg.norm(fwd)
    speed = np.cumsum(np.where(after, horiz @ fwd, 0.0)) * dt
    if speed.mean() < 0:  # it drove forwards: the integrated speed is positive
        fwd = -fwd
    left = np.cross(up, fwd)
    R = np.vstack([fwd, left, up])  # rows: base axes in the sensor frame → R base←sensor
    roll, pitch, yaw = (math.degrees(a) for a in rpy_of(R))
    # how far the drive-off strays from one axis (a turn, a slope) and from gravity
    lateral = np.abs(h @ left).mean()
    along = np.abs(h @ fwd).mean()
    res = Result("imu-alignment", device, {
        "roll_deg": roll, "pitch_deg": pitch, "yaw_deg": yaw,
        "roll_change_deg": roll - configured.roll_deg, "pitch_change_deg": pitch - configured.pitch_deg,
        "yaw_change_deg": yaw - configured.yaw_deg,
        "still_s": float(still.sum() * dt), "drive_off_s": float(moving.sum() * dt)},
        mount=MountValues(roll_deg=round(roll, 4), pitch_deg=round(pitch, 4), yaw_deg=round(yaw, 4)))
    g_err = abs(float(np.linalg.norm(acc[still].mean(0))) - G)
    yaw_sigma = math.degrees(float(np.std(h @ left)) / max(along, 1e-9) / math.sqrt(len(h)))
    tilt_sigma = math.degrees(float(np.std(acc[still] @ fwd)) / G / math.sqrt(still.sum()))
    res.residuals = {"lateral_ratio": float(lateral / max(along, 1e-9)),
                     "forward_accel_mps2": float(along)}
    res.checks = [Check("yaw_sigma_deg", yaw_sigma, TOLERANCE_DEG / 2),
                  Check("tilt_sigma_deg", tilt_sigma, TOLERANCE_DEG / 2),
                  Check("gravity_error_mps2", g_err, 0.1)]
    res.plot = {"t_s": t, "still": still, "moving": moving, "forward_mps2": horiz @ fwd,
                "lateral_mps2": horiz @ left}
    return res
