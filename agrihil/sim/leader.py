"""The leader tractor of seed 004: a box-and-wheel mesh in its own base_link, and its motion.

The mesh lives in a RaycastingScene of its own, in the leader's frame; rays are moved into that
frame at each ray's time instead of rebuilding the world's BVH every time the leader moves
(the world holds ~10⁵ static triangles, the leader a few hundred).

Leader base_link: on the ground under the rear axle, x forward, y left, z up (REP-103).

The occluder of a leader scenario (``leader.occluder``) is here too: a box standing across
the leader's path for a time window, which hides the leader from the follower.
"""

from __future__ import annotations

import math

import numpy as np

from agrihil.sim.crops import Mesh
from agrihil.sim.paths import Polyline, distance_travelled
from agrihil.sim.scenario import LeaderSpec, OccluderSpec

# A mid-size tractor (metres, leader base_link)
WHEELBASE_M = 2.3
TRACK_M = 1.6
REAR_WHEEL_R = 0.75
FRONT_WHEEL_R = 0.45
CAB_REAR_X = -0.55
# seed 004 positions the leader by the centre of the cab's rear window
WINDOW_CENTRE = np.array([CAB_REAR_X - 0.01, 0.0, 1.95])
WINDOW_HALF = (0.6, 0.5)  # half width (y), half height (z)


def _box(lo: tuple[float, float, float], hi: tuple[float, float, float]) -> tuple[np.ndarray, np.ndarray]:
    x0, y0, z0 = lo
    x1, y1, z1 = hi
    v = np.array([[x0, y0, z0], [x1, y0, z0], [x1, y1, z0], [x0, y1, z0],
                  [x0, y0, z1], [x1, y0, z1], [x1, y1, z1], [x0, y1, z1]])
    f = np.array([[0, 1, 2], [0, 2, 3], [4, 6, 5], [4, 7, 6], [0, 4, 5], [0, 5, 1],
                  [1, 5, 6], [1, 6, 2], [2, 6, 7], [2, 7, 3], [3, 7, 4], [3, 4, 0]])
    return v, f


def _wheel(cx: float, cy: float, r: float, w: float, n: int = 12) -> tuple[np.ndarray, np.ndarray]:
    a = 2 * math.pi * np.arange(n) / n
    ring = np.stack([cx + r * np.cos(a), np.zeros(n), r + r * np.sin(a)], 1)
    left = ring + [0, cy + w / 2, 0]
    right = ring + [0, cy - w / 2, 0]
    v = np.concatenate([left, right, [[cx, cy + w / 2, r], [cx, cy - w / 2, r]]])
    f = []
    for k in range(n):
        k1 = (k + 1) % n
        f += [(k, k1, n + k1), (k, n + k1, n + k), (2 * n, k1, k), (2 * n + 1, n + k, n + k1)]
    return v, np.array(f)


def leader_mesh(body: int, window: int, tyre: int) -> Mesh:
    parts: list[Mesh] = []

    def add(vf: tuple[np.ndarray, np.ndarray], mat: int) -> None:
        v, f = vf
        parts.append(Mesh(v, f, np.full(len(f), mat, np.uint8), np.full(len(f), -1, np.int32)))

    add(_box((0.3, -0.45, 0.55), (3.2, 0.45, 1.45)), body)   # engine hood
    add(_box((CAB_REAR_X, -0.75, 1.05), (0.95, 0.75, 2.75)), body)  # cab
    add(_box((-0.7, -0.45, 0.5), (0.3, 0.45, 1.05)), body)   # rear housing / hitch
    add(_box((-0.6, -1.15, 1.45), (0.6, -0.75, 1.55)), body)  # fenders
    add(_box((-0.6, 0.75, 1.45), (0.6, 1.15, 1.55)), body)
    for y in (TRACK_M / 2, -TRACK_M / 2):
        add(_wheel(0.0, y, REAR_WHEEL_R, 0.45), tyre)
        add(_wheel(WHEELBASE_M, y * 0.9, FRONT_WHEEL_R, 0.3), tyre)
    # the rear window: a quad 1 cm behind the cab's rear face, facing backwards
    hy, hz = WINDOW_HALF
    cx, _, cz = WINDOW_CENTRE
    v = np.array([[cx, -hy, cz - hz], [cx, hy, cz - hz], [cx, hy, cz + hz], [cx, -hy, cz + hz]])
    add((v, np.array([[0, 1, 2], [0, 2, 3]])), window)
    return Mesh.concat(parts)


class LeaderMotion:
    """Where the leader is along its path at time t: waits, then accelerates to its speed."""

    ACCEL_MPS2 = 0.3

    def __init__(self, spec: LeaderSpec, path: Polyline, s0: float) -> None:
        self.spec = spec
        self.path = path
        self.s0 = s0

    def s(self, t_s: np.ndarray | float) -> np.ndarray:
        return self.s0 + distance_travelled(t_s, self.spec.wait_s, self.spec.speed_mps,
                                            self.ACCEL_MPS2)


def occluder_mesh(spec: OccluderSpec, path: Polyline, material: int) -> Mesh:
    """The occluder box in the field frame: centred on ``path`` at arc length ``at_m``, its
    depth along the path's heading there, standing on z = 0 (leader fields are flat enough:
    a box sunk a few cm into a bump hides the same)."""
    x, y, yaw = (float(v[0]) for v in path.at(np.array([spec.at_m])))
    d, w = spec.depth_m / 2, spec.width_m / 2
    v, f = _box((-d, -w, 0.0), (d, w, spec.height_m))
    c, s = math.cos(yaw), math.sin(yaw)
    v = np.column_stack([x + c * v[:, 0] - s * v[:, 1], y + s * v[:, 0] + c * v[:, 1], v[:, 2]])
    return Mesh(v, f, np.full(len(f), material, np.uint8), np.full(len(f), -1, np.int32))
