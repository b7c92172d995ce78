"""Analytic ground truth for fusion tests: a vehicle rolling over uneven ground.

The vehicle drives at ``speed`` along a gentle S-curve; roll and pitch oscillate as on a
rutted paddy bottom. Everything is a closed-form function of time, so tests can ask for the
true pose at any instant (e.g. at each LiDAR step's own time).
"""

from __future__ import annotations

import math

import numpy as np

from agrihil.messages import Pose


class Truth:
    def __init__(self, speed: float = 1.0, roll_amp_deg: float = 5.0, roll_period_s: float = 1.6,
                 pitch_amp_deg: float = 2.0, pitch_period_s: float = 2.3,
                 yaw0: float = 0.3, yaw_amp: float = 0.25, yaw_period_s: float = 30.0) -> None:
        self.v = speed
        self.ra, self.rw = math.radians(roll_amp_deg), 2 * math.pi / roll_period_s
        self.pa, self.pw = math.radians(pitch_amp_deg), 2 * math.pi / pitch_period_s
        self.y0, self.ya, self.yw = yaw0, yaw_amp, 2 * math.pi / yaw_period_s
        # position by integrating the heading on a fine grid (closed form is messy)
        self._t = np.linspace(0, 400, 400_001)
        yaw = self.yaw(self._t)
        dt = self._t[1] - self._t[0]
        self._x = np.concatenate([[0], np.cumsum(speed * np.cos(yaw[:-1]) * dt)]) + 10.0
        self._y = np.concatenate([[0], np.cumsum(speed * np.sin(yaw[:-1]) * dt)]) + 5.0

    def yaw(self, t):
        return self.y0 + self.ya * np.sin(self.yw * np.asarray(t))

    def yaw_rate(self, t):
        return self.ya * self.yw * np.cos(self.yw * np.asarray(t))

    def roll(self, t):
        return self.ra * np.sin(self.rw * np.asarray(t))

    def roll_rate(self, t):
        return self.ra * self.rw * np.cos(self.rw * np.asarray(t))

    def pitch(self, t):
        return self.pa * np.sin(self.pw * np.asarray(t) + 0.7)

    def pitch_rate(self, t):
        return self.pa * self.pw * np.cos(self.pw * np.asarray(t) + 0.7)

    def xy(self, t):
        t = np.asarray(t)
        return np.interp(t, self._t, self._x), np.interp(t, self._t, self._y)

    def z(self, t):
        return 0.02 * np.sin(0.5 * np.asarray(t))

    def pose(self, t: float) -> Pose:
        x, y = self.xy(t)
        return Pose(float(x), float(y), float(self.z(t)), float(self.roll(t)),
                    float(self.pitch(t)), float(self.yaw(t)))

    def body_rates(self, t: float) -> np.ndarray:
        """Body angular velocity (REP-103 ZYX Euler rates → body frame)."""
        r, p = float(self.roll(t)), float(self.pitch(t))
        dr, dp, dy = float(self.roll_rate(t)), float(self.pitch_rate(t)), float(self.yaw_rate(t))
        return np.array([
            dr - dy * math.sin(p),
            dp * math.cos(r) + dy * math.sin(r) * math.cos(p),
            -dp * math.sin(r) + dy * math.cos(r) * math.cos(p),
        ])
