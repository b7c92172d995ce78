"""`calibrate lidar-mount`: height, angle from vertical and roll of a 2D LiDAR looking down at
flat ground, from its scans alone.

Geometry (seed 001, eq. 1; REP-103 pitch, nose down positive, is seed 001's α from vertical
read as the scan plane's dip): a scan point q = (x, y) of the scan plane lands in base_link
at z = r₃₁·x + r₃₂·y + z_m with (r₃₁, r₃₂) = (−sin p, cos p·sin r), the bottom row of
R = Rz·Ry·Rx — yaw drops out, so it is not observable from the ground and is left alone.
Flat ground (z = 0) is then the line m·q = −z_m in the scan, m = (r₃₁, r₃₂).

One line fixes only two numbers (its direction and its distance z_m/|m|) for three unknowns:
a steeper, higher scanner sees the same line as a flatter, lower one. A second line at a
known height H — a raised bed, a beam, a box laid across the scan line — gives the scale:
with d_g, d_t the distances of the ground and top lines from the scanner,
|m| = H / (d_g − d_t) and z_m = |m|·d_g. So the technician stands (or drives slowly) on flat
ground with a flat step of measured height across the scan line.

Per scan: a seeded RANSAC finds the dominant line (the ground), a second one parallel to it
closer to the scanner (the step's top); both are refined together by least squares with a
common normal (the pooled scatter's smallest eigenvector, then per-line means). Each scan
line gives (height, pitch, roll) and its residual RMS; the result is their trimmed mean, the
agreement of the recording's two halves its repeatability. The 2D RANSAC is written here (a vectorised sample-and-score, as
:func:`agrihil.fusion.ground_plane.ransac_plane`) because OpenCV's fitLine has no
consensus step and open3d fits planes, not lines.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from agrihil.calibration.verdict import (
    ANGLE_TOLERANCE_DEG, HEIGHT_TOLERANCE_MM, Check, Refusal, Result, height_pitch_roll, robust_mean,
    standard_error,
)
from agrihil.config import Mount


@dataclass(frozen=True)
class ScanLine:
    """One scan's fit: the scanner pose it implies and how well two lines explain it."""

    height_m: float
    pitch_deg: float
    roll_deg: float
    rms_mm: float
    ground_points: int
    step_points: int


@dataclass(frozen=True)
class Settings:
    step_height_m: float = 0.40
    inlier_m: float = 0.03
    iterations: int = 200
    min_ground_points: int = 60
    min_step_points: int = 12
    max_line_rms_mm: float = 25.0
    edge_trim: int = 3  # points dropped at each end of a line's runs
    seed: int = 0


def scan_points(ranges: np.ndarray, angle_min: float, angle_increment: float) -> np.ndarray:
    """(N, 2) points of the scan plane from the finite ranges."""
    r = np.asarray(ranges, np.float64)
    a = angle_min + angle_increment * np.arange(len(r))
    ok = np.isfinite(r) & (r > 0)
    return np.column_stack([r[ok] * np.cos(a[ok]), r[ok] * np.sin(a[ok])])


def _ransac_line(q: np.ndarray, thr: float, iterations: int, rng: np.random.Generator
                 ) -> tuple[np.ndarray, float, np.ndarray]:
    """Unit normal n and offset c (n·q = c, c ≥ 0) of the line with the most inliers."""
    idx = rng.integers(0, len(q), size=(iterations, 2))
    d = q[idx[:, 1]] - q[idx[:, 0]]
    n = np.column_stack([-d[:, 1], d[:, 0]])
    norm = np.linalg.norm(n, axis=1)
    ok = norm > 1e-9
    n = n[ok] / norm[ok, None]
    c = np.einsum("ij,ij->i", n, q[idx[ok, 0]])
    n[c < 0] *= -1
    c = np.abs(c)
    near = np.abs(q @ n.T - c) < thr
    best = int(np.argmax(near.sum(0)))
    return n[best], float(c[best]), near[:, best]


def _parallel_line(q: np.ndarray, n: np.ndarray, c: float, thr: float) -> np.ndarray:
    """Inliers of the most populated line parallel to (n, c), nearer the scanner by more
    than the inlier band (a 1-D consensus over the offsets)."""
    off = q @ n
    cand = off[off < c - 3 * thr]
    if len(cand) == 0:
        return np.zeros(len(q), bool)
    counts = np.abs(cand[:, None] - cand[None, :]) < thr
    best = cand[int(np.argmax(counts.sum(1)))]
    return np.abs(off - best) < thr


def _trim_runs(mask: np.ndarray, k: int) -> np.ndarray:
    """``mask`` without the first and last ``k`` points of each run of consecutive inliers:
    the points next to an edge (a step's side, its foot) are the ones that sit on it."""
    out = mask.copy()
    idx = np.flatnonzero(mask)
    if len(idx) == 0:
        return out
    starts = np.flatnonzero(np.diff(idx, prepend=-10) > 1)
    ends = np.append(starts[1:], len(idx))
    for a, b in zip(starts, ends):
        out[idx[a:min(a + k, b)]] = False
        out[idx[max(b - k, a):b]] = False
    return out


def _joint_fit(g: np.ndarray, t: np.ndarray) -> tuple[np.ndarray, float, float, float]:
    """Common normal and both offsets by least squares; RMS of the residuals."""
    scatter = np.cov((g - g.mean(0)).T, bias=True) * len(g) + np.cov((t - t.mean(0)).T, bias=True) * len(t)
    w, v = np.linalg.eigh(scatter)
    n = v[:, 0]
    cg, ct = float(g.mean(0) @ n), float(t.mean(0) @ n)
    if cg < 0:
        n, cg, ct = -n, -cg, -ct
    res = np.concatenate([g @ n - cg, t @ n - ct])
    return n, cg, ct, float(np.sqrt(np.mean(res ** 2)))


def fit_scan(q: np.ndarray, s: Settings, rng: np.random.Generator) -> ScanLine | None:
    """The mount one scan implies, or None when it holds no ground line or no step."""
    if len(q) < s.min_ground_points:
        return None
    n, c, ground = _ransac_line(q, s.inlier_m, s.iterations, rng)
    if ground.sum() < s.min_ground_points:
        return None
    top = np.zeros(len(q), bool)
    top[~ground] = _parallel_line(q[~ground], n, c, s.inlier_m)
    ground, top = _trim_runs(ground, s.edge_trim), _trim_runs(top, s.edge_trim)
    if top.sum() < s.min_step_points:
        return ScanLine(math.nan, math.nan, math.nan, math.nan, int(ground.sum()), 0)
    n, cg, ct, rms = _joint_fit(q[ground], q[top])
    if cg - ct <= 0:
        return None
    scale = s.step_height_m / (cg - ct)  # |m|
    m = -scale * n  # base-link z of a scan point: m·q + z_m
    pitch = math.asin(max(-1.0, min(1.0, -m[0])))
    roll = math.asin(max(-1.0, min(1.0, m[1] / math.cos(pitch))))
    return ScanLine(scale * cg, math.degrees(pitch), math.degrees(roll), rms * 1000,
                    int(ground.sum()), int(top.sum()))


def calibrate(scans: list[tuple[np.ndarray, float, float]], device: str, configured: Mount,
              settings: Settings = Settings(), moving: np.ndarray | None = None) -> Result:
    """Every scan fitted; the trimmed-mean pose, its spread, the verdict. Refuses a recording
    whose scans show no flat ground or no step of known height. With ``moving`` (per scan),
    the poses found standing and driving are compared too (within the tolerances)."""
    if not scans:
        raise Refusal(f"{device}: the recording has no scans of /{device}/scan")
    rng = np.random.default_rng(settings.seed)
    fits = [fit_scan(scan_points(*sc), settings, rng) for sc in scans]
    flat = [f for f in fits if f is not None]
    if len(flat) < max(3, len(scans) // 4):
        raise Refusal(f"{device}: no flat ground in the scans ({len(flat)} of {len(scans)} hold a "
                      "straight ground line); stand on flat, bare ground")
    keep = [f is not None and f.step_points > 0 and f.rms_mm <= 3 * settings.max_line_rms_mm
            for f in fits]
    lines = [f for f, k in zip(fits, keep) if k and f is not None]
    if len(lines) < max(3, len(scans) // 4):
        raise Refusal(f"{device}: no raised step of known height across the scan line ({len(lines)} "
                      f"of {len(scans)} scans show one); lay a flat board or beam "
                      f"{settings.step_height_m * 100:.0f} cm high across it (--step-height-m)")
    arr = {k: np.array([getattr(f, k) for f in lines]) for k in ("height_m", "pitch_deg", "roll_deg", "rms_mm")}
    res = height_pitch_roll("lidar-mount", device, configured, arr["height_m"], arr["pitch_deg"],
                            arr["roll_deg"], arr["rms_mm"], "line_rms", settings.max_line_rms_mm,
                            "scan_lines_count")
    if moving is not None:
        _standing_vs_driving(res, arr, np.asarray(moving, bool)[np.asarray(keep)])
    return res


def _standing_vs_driving(res: Result, arr: dict[str, np.ndarray], moving: np.ndarray) -> None:
    """Estimates from the standing and the driving scans, and a check that they agree: that
    the mount does not move when the vehicle drives (a sagging bracket, a squatting frame)
    by more than the tolerance. The limit is the tolerance plus the difference's own noise
    at 95 % (1.96 · √(SE_standing² + SE_driving²)): a 3 s standstill is ~30 scans, its
    mean pitch good to ~0.06° on its own, so a bare tolerance of 0.1° failed two good
    calibrations in five (seeds 1002 and 1003: 0.100° and 0.108°, driving within 0.02° of
    the truth). That the estimate itself is precise enough is the halves check's job."""
    if min(moving.sum(), (~moving).sum()) < 3:
        return
    limits = {"height_m": HEIGHT_TOLERANCE_MM / 1000, "pitch_deg": ANGLE_TOLERANCE_DEG,
              "roll_deg": ANGLE_TOLERANCE_DEG}
    for k, lim in limits.items():
        a, b = arr[k][~moving], arr[k][moving]
        still, drive = robust_mean(a), robust_mean(b)
        noise = 1.96 * math.hypot(standard_error(a), standard_error(b))
        scale, unit = (1000.0, "mm") if k == "height_m" else (1.0, "deg")
        name = k.removesuffix("_m").removesuffix("_deg")
        res.estimates[f"standing_{name}_{unit}"] = still * scale
        res.estimates[f"driving_{name}_{unit}"] = drive * scale
        res.checks.append(Check(f"standing_vs_driving_{name}_{unit}", abs(still - drive) * scale,
                                round((lim + noise) * scale, 6)))
