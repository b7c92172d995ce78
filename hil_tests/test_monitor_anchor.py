"""Offline world poses for the field report (perception/monitoring/anchor.py): wheel odometry
placed in the world by fusion's fixes, weighted by their stated precision, so an early float
fix with a wrong heading does not carry plants into the neighbouring row."""

from __future__ import annotations

import math

import numpy as np

from agrihil.messages import Pose
from agrihil.perception.monitoring.anchor import OdomAnchor, fit_rigid_2d, replace_in_world
from agrihil.perception.monitoring.segmenter import Instance
from agrihil.perception.monitoring.tracker import Detection

T_NS = np.arange(0, 8_000_000_000, 25_000_000)  # 40 Hz over 8 s
SPEED = 0.4
ODOM_IN_WORLD = Pose(3.0, -2.0, 0.0, 0.0, 0.0, math.radians(35.0)).matrix()  # world ← odom


def _true_xy(t_ns: np.ndarray) -> np.ndarray:
    x = SPEED * t_ns / 1e9
    return np.stack([x, 0.05 * np.sin(x)], axis=1)


def _odom(t_ns: np.ndarray) -> np.ndarray:
    inv = np.linalg.inv(ODOM_IN_WORLD)
    xy = _true_xy(t_ns)
    return (inv[:2, :2] @ xy.T).T + inv[:2, 3]


def _fusion() -> tuple[np.ndarray, np.ndarray]:
    """Fixes: a float fix 15 cm off for the first 3 s (stated σ 10 cm), then σ 1 cm."""
    xy = _true_xy(T_NS).copy()
    early = T_NS < 3_000_000_000
    xy[early] += [0.05, 0.15]
    var = np.where(early, 0.10 ** 2, 0.01 ** 2)
    return xy, var


def test_weighted_rigid_fit_recovers_a_known_map() -> None:
    src = np.random.default_rng(1).uniform(-2, 2, (30, 2))
    c, s = math.cos(0.7), math.sin(0.7)
    dst = src @ np.array([[c, -s], [s, c]]).T + [1.5, -0.5]
    dst[0] += 50.0  # an outlier without weight
    w = np.ones(30)
    w[0] = 1e-12
    yaw, t = fit_rigid_2d(src, dst, w)
    assert math.isclose(yaw, 0.7, abs_tol=1e-9) and np.allclose(t, [1.5, -0.5], atol=1e-6)


def _det_at(t_ns: int, fusion_base: np.ndarray, odom_base: np.ndarray) -> Detection:
    pix = np.arange(40, dtype=np.int64)
    d = Detection(Instance(pix, 160, "plant", "crop"), t_ns, np.ones(40), 0.01, 100.0,
                  np.zeros(3), fusion_base, base_xyz=np.array([1.5, 0.0, 0.0]))
    d.world_xyz = (fusion_base @ np.append(d.base_xyz, 1.0))[:3]
    d.motion_base = odom_base
    return d


def test_a_plant_seen_on_the_float_fix_lands_where_the_precise_fixes_put_it() -> None:
    xy, var = _fusion()
    anchor = OdomAnchor(T_NS, xy, var, _odom(T_NS))
    t = 1_000_000_000  # on the float fix; fusion's heading 8° off as well
    i = int(np.searchsorted(T_NS, t))
    fusion_base = Pose(xy[i, 0], xy[i, 1], 0.0, 0.0, 0.0, math.radians(8.0)).matrix()
    o = _odom(np.array([t]))[0]
    odom_base = Pose(o[0], o[1], 0.0, 0.0, 0.0, math.radians(-35.0)).matrix()
    d = _det_at(t, fusion_base, odom_base)
    true_plant = _true_xy(np.array([t]))[0] + [1.5, 0.0]
    assert np.linalg.norm(d.world_xyz[:2] - true_plant) > 0.2  # fusion's pose: 25 cm off
    assert replace_in_world([[d]], anchor) == 1
    assert np.linalg.norm(d.world_xyz[:2] - true_plant) < 0.02
    yaw = math.atan2(d.world_base[1, 0], d.world_base[0, 0])
    assert abs(yaw) < math.radians(0.5)


def test_a_vehicle_standing_still_keeps_fusions_pose() -> None:
    n = len(T_NS)
    anchor = OdomAnchor(T_NS, np.zeros((n, 2)), np.full(n, 1e-4), np.zeros((n, 2)))
    base = Pose(0.0, 0.0, 0.0, 0.0, 0.0, 0.3).matrix()
    d = _det_at(4_000_000_000, base, np.eye(4))
    assert replace_in_world([[d]], anchor) == 0
    assert d.world_base is base
