"""`calibrate time-offsets`: how late each sensor's data is against the AHRS, from a drive
with turns, by fusion's own estimator (:func:`agrihil.fusion.time_offset.estimate_lag`,
normalised cross-correlation of yaw rates with sub-sample refinement).

The AHRS gyro's yaw rate (through its mount, so the rate is base_link's) is the reference:
its own latency is what clock sync cannot see either, so offsets are relative to it. The
dual-antenna GNSS heading is differentiated into a yaw rate (``heading_rate``), from the
stretch where the receiver reports its best heading σ (RTK fixed) only — or, from a receiver
that sends no σ (NMEA HDT), where its fix is RTK fixed: an RTK-float heading is ten times
noisier, so the few seconds of float before the fix would otherwise set the lag's error
(1.9 ms of it over a 38 s weave, against 0.6 ms from the fixed stretch). The lag is
estimated on each half of the recording too; their difference is the repeatability check.
"""

from __future__ import annotations

import numpy as np

from agrihil.calibration.verdict import Check, Refusal, Result
from agrihil.fusion.time_offset import estimate_lag, heading_rate
from agrihil.messages import FixQuality

TOLERANCE_MS = 5.0
GRID_S = 0.002  # fusion's online default is 5 ms; a calibration can afford a finer grid


def _lag(ta: np.ndarray, a: np.ndarray, tb: np.ndarray, b: np.ndarray, device: str
         ) -> tuple[float, float]:
    est = estimate_lag(ta, a, tb, b, grid_s=GRID_S)
    if not est.valid:
        hint = "; drive a weaving or curved path" if est.reason in ("not enough motion",
                                                                    "weak correlation") else ""
        raise Refusal(f"{device}: no lag found against the AHRS ({est.reason}){hint}")
    return est.lag_s * 1000.0, est.correlation


def best_headings(t: np.ndarray, yaw: np.ndarray, sigma: np.ndarray | None,
                  quality: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """The headings of the receiver's best fix (RTK fixed reports a tenth of float's σ),
    from the first to the last of them: a float stretch's noise would swamp the rate.
    Without a σ, ``quality`` (the fix quality at each heading's stamp) picks RTK fixed."""
    if sigma is not None and np.isfinite(sigma).any():
        good = np.isfinite(sigma) & (sigma <= 2.0 * np.nanmin(sigma))
    elif quality is not None and (np.asarray(quality) == FixQuality.RTK_FIXED).any():
        good = np.asarray(quality) == FixQuality.RTK_FIXED
    else:
        return t, yaw
    idx = np.flatnonzero(good)
    keep = np.zeros(len(t), bool)
    keep[idx[0]:idx[-1] + 1] = good[idx[0]:idx[-1] + 1]
    return t[keep], yaw[keep]


def calibrate(t_imu: np.ndarray, yaw_rate: np.ndarray, t_heading: np.ndarray,
              heading: np.ndarray, device: str, heading_sigma: np.ndarray | None = None,
              reference: str = "ahrs", heading_quality: np.ndarray | None = None) -> Result:
    """The lag of ``device``'s heading behind the AHRS's (``reference``) yaw rate
    (``heading_sigma``: the receiver's own σ per heading, ``heading_quality``: its fix
    quality there, to keep its best stretch)."""
    if len(t_imu) < 100:
        raise Refusal(f"{reference}: the recording has {len(t_imu)} IMU samples of "
                      f"/{reference}/imu (100 needed); record the AHRS too")
    t_heading, heading = best_headings(np.asarray(t_heading), np.asarray(heading), heading_sigma,
                                       heading_quality)
    if len(t_heading) < 20:
        raise Refusal(f"{device}: the recording has no dual-antenna headings of /{device}/heading")
    inside = (t_imu >= t_heading[0]) & (t_imu <= t_heading[-1])
    t_imu, yaw_rate = t_imu[inside], yaw_rate[inside]
    tb, b = heading_rate(t_heading, heading)
    lag, corr = _lag(t_imu, yaw_rate, tb, b, device)
    mid = (t_imu[0] + t_imu[-1]) // 2
    halves = []
    for sel_a, sel_b in ((t_imu < mid, tb < mid), (t_imu >= mid, tb >= mid)):
        halves.append(_lag(t_imu[sel_a], yaw_rate[sel_a], tb[sel_b], b[sel_b], device)[0])
    res = Result("time-offsets", device, {"lag_ms": lag, "correlation_ratio": corr},
                 time_offset_ms=round(lag, 3))
    res.checks = [Check("halves_lag_ms", abs(halves[0] - halves[1]), TOLERANCE_MS),
                  Check("uncorrelated_ratio", 1.0 - corr, 0.2)]
    res.residuals = {"first_half_lag_ms": halves[0], "second_half_lag_ms": halves[1]}
    res.plot = {"t_s": (tb - tb[0]) / 1e9, "heading_rate_rad_s": b}
    return res
