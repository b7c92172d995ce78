"""Leader-positioning accuracy against a reference, as seed 004 §3.2 measured it (Table 4).

Per camera frame: the estimate's cab-window centre in base_link against the reference's
(the simulator's ``/truth/leader``, or the leader's own GNSS log converted into the
follower's base_link with the follower's pose): longitudinal error E_x = x_est − x_ref
(seed 004's E_y = D_yzed − D_ygnss: its y is our x) and lateral error E_y = y_est − y_ref
(its E_x), both in metres; max |E|, mean and RMS over all scored frames and over those within
``near_m`` (10 m) of the camera, as the seed's Table 4 restricts itself to.

A frame is *visible* when the reference says the cab window is in view (the simulator's
image box of the window, or the reference point inside the image); *clear* when, besides,
it is within ``clear_m`` (15 m) and its box keeps off the image border. The detection rate is
over clear frames. A detection is *false* when the window was not in view or the estimate
is more than ``false_m`` (1 m) off; false detections are counted, not scored.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np


@dataclass
class Reference:
    """The reference per frame: base_link window centre (x, y), heading and speed (NaN where
    unknown), range from the camera, visible / clear flags."""

    x: np.ndarray
    y: np.ndarray
    heading: np.ndarray
    speed: np.ndarray
    range_m: np.ndarray
    visible: np.ndarray
    clear: np.ndarray


@dataclass
class Samples:
    """One method's estimates per frame (same order as the reference)."""

    detected: list[bool] = field(default_factory=list)
    x: list[float] = field(default_factory=list)
    y: list[float] = field(default_factory=list)
    heading: list[float] = field(default_factory=list)
    speed: list[float] = field(default_factory=list)

    def add(self, detected: bool, x: float, y: float, heading: float = math.nan,
            speed: float = math.nan) -> None:
        self.detected.append(bool(detected))
        self.x.append(x)
        self.y.append(y)
        self.heading.append(heading)
        self.speed.append(speed)


def _stats(prefix: str, e: np.ndarray, suffix: str = "") -> dict[str, float]:
    if e.size == 0:
        return {f"{prefix}_max_abs{suffix}_m": math.nan, f"{prefix}_mean{suffix}_m": math.nan,
                f"{prefix}_rms{suffix}_m": math.nan}
    return {f"{prefix}_max_abs{suffix}_m": float(np.max(np.abs(e))),
            f"{prefix}_mean{suffix}_m": float(np.mean(e)),
            f"{prefix}_rms{suffix}_m": float(np.sqrt(np.mean(e * e)))}


def errors(s: Samples, ref: Reference, false_m: float = 1.0) -> dict[str, np.ndarray]:
    """Per-frame arrays: ``scored`` mask, ``long``/``lat`` errors, ``false`` detections."""
    det = np.asarray(s.detected, bool)
    ex = np.asarray(s.x, float) - ref.x
    ey = np.asarray(s.y, float) - ref.y
    off = np.hypot(ex, ey)
    false = det & (~ref.visible | ~(off <= false_m))
    scored = det & ref.visible & (off <= false_m)
    return {"scored": scored, "long": ex, "lat": ey, "false": false}


def figures(s: Samples, ref: Reference, near_m: float = 10.0, false_m: float = 1.0
            ) -> dict[str, float]:
    e = errors(s, ref, false_m)
    sc = e["scored"]
    near = sc & (ref.range_m <= near_m)
    out: dict[str, float] = {}
    for key in ("long", "lat"):
        name = "long_error" if key == "long" else "lat_error"
        out |= _stats(name, e[key][sc])
        out |= _stats(name, e[key][near], "_within_10m")
    det = np.asarray(s.detected, bool)
    clear = ref.clear
    out["detection_rate_within_15m_pct"] = (100.0 * float(np.mean(det[clear]))
                                            if clear.any() else math.nan)
    out["false_detections_count"] = int(e["false"].sum())
    dh = np.asarray(s.heading, float) - ref.heading
    dh = (dh + math.pi) % (2 * math.pi) - math.pi
    moving = sc & (ref.speed > 0.2) & np.isfinite(dh)
    out["heading_error_rms_deg"] = (math.degrees(float(np.sqrt(np.mean(dh[moving] ** 2))))
                                    if moving.any() else math.nan)
    dv = np.asarray(s.speed, float) - ref.speed
    ok = sc & np.isfinite(dv)
    out["speed_error_rms_mps"] = float(np.sqrt(np.mean(dv[ok] ** 2))) if ok.any() else math.nan
    out["frames_count"] = int(len(det))
    out["scored_frames_count"] = int(sc.sum())
    out["scored_within_10m_count"] = int(near.sum())
    out["max_range_scored_m"] = float(ref.range_m[sc].max()) if sc.any() else math.nan
    return out
