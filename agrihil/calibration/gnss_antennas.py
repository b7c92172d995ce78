"""`calibrate gnss-antennas`: the main antenna's horizontal lever arm and the dual-antenna
heading offset from two straight passes in opposite directions, each starting parked over
the same ground marker.

Parked over the marker, the antenna is at B + R(ψ)·L (B: base_link's point over the marker,
L: the lever arm, ψ: the vehicle's grid yaw). Facing the other way it is at B + R(ψ')·L, so
the difference of the two standstill means is (R(ψ) − R(ψ'))·L — 2·R(ψ)·L for a perfect
reversal — and B, which nobody surveyed, drops out (the reversal method). ψ is each pass's
direction of travel: the principal axis of its RTK-fixed positions, signed by the motion.

On a straight pass the vehicle's yaw is its course over ground, so the receiver's baseline
yaw minus the course is the baseline's direction in base_link; its difference from the
configured baseline (main → ``secondary_antenna``) is the heading offset. Parked over the
marker the vehicle faces the way it then drives off (what the lever arm above assumes too),
so the standstill's headings count against the pass's mean course as well: the receiver's
heading error is correlated over seconds, and the standstill is the cheap place to average
it. Both passes give one; their disagreement is the check (a crab angle or a bent path
shows up there).

Positions go through the stack's :class:`agrihil.geodesy.LocalProjection` (one plane for
both recordings); headings and courses are both true, so no grid convergence enters their
difference. The rest is numpy.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from agrihil.calibration.verdict import Check, Refusal, Result
from agrihil.calibration_file import MountValues
from agrihil.config import Device, Projection
from agrihil.messages import FixQuality

LEVER_TOLERANCE_M = 0.02  # issue 20
# a 0.8 m baseline's heading is good to ~0.35° (5 mm carrier phase), its error correlated
# over seconds: two ~20 m passes average it to about this
HEADING_TOLERANCE_DEG = 0.3


@dataclass(frozen=True)
class Settings:
    still_mps: float = 0.05
    moving_mps: float = 0.5
    min_still_s: float = 1.0
    min_pass_m: float = 5.0
    reversal_deg: float = 10.0  # how far from opposite the two passes may head


@dataclass(frozen=True)
class Pass:
    """One recording's standstill over the marker and the straight pass after it."""

    still_xy: np.ndarray  # mean antenna position standing, grid m
    still_scatter_m: float  # the positions' standard deviation about it (worse axis)
    yaw_rad: float  # grid yaw of the direction of travel
    length_m: float
    heading_offsets_rad: np.ndarray  # baseline yaw − course, per fix with a heading


def _wrap(a: np.ndarray | float) -> np.ndarray:
    return (np.asarray(a) + math.pi) % (2 * math.pi) - math.pi


def one_pass(data: dict[str, np.ndarray], xy: np.ndarray, device: str, label: str,
             s: Settings) -> Pass:
    """The standstill and the pass of one recording (``xy``: its fixes on the plane)."""
    fixed = data["quality"] == int(FixQuality.RTK_FIXED)
    t = data["t_ns"] / 1e9
    dt = float(np.median(np.diff(t))) if len(t) > 1 else 0.1
    speed = data["speed_mps"]
    moving = fixed & (speed > s.moving_mps)
    first_move = int(np.flatnonzero(moving)[0]) if moving.any() else len(t)
    still = fixed & (speed < s.still_mps) & (np.arange(len(t)) < first_move)
    if still.sum() * dt < s.min_still_s:
        raise Refusal(f"{device}: {label} has {still.sum() * dt:.1f} s of RTK-fixed standstill "
                      f"({s.min_still_s:g} s needed); park over the marker with RTK fixed first")
    p = xy[moving]
    length = float(np.linalg.norm(p[-1] - p[0])) if len(p) > 1 else 0.0
    if length < s.min_pass_m:
        raise Refusal(f"{device}: {label} has a {length:.1f} m RTK-fixed pass "
                      f"({s.min_pass_m:g} m needed); drive straight off the marker")
    centre = p.mean(0)
    _, _, vt = np.linalg.svd(p - centre, full_matrices=False)
    u = vt[0] if vt[0] @ (p[-1] - p[0]) > 0 else -vt[0]
    head, track = data["heading_rad"], data["track_rad"]
    ok = moving & np.isfinite(head) & np.isfinite(track)
    offsets = _wrap(head[ok] - track[ok])
    if ok.any():  # standing: against the pass's mean (true) course
        course = math.atan2(np.sin(track[ok]).mean(), np.cos(track[ok]).mean())
        parked = still & np.isfinite(head)
        offsets = np.concatenate([_wrap(head[parked] - course), offsets])
    return Pass(xy[still].mean(0), float(xy[still].std(0).max()),
                float(math.atan2(u[1], u[0])), length, offsets)


def plane_positions(runs: list[dict[str, np.ndarray]], projection: Projection) -> list[np.ndarray]:
    """Every run's fixes on one local plane (origin: the first run's first fix)."""
    from agrihil.geodesy import LocalProjection

    local = LocalProjection(projection)
    out = []
    for data in runs:
        # the first call sets the origin, every later one (both runs) shares it
        pts = [local.to_local(lat, lon, alt)[:2] for lat, lon, alt in data["llh"]]
        out.append(np.asarray(pts, float).reshape(-1, 2))
    return out


def _rot(yaw: float) -> np.ndarray:
    c, s = math.cos(yaw), math.sin(yaw)
    return np.array([[c, -s], [s, c]])


def calibrate(runs: list[dict[str, np.ndarray]], labels: list[str], device: str,
              configured: Device, projection: Projection, settings: Settings = Settings()) -> Result:
    if not runs or any(len(r["t_ns"]) == 0 for r in runs):
        raise Refusal(f"{device}: a recording has no fixes of /{device}/fix")
    xy = plane_positions(runs, projection)
    passes = [one_pass(r, p, device, lab, settings) for r, p, lab in zip(runs, xy, labels)]
    heads = [math.degrees(p.yaw_rad) for p in passes]
    if len(passes) != 2:
        raise Refusal(f"{device}: only one direction of travel (a pass heading "
                      f"{heads[0]:.0f}°); drive the same line back from the same marker and "
                      "give both recordings (--from OUT --from BACK)" if len(passes) == 1 else
                      f"{device}: {len(passes)} recordings; give two, one pass each way")
    a, b = passes
    reversal = abs(float(_wrap(b.yaw_rad - a.yaw_rad - math.pi)))
    if reversal > math.radians(settings.reversal_deg):
        raise Refusal(f"{device}: only one direction of travel (both passes head about "
                      f"{heads[0]:.0f}° and {heads[1]:.0f}°); the second must drive the line back")
    # (R(ψa) − R(ψb))·L = a − b: the unsurveyed marker cancels
    lever, *_ = np.linalg.lstsq(_rot(a.yaw_rad) - _rot(b.yaw_rad), a.still_xy - b.still_xy, rcond=None)
    m = configured.mount
    sec = configured.options.get("secondary_antenna")
    sec_xy = np.asarray(sec[:2], float) if sec is not None else np.array([m.x_m + 1.0, m.y_m])
    cfg_base = math.atan2(sec_xy[1] - m.y_m, sec_xy[0] - m.x_m)
    per_pass = []
    for p, lab in zip(passes, labels):
        if len(p.heading_offsets_rad) == 0:
            raise Refusal(f"{device}: {lab} has no dual-antenna heading while moving "
                          f"(/{device}/heading); the heading offset needs one")
        per_pass.append(math.degrees(float(np.median(p.heading_offsets_rad)) - cfg_base))
    offset = float(np.mean(per_pass))
    # the calibrated secondary antenna: the configured baseline turned by the offset, on
    # the calibrated main antenna, so fusion's heading offset from it is the measured one
    base = _rot(math.radians(offset)) @ (sec_xy - [m.x_m, m.y_m])
    sec_z = float(sec[2]) if sec is not None and len(sec) > 2 else m.z_m
    secondary = [round(float(lever[0] + base[0]), 4), round(float(lever[1] + base[1]), 4),
                 round(sec_z, 4)]
    res = Result("gnss-antennas", device, {
        "lever_x_m": float(lever[0]), "lever_y_m": float(lever[1]),
        "lever_x_change_m": float(lever[0] - m.x_m), "lever_y_change_m": float(lever[1] - m.y_m),
        "heading_offset_deg": offset,
        "pass_a_heading_deg": heads[0], "pass_b_heading_deg": heads[1]},
        mount=MountValues(x_m=round(float(lever[0]), 4), y_m=round(float(lever[1]), 4)),
        extra={"heading_offset_deg": round(offset, 4), "secondary_antenna": secondary})
    res.residuals = {"pass_a_m": a.length_m, "pass_b_m": b.length_m}
    res.checks = [Check("reversal_deg", math.degrees(reversal), settings.reversal_deg),
                  # RTK fixed scatters about 1 cm standing; more is a float fix or a creep
                  Check("still_scatter_m", max(a.still_scatter_m, b.still_scatter_m),
                        LEVER_TOLERANCE_M),
                  # the mean's error is about half the passes' disagreement
                  Check("heading_directions_deg", abs(per_pass[0] - per_pass[1]),
                        2 * HEADING_TOLERANCE_DEG)]
    offs = np.concatenate([np.degrees(p.heading_offsets_rad) - math.degrees(cfg_base) for p in passes])
    res.plot = {"heading_offset_deg": offs}
    return res
