"""Paths parameterised by arc length, and speed profiles along them.

A path is a dense polyline in the field frame; :meth:`Polyline.at` gives position and heading
at any arc length (vectorised), so every sensor step can ask for its own pose.
"""

from __future__ import annotations

import math

import numpy as np


class Polyline:
    def __init__(self, xy: np.ndarray) -> None:
        xy = np.asarray(xy, float)
        seg = np.diff(xy, axis=0)
        ds = np.hypot(seg[:, 0], seg[:, 1])
        keep = np.concatenate([[True], ds > 1e-9])
        self.xy = xy[keep]
        seg = np.diff(self.xy, axis=0)
        self.s = np.concatenate([[0.0], np.cumsum(np.hypot(seg[:, 0], seg[:, 1]))])
        self.length = float(self.s[-1])
        yaw = np.arctan2(seg[:, 1], seg[:, 0])
        # heading at vertices: unwrapped mean of neighbouring segments, so it is continuous
        yaw = np.unwrap(yaw)
        self._yaw_v = np.concatenate([[yaw[0]], 0.5 * (yaw[:-1] + yaw[1:]), [yaw[-1]]])

    def at(self, s: np.ndarray | float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(x, y, yaw) at arc length s (clamped to the path)."""
        s = np.clip(np.asarray(s, float), 0.0, self.length)
        x = np.interp(s, self.s, self.xy[:, 0])
        y = np.interp(s, self.s, self.xy[:, 1])
        yaw = np.interp(s, self.s, self._yaw_v)
        return x, y, yaw

    def offset(self, lateral: np.ndarray | float) -> Polyline:
        """The same path moved sideways (left positive) by ``lateral`` at each vertex."""
        n = len(self.xy)
        lat = np.broadcast_to(np.asarray(lateral, float), (n,))
        yaw = self._yaw_v
        return Polyline(self.xy + lat[:, None] * np.stack([-np.sin(yaw), np.cos(yaw)], 1))


def sine_path(x0: float, length: float, lateral: float, amplitude: float, wavelength: float,
              angle_rad: float = 0.0, step: float = 0.05) -> Polyline:
    """Along +x from x0: y = lateral + tan(angle)·d + amplitude·sin(2π d / wavelength)."""
    d = np.arange(0.0, length + step, step)
    y = lateral + math.tan(angle_rad) * d + amplitude * np.sin(2 * math.pi * d / wavelength)
    return Polyline(np.stack([x0 + d, y], 1))


def distance_travelled(t_s: np.ndarray | float, start_s: float, speed: float, accel: float
                       ) -> np.ndarray:
    """Arc length after accelerating at ``accel`` from rest at ``start_s`` up to ``speed``."""
    t = np.maximum(np.asarray(t_s, float) - start_s, 0.0)
    if speed <= 0:
        return np.zeros_like(t)
    t_acc = speed / accel
    return np.where(t < t_acc, 0.5 * accel * t**2, 0.5 * accel * t_acc**2 + speed * (t - t_acc))
