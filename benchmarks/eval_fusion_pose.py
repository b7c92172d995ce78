"""Fusion pose accuracy on every built-in scenario: /fusion/pose against the simulator's truth.

Each scenario runs in lockstep as ``agrihil demo`` runs it (motors where the vehicle has a
drive, fusion on the field's origin so /fusion/pose and /truth/pose share a frame), without
the recorder. For each scenario it prints the horizontal error of every published pose
(median, p95, max, from the first pose on: a start-up jump counts), the largest step between
consecutive poses, the largest error in units of the pose's stated σ (``*_sigma_max_ratio``: a
filter honest about itself stays near 3), the count of negative variances on the covariance
diagonal and how many poses were flagged ``degraded``; ``trusted_*`` are the same over the
poses not flagged.

    python benchmarks/eval_fusion_pose.py [--duration 30] [--scenario rice-paddy ...]
                                          [--root CHECKOUT] [--json]

``--root`` runs another checkout's agrihil (e.g. the main branch, for a before/after table).
"""

from __future__ import annotations

import argparse
import math
import sys
from pathlib import Path
from typing import Any


def _args() -> argparse.Namespace:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--duration", type=float, default=30.0, help="field seconds per scenario")
    p.add_argument("--scenario", action="append", help="only these (default: all built-ins)")
    p.add_argument("--root", type=Path, default=Path(__file__).resolve().parents[1],
                   help="checkout whose agrihil runs (default: this one)")
    p.add_argument("--json", action="store_true")
    return p.parse_args()


def evaluate(name: str, duration_s: float) -> dict[str, float]:
    import numpy as np

    from agrihil.commands.sim_cmd import _vehicle_path
    from agrihil.config import load_vehicle
    from agrihil.fusion.components import fusion_components
    from agrihil.messages import rpy_from_quat
    from agrihil.sim.run import build_simulation
    from agrihil.sim.scenario import load_scenario

    sc = load_scenario(name)
    cfg = load_vehicle(_vehicle_path(sc.vehicle))
    sim = build_simulation(sc, cfg, motion="motors" if cfg.drive is not None else "script",
                           render_scale=0.05)
    f = sc.field
    proj = cfg.projection.model_copy(update={"origin_lat_deg": f.origin_lat_deg,
                                             "origin_lon_deg": f.origin_lon_deg})
    for comp in fusion_components(cfg.model_copy(update={"projection": proj})):
        sim.rt.add(comp)
    poses: list[Any] = []
    sim.rt.bus.subscribe("/fusion/pose", poses.append, owner="eval")
    sim.rt.run_until(int(duration_s * 1e9))
    sim.rt.stop()
    if not poses:
        return {"poses_count": 0}
    t = np.array([p.stamp_ns / 1e9 for p in poses])
    est = np.array([p.position[:2] for p in poses])
    truth = np.array([sim.vehicle.pose(ti).p[0, :2] for ti in t])
    err = np.hypot(*(est - truth).T)
    yaw = np.array([rpy_from_quat(p.orientation)[2] for p in poses])
    true_yaw = np.array([sim.vehicle.pose(ti).rpy[0, 2] for ti in t])
    yaw_err = np.degrees(np.abs((yaw - true_yaw + np.pi) % (2 * np.pi) - np.pi))
    # honesty: the error in units of the pose's own stated σ (DESIGN: σ must cover the error)
    cov = np.array([p.covariance for p in poses])
    yaw_ratio = np.radians(yaw_err) / np.sqrt(np.maximum(cov[:, 35], 1e-18))
    pos_ratio = err / np.sqrt(np.maximum(cov[:, 0] + cov[:, 7], 1e-18))
    steps = np.hypot(*np.diff(est, axis=0).T) if len(est) > 1 else np.zeros(1)
    neg = sum(1 for p in poses if p.covariance and min(p.covariance[i * 7] for i in range(6)) < 0)
    ok = np.array([not p.degraded for p in poses])
    trusted: dict[str, float] = {}
    if ok.sum() > 1:
        both = ok[1:] & ok[:-1]  # a step between two trusted poses, not across a flagged gap
        steps_ok = steps[both] if both.any() else np.zeros(1)
        trusted = {
            "trusted_pose_error_median_m": round(float(np.median(err[ok])), 3),
            "trusted_pose_error_p95_m": round(float(np.percentile(err[ok], 95)), 3),
            "trusted_pose_error_max_m": round(float(err[ok].max()), 3),
            "trusted_yaw_error_p95_deg": round(float(np.percentile(yaw_err[ok], 95)), 3),
            "trusted_max_step_m": round(float(steps_ok.max()), 3),
            "trusted_yaw_error_sigma_max_ratio": round(float(yaw_ratio[ok].max()), 2),
            "trusted_pose_error_sigma_max_ratio": round(float(pos_ratio[ok].max()), 2),
        }
    return {**trusted,
        "pose_error_median_m": round(float(np.median(err)), 3),
        "pose_error_p95_m": round(float(np.percentile(err, 95)), 3),
        "pose_error_max_m": round(float(err.max()), 3),
        "yaw_error_p95_deg": round(float(np.percentile(yaw_err, 95)), 3),
        "max_step_m": round(float(steps.max()), 3),
        "negative_variance_count": neg,
        "degraded_count": sum(1 for p in poses if p.degraded),
        "poses_count": len(poses),
        "first_pose_s": round(float(t[0]), 2),
    }


def main() -> None:
    a = _args()
    sys.path.insert(0, str(a.root.resolve()))
    import logging

    logging.getLogger("canopen").setLevel(logging.WARNING)
    from agrihil.figures import Figures
    from agrihil.sim.scenario import builtin_names

    figs = Figures("eval_fusion_pose", inputs={"duration_s": a.duration, "root": str(a.root)})
    for name in a.scenario or builtin_names():
        for k, v in evaluate(name, a.duration).items():
            if isinstance(v, float) and not math.isfinite(v):
                continue
            figs.add(k, v, method=name)
    figs.print(a.json)


if __name__ == "__main__":
    main()
