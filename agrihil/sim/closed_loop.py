"""Closed-loop figures against the simulator's truth, and the demo's automatic arming.

:class:`RowKpis` scores row following while the safety supervisor is ``active``: at every
``/truth/rows`` frame (10 Hz) the cross-track offset of base_link from the line the
controller was told to follow, taken from the truth:

- crop-row sources (``gridmap``, ``camera``; seed 003's robot straddles the centre mound):
  the nearest row's lateral offset;
- ``lidar`` (seed 001's weeder drives between two rows): the lane centre, the mid-line of the
  nearest true row on the left and on the right.

It also measures the distance driven (``/truth/pose``, planar) and the smallest lateral
clearance between a wheel (base_link y = ±track/2, wheels on the drive axle) and any row
centre line, so a test can say "the wheels never ran on a row".

:class:`LeaderKpis` scores leader following: it keeps ``/truth/pose``, ``/truth/leader`` and
``/truth/leader_pose`` and hands them to ``leader_follow.leader_kpis_from_truth`` at the end
(gap error against ``control.follow_gap_m`` from ``settle_s`` on; lateral error to the path
the leader truly drove), plus the distance driven.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from agrihil.config import Vehicle
from agrihil.control.leader_follow import leader_kpis_from_truth
from agrihil.control.safety import COMMAND_TOPIC
from agrihil.messages import (
    LeaderEstimate,
    PoseEstimate,
    RowEstimate,
    SafetyCommand,
    SafetyLevel,
    SafetyState,
)
from agrihil.runtime import Component


class AutoArm(Component):
    """Arms the supervisor ``at_s`` after start (the demo and closed-loop tests)."""

    def __init__(self, at_s: float = 0.0, source: str = "demo") -> None:
        super().__init__("auto_arm")
        self.at_s = at_s
        self.source = source

    def on_start(self) -> None:
        self.after(self.at_s, lambda: self.publish(
            COMMAND_TOPIC, SafetyCommand(self.now_ns(), "arm", self.source)))


def guidance_offset(rows: tuple[Any, ...], lane: bool) -> float | None:
    """Truth offset of the guidance line at base_link (+y: the line is left of the vehicle)."""
    ys = [r.point[1] for r in rows]
    if not ys:
        return None
    if not lane:
        return min(ys, key=abs)
    left = [y for y in ys if y > 0]
    right = [y for y in ys if y <= 0]
    if not left or not right:
        return None
    return (min(left) + max(right)) / 2.0


class RowKpis(Component):
    """Cross-track offset, distance and wheel clearance against the truth (see module doc)."""

    def __init__(self, vehicle: Vehicle, name: str = "kpi") -> None:
        super().__init__(name)
        self.lane = vehicle.control.row_source == "lidar"
        self.half_track = vehicle.dimensions.track_m / 2.0
        self.active = False
        self.offsets: list[float] = []
        self.clearance = math.inf
        self.distance = 0.0
        self._last_xy: tuple[float, float] | None = None

    def on_start(self) -> None:
        self.subscribe("/truth/rows", self.on_rows)
        self.subscribe("/truth/pose", self.on_pose)
        self.subscribe("/safety/state", self.on_state)

    def on_state(self, s: SafetyState) -> None:
        self.active = s.state == SafetyLevel.ACTIVE

    def on_pose(self, p: PoseEstimate) -> None:
        xy = (p.position[0], p.position[1])
        if self._last_xy is not None:
            self.distance += math.hypot(xy[0] - self._last_xy[0], xy[1] - self._last_xy[1])
        self._last_xy = xy

    def on_rows(self, est: RowEstimate) -> None:
        if not self.active or not est.valid:
            return
        off = guidance_offset(est.rows, self.lane)
        if off is not None:
            self.offsets.append(off)
        for r in est.rows:
            y = r.point[1]
            self.clearance = min(self.clearance, abs(y - self.half_track), abs(y + self.half_track))

    def figures(self) -> dict[str, float]:
        a = np.abs(np.asarray(self.offsets, float))
        n = len(a)
        return {
            "lateral_offset_p95_m": float(np.percentile(a, 95)) if n else math.nan,
            "lateral_offset_max_m": float(a.max()) if n else math.nan,
            "lateral_offset_rms_m": float(np.sqrt(np.mean(a * a))) if n else math.nan,
            "lateral_offset_mean_m": float(np.mean(self.offsets)) if n else math.nan,
            "distance_driven_m": self.distance,
            "wheel_row_clearance_min_m": self.clearance if math.isfinite(self.clearance)
            else math.nan,
            "kpi_frames_count": n,
        }


class LeaderKpis(Component):
    """Gap and lateral error of leader following against the truth (see module doc)."""

    def __init__(self, vehicle: Vehicle, settle_s: float = 4.0, name: str = "kpi") -> None:
        super().__init__(name)
        self.gap_set_m = vehicle.control.follow_gap_m
        self.settle_ns = int(settle_s * 1e9)
        self.follower: list[PoseEstimate] = []
        self.leader: list[LeaderEstimate] = []
        self.leader_pose: list[PoseEstimate] = []

    def on_start(self) -> None:
        self.subscribe("/truth/pose", self.follower.append)
        self.subscribe("/truth/leader", self.leader.append)
        self.subscribe("/truth/leader_pose", self.leader_pose.append)

    def figures(self) -> dict[str, float]:
        k = leader_kpis_from_truth(self.follower, self.leader, self.leader_pose,
                                   self.gap_set_m, from_ns=self.settle_ns)
        xy = np.array([p.position[:2] for p in self.follower], float).reshape(-1, 2)
        k["distance_driven_m"] = float(np.hypot(*np.diff(xy, axis=0).T).sum()) if len(xy) > 1 else 0.0
        return k
