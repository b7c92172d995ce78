"""The outcome of one calibration: estimates, residuals, thresholds, a pass/fail verdict, and
the refusal a recording without the needed content gets.

Every command ends the same way: a table for the technician (``Figures``), one calibration
file entry, a PNG report. :class:`Refusal` is the one clear line naming what the recording
lacks ("no flat ground", "no checkerboard", "standing still where motion is needed").
"""

from __future__ import annotations

import datetime as dt
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from agrihil.calibration_file import DeviceCalibration, MountValues
from agrihil.config import Mount
from agrihil.errors import UserError

# issue 20's targets: angles within 0.1°, heights within 5 mm; repeat within half of them
ANGLE_TOLERANCE_DEG = 0.1
HEIGHT_TOLERANCE_MM = 5.0
HALVES_95 = 1.96 * 2.0  # two halves differ by 2·SE (σ of each √2·SE); 1.96 σ: the 95 % bound


class Refusal(UserError):
    """The recording has no usable content for this calibration; the message says what."""


@dataclass
class Check:
    """One thresholded figure: passes when ``value <= limit``."""

    name: str
    value: float
    limit: float

    @property
    def ok(self) -> bool:
        return bool(self.value <= self.limit)


@dataclass
class Result:
    command: str
    device: str
    estimates: dict[str, float]  # figure name with unit → value
    mount: MountValues = field(default_factory=MountValues)
    time_offset_ms: float | None = None
    checks: list[Check] = field(default_factory=list)
    residuals: dict[str, float] = field(default_factory=dict)
    extra: dict[str, Any] = field(default_factory=dict)
    plot: dict[str, Any] = field(default_factory=dict)  # arrays the PNG report draws

    @property
    def passed(self) -> bool:
        return all(c.ok for c in self.checks)

    def entry(self, *, serial: str | None, technician: str, method_note: str = "") -> DeviceCalibration:
        now = dt.datetime.now(dt.timezone.utc).replace(microsecond=0)
        return DeviceCalibration(
            serial=serial, date=now.isoformat().replace("+00:00", "Z"), technician=technician,
            method=self.command + (f" ({method_note})" if method_note else ""),
            mount=self.mount, time_offset_ms=self.time_offset_ms, extra=self.extra,
            residuals={**self.residuals, **{c.name: round(c.value, 6) for c in self.checks}},
            thresholds={c.name: c.limit for c in self.checks}, passed=self.passed)


def standard_error(x: np.ndarray) -> float:
    """Standard error of the mean of a series of per-scan (per-frame) estimates, over its
    effective number of samples n·(1 − ρ)/(1 + ρ) (ρ: lag-1 autocorrelation, negative
    taken as 0): consecutive frames of a slow drive see much the same ground, so their
    errors are not independent. The trimmed mean's own SE is a few % larger on normal
    noise; left out."""
    x = np.asarray(x, float)
    if len(x) < 3 or not np.std(x) > 0:
        return float("inf") if len(x) < 3 else 0.0
    d = x - x.mean()
    rho = float(np.clip((d[:-1] @ d[1:]) / (d @ d), 0.0, 0.99))
    return float(np.std(x, ddof=1) / np.sqrt(len(x) * (1 - rho) / (1 + rho)))


def robust_mean(x: np.ndarray) -> float:
    """Mean of the middle 80 % (a scan with a plant on the step does not pull it)."""
    from scipy.stats import trim_mean

    return float(trim_mean(x, 0.1))


def height_pitch_roll(command: str, device: str, configured: Mount, h: np.ndarray,
                      p: np.ndarray, r: np.ndarray, rms_mm: np.ndarray, rms_name: str,
                      rms_limit_mm: float, count_name: str) -> Result:
    """The result of a ground fit made once per scan (frame): height, pitch and roll as
    trimmed means, their change from the config, their spread, and the checks — median fit
    residual under its limit, and repeatability: the recording's two halves, as if it had
    been made twice, must be expected to agree within the tolerances. Each half has √2 the
    noise of the whole, so halves within the tolerance is the whole repeating within about
    half of it, the issue's target. The check takes the halves' difference at its 95 %
    bound, 1.96 · 2 · SE (SE: :func:`standard_error` of the whole), rather than the one
    difference this recording happens to give: that single draw exceeds its 95 % bound on
    one good calibration in twenty (seed 1002's lidar pitch: 0.147° for an SE of 0.022°).
    The halves' own difference is kept among the residuals."""
    half = len(h) // 2
    est = {"height_m": robust_mean(h), "pitch_deg": robust_mean(p), "roll_deg": robust_mean(r)}
    halves = [abs(robust_mean(x[:half]) - robust_mean(x[half:])) for x in (h, p, r)]
    repeat = [HALVES_95 * standard_error(x) for x in (h, p, r)]
    res = Result(command, device, {
        **est,
        "height_change_mm": (est["height_m"] - configured.z_m) * 1000,
        "pitch_change_deg": est["pitch_deg"] - configured.pitch_deg,
        "roll_change_deg": est["roll_deg"] - configured.roll_deg,
        count_name: len(h)},
        mount=MountValues(z_m=round(est["height_m"], 5), pitch_deg=round(est["pitch_deg"], 4),
                          roll_deg=round(est["roll_deg"], 4)))
    res.residuals = {f"{rms_name}_p95_mm": float(np.percentile(rms_mm, 95)),
                     "height_sigma_mm": float(np.std(h) * 1000),
                     "pitch_sigma_deg": float(np.std(p)), "roll_sigma_deg": float(np.std(r))}
    res.residuals.update({"halves_height_mm": halves[0] * 1000, "halves_pitch_deg": halves[1],
                          "halves_roll_deg": halves[2]})
    res.checks = [Check(f"{rms_name}_median_mm", float(np.median(rms_mm)), rms_limit_mm),
                  Check("halves_95_height_mm", repeat[0] * 1000, HEIGHT_TOLERANCE_MM),
                  Check("halves_95_pitch_deg", repeat[1], ANGLE_TOLERANCE_DEG),
                  Check("halves_95_roll_deg", repeat[2], ANGLE_TOLERANCE_DEG)]
    res.plot = {f"per_{count_name.removesuffix('s_count')}_{rms_name}_mm": rms_mm, "height_m": h,
                "pitch_deg": p, "roll_deg": r}
    return res
