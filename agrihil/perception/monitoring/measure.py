"""One frame of monitoring: segment, then measure every mask — visible area (eq. 5), depth
share (eq. 9), world position through the pose — and keep the masks Algorithm 1 may use
(fully inside the field of view; with depth filtering, q > 50 %)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from agrihil.messages import RgbdFrame
from agrihil.perception.monitoring.geometry import area_m2, back_project, depth_share_pct
from agrihil.perception.monitoring.segmenter import Instance
from agrihil.perception.monitoring.tracker import Detection, Tracker


@dataclass
class FilterConfig:
    depth_filter: bool = True
    min_depth_m: float = 0.4  # τ_l (seed 002 §5.2.1: 0.4 m)
    max_depth_m: float = 2.5  # τ_h: the near rows under an arable camera
    min_share_pct: float = 50.0  # keep q > 50 %


def measure(frame: RgbdFrame, inst: Instance, world_base: np.ndarray,
            base_cam: np.ndarray, cfg: FilterConfig) -> Detection | None:
    """A Detection of one mask; None when no pixel of it has depth (no area, no position)."""
    d = frame.depth.reshape(-1)[inst.pixels].astype(np.float64)
    ok = np.isfinite(d) & (d > 0)
    if not ok.any():
        return None
    k = frame.intrinsics
    share = depth_share_pct(np.where(ok, d, np.nan), cfg.min_depth_m, cfg.max_depth_m)
    filled = np.where(ok, d, float(np.median(d[ok])))
    area = area_m2(filled, k.fx, k.fy)  # holes take the median: the mask's pixels all count
    p = back_project(inst.u[ok].astype(float), inst.v[ok].astype(float), d[ok], k)
    base = (base_cam @ np.append(np.median(p, axis=0), 1.0))[:3]
    xyz = (world_base @ np.append(base, 1.0))[:3]
    return Detection(inst, frame.stamp_ns, filled, area, share, xyz, world_base, base)


def frame_detections(frame: RgbdFrame, instances: list[Instance], world_base: np.ndarray,
                     base_cam: np.ndarray, tracker: Tracker, cfg: FilterConfig) -> list[Detection]:
    """The masks of one frame that enter Algorithm 1: m = masks ⊂ FOV, then the depth filter."""
    dets = [measure(frame, i, world_base, base_cam, cfg) for i in instances if tracker.in_fov(i)]
    return [d for d in dets if d is not None and passes(d, cfg)]


def passes(det: Detection, cfg: FilterConfig) -> bool:
    """The depth filter: q > 50 % (or no filter)."""
    return not cfg.depth_filter or det.depth_share_pct > cfg.min_share_pct
