"""Sensor-to-sensor time offset: the lag between two streams that see the same motion.

Clock sync (``clock_sync.py``) maps each device's clock onto the stack's, but it cannot see a
delay *inside* a device (a camera's exposure-to-timestamp latency, a GNSS receiver's heading
filter). Two sensors observing the same rotation can: the AHRS yaw rate, the GNSS heading's
rate of change, the wheel-odometry yaw rate and a camera's IMU all trace the same ψ̇(t).

Both signals are resampled onto one uniform grid, mean-removed, and the normalised cross-
correlation is evaluated at every lag in ±``max_lag_s``; the peak is refined with a parabola
through its neighbours, so the resolution is well below the grid step. The peak's height
says whether there was enough common motion (straight driving gives no answer, and says so).

Written with numpy (``np.interp``, dot products over overlaps) because scipy.signal.correlate
over the whole record would compute every lag when only ±0.5 s is wanted, and normalisation
over the overlapping part matters for records of a few tens of seconds.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True, slots=True)
class LagEstimate:
    lag_s: float  # positive: stream b lags stream a (b(t) ≈ a(t − lag))
    correlation: float  # peak normalised correlation, 0..1
    samples: int
    valid: bool
    reason: str = ""


def heading_rate(t_ns: np.ndarray, yaw_rad: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Yaw rate from headings: unwrap, difference, stamped at the interval midpoints."""
    t = np.asarray(t_ns, dtype=np.float64)
    y = np.unwrap(np.asarray(yaw_rad, dtype=np.float64))
    dt = np.diff(t) / 1e9
    ok = dt > 0
    rate = np.diff(y)[ok] / dt[ok]
    mid = ((t[1:] + t[:-1]) / 2)[ok]
    return mid, rate


def estimate_lag(t_a_ns: np.ndarray, a: np.ndarray, t_b_ns: np.ndarray, b: np.ndarray, *,
                 max_lag_s: float = 0.5, grid_s: float = 0.005, min_correlation: float = 0.5,
                 min_std: float = 1e-3) -> LagEstimate:
    """Lag of ``b`` behind ``a`` by normalised cross-correlation with sub-sample refinement."""
    ta, tb = np.asarray(t_a_ns, np.float64) / 1e9, np.asarray(t_b_ns, np.float64) / 1e9
    lo, hi = max(ta[0], tb[0]), min(ta[-1], tb[-1])
    if hi - lo < 4 * max_lag_s:
        return LagEstimate(math.nan, 0.0, 0, False, "records overlap too little")
    grid = np.arange(lo, hi, grid_s)
    ga = np.interp(grid, ta, np.asarray(a, np.float64))
    gb = np.interp(grid, tb, np.asarray(b, np.float64))
    ga -= ga.mean()
    gb -= gb.mean()
    if ga.std() < min_std or gb.std() < min_std:
        return LagEstimate(math.nan, 0.0, len(grid), False, "not enough motion")
    kmax = int(round(max_lag_s / grid_s))
    n = len(grid)
    corr = np.empty(2 * kmax + 1)
    for i, k in enumerate(range(-kmax, kmax + 1)):
        # b lags a by k samples: compare a[j] with b[j + k]
        x = ga[max(0, -k): n - max(0, k)]
        y = gb[max(0, k): n - max(0, -k)]
        xm, ym = x - x.mean(), y - y.mean()
        den = math.sqrt(float(xm @ xm) * float(ym @ ym))
        corr[i] = float(xm @ ym) / den if den > 0 else 0.0
    i = int(np.argmax(corr))
    frac = 0.0
    if 0 < i < len(corr) - 1:  # parabola through the peak and its neighbours
        c0, c1, c2 = corr[i - 1], corr[i], corr[i + 1]
        d = c0 - 2 * c1 + c2
        if d < 0:
            frac = 0.5 * (c0 - c2) / d
    lag = (i - kmax + frac) * grid_s
    peak = float(corr[i])
    if i in (0, len(corr) - 1):
        return LagEstimate(lag, peak, n, False, "peak at the edge of the lag range")
    if peak < min_correlation:
        return LagEstimate(lag, peak, n, False, "weak correlation")
    return LagEstimate(lag, peak, n, True)
