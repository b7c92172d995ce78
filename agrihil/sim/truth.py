"""Ground truth on the bus, so a recording carries it beside the sensor data.

Topics (all existing message types, so the recorder needs nothing new):

- ``/truth/pose``      PoseEstimate of base_link in world (local ENU), source "truth", with
                       body-frame linear and angular velocity; 50 Hz.
- ``/truth/rows``      RowEstimate (source "truth", frame base_link): every row within 5 m as a
                       RowLine through the point where it crosses base_link's y axis, direction
                       along the row; lateral_offset_m / heading_error_rad of the nearest row
                       (what a row detector estimates); 10 Hz.
- ``/truth/row_lines`` PointCloud in world: the vertices of every row centre line, labels = row
                       id; at start and every 5 s.
- ``/truth/plants``    PointCloud in world: stem base of every plant and weed, labels = class
                       (1 crop, 2 weed), intensities = plant height m; at start and every 5 s.
- ``/truth/leader``    LeaderEstimate in base_link: cab rear-window centre of the leader, its
                       heading relative to base_link, its speed; 10 Hz (leader scenarios).
                       ``detected`` is False while the leader is behind the follower or the
                       scenario's occluder blocks the line from ``EYE_M`` (base_link, a cab
                       roof camera's height) to the window centre.
- ``/truth/leader_pose`` PoseEstimate of the leader's base_link in world; 10 Hz.
- ``/truth/<camera>/plants`` and ``/truth/<camera>/rows`` per camera frame, from the camera
                       source: visible plants (intensities = visible area m², seed 002's
                       A = Σ d²/(fx·fy)) and row centre lines in pixels (frame ``<camera>_image``).
- ``/truth/<camera>/leader`` per camera frame in leader scenarios: image boxes of the cab rear
                       window and of the whole tractor as corner pairs (u, v, depth), labels =
                       material id, intensities = visible pixels (empty when out of view).
"""

from __future__ import annotations

import math

import numpy as np

from agrihil.messages import LeaderEstimate, PointCloud, PoseEstimate, RowEstimate, RowLine, quat_from_rpy
from agrihil.runtime import Component
from agrihil.sim.vehicle import SimVehicle
from agrihil.sim.world import World


EYE_M = np.array([0.0, 0.0, 2.5])  # where the truth looks at the leader from (base_link)


def _wrap(a: float) -> float:
    return (a + math.pi) % (2 * math.pi) - math.pi


class TruthPublisher(Component):
    def __init__(self, world: World, vehicle: SimVehicle, name: str = "truth",
                 pose_hz: float = 50.0, rows_hz: float = 10.0, static_every_s: float = 5.0) -> None:
        super().__init__(name)
        self.world = world
        self.vehicle = vehicle
        self.pose_hz = pose_hz
        self.rows_hz = rows_hz
        self.static_every_s = static_every_s
        self._polylines = world.row_polylines()

    def on_start(self) -> None:
        # at time zero but after every component has started, so the recorder (added to the
        # graph after the simulation) has the field's static truth even in a short run
        self.after(0.0, self.publish_static)
        self.every(1.0 / self.pose_hz, self.publish_pose)
        if self.world.rows is not None:
            self.every(1.0 / self.rows_hz, self.publish_rows)
        if self.world.leader is not None:
            self.every(1.0 / self.rows_hz, self.publish_leader)
        self.every(self.static_every_s, self.publish_static)

    def _t(self) -> tuple[int, float]:
        t = self.now_ns()
        return t, t / 1e9

    def publish_pose(self) -> None:
        t_ns, t = self._t()
        self.publish("/truth/pose", self.pose_estimate(t_ns, t))

    def pose_estimate(self, t_ns: int, t: float) -> PoseEstimate:
        P = self.vehicle.pose(t)
        t0, t1 = self.vehicle.rate_window(t)
        Q = self.vehicle.poses(np.array([t0, t1]))
        dt = max(t1 - t0, 1e-9)
        v_w = (Q.p[1] - Q.p[0]) / dt
        R = P.R[0]
        dR = (Q.R[1] - Q.R[0]) / dt
        S = R.T @ dR
        w_b = (S[2, 1] - S[1, 2]) / 2, (S[0, 2] - S[2, 0]) / 2, (S[1, 0] - S[0, 1]) / 2
        roll, pitch, yaw = P.rpy[0]
        return PoseEstimate(
            stamp_ns=t_ns, frame_id="world", child_frame_id="base_link",
            position=tuple(float(v) for v in P.p[0]),
            orientation=quat_from_rpy(float(roll), float(pitch), float(yaw)),
            linear_velocity=tuple(float(v) for v in R.T @ v_w) if t > 0 else (0.0, 0.0, 0.0),
            angular_velocity=tuple(float(v) for v in w_b) if t > 0 else (0.0, 0.0, 0.0),
            source="truth")

    def publish_rows(self) -> None:
        t_ns, t = self._t()
        self.publish("/truth/rows", self.rows_estimate(t_ns, t))

    def rows_estimate(self, t_ns: int, t: float) -> RowEstimate:
        P = self.vehicle.pose(t)
        o, R = P.p[0], P.R[0]
        lines = []
        for i, pl in enumerate(self._polylines):
            q = (pl - o) @ R  # base_link coordinates
            cross = np.flatnonzero((q[:-1, 0] <= 0) & (q[1:, 0] > 0))
            if len(cross):
                k = int(cross[0])
                a = -q[k, 0] / (q[k + 1, 0] - q[k, 0])
                pt = q[k] + a * (q[k + 1] - q[k])
            else:
                k = int(np.argmin(np.abs(q[:, 0])))
                k = min(k, len(q) - 2)
                pt = q[k]
            d = q[k + 1] - q[k]
            d = d / max(np.linalg.norm(d), 1e-9)
            if abs(pt[1]) <= 5.0:
                lines.append(RowLine(i, tuple(float(v) for v in pt), tuple(float(v) for v in d)))
        if not lines:
            return RowEstimate(t_ns, "truth", (), False)
        near = min(lines, key=lambda r: abs(r.point[1]))
        return RowEstimate(t_ns, "truth", tuple(lines), True, lateral_offset_m=near.point[1],
                           heading_error_rad=math.atan2(near.direction[1], near.direction[0]))

    def publish_leader(self) -> None:
        t_ns, t = self._t()
        le, lp = self.leader_estimate(t_ns, t)
        self.publish("/truth/leader", le)
        self.publish("/truth/leader_pose", lp)

    def leader_estimate(self, t_ns: int, t: float) -> tuple[LeaderEstimate, PoseEstimate]:
        w = self.world
        P = self.vehicle.pose(t)
        win = w.leader_window(t)[0]
        q = (win - P.p[0]) @ P.R[0]
        L = w.leader_poses(t)
        heading = _wrap(float(L.rpy[0, 2] - P.rpy[0, 2]))
        seen = bool(q[0] > 0) and not self._occluded(P, win, t)
        est = LeaderEstimate(t_ns, seen, tuple(float(v) for v in q), heading,
                             w.leader_speed(t), 0.0)
        roll, pitch, yaw = L.rpy[0]
        pose = PoseEstimate(t_ns, "world", "leader/base_link", tuple(float(v) for v in L.p[0]),
                            quat_from_rpy(float(roll), float(pitch), float(yaw)), source="truth")
        return est, pose

    def _occluded(self, P: object, win: np.ndarray, t: float) -> bool:
        """The occluder stands between the follower's eye and the leader's window."""
        w = self.world
        if not w.occluder_present(t)[0]:
            return False
        eye = P.p[0] + P.R[0] @ EYE_M  # type: ignore[attr-defined]
        ray = win - eye
        dist = float(np.linalg.norm(ray))
        hit = w.occluder_scene.cast(eye[None, :], (ray / dist)[None, :])
        return bool(hit.t[0] < dist)

    def publish_static(self) -> None:
        t_ns = self.now_ns()
        w = self.world
        if self._polylines:
            pts = np.concatenate(self._polylines).astype(np.float32)
            labels = np.concatenate([np.full(len(p), i, np.int32) for i, p in enumerate(self._polylines)])
            self.publish("/truth/row_lines", PointCloud(t_ns, "world", pts, labels=labels))
        if len(w.plants):
            self.publish("/truth/plants", PointCloud(
                t_ns, "world", w.plants.position.astype(np.float32),
                intensities=w.plants.height.astype(np.float32), labels=w.plants.cls.astype(np.int32)))
