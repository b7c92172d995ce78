"""The sun's shadow map is cleared only where last frame's and this frame's casters can have
written (issue 14's speed work): a caster that moved leaves no stale shadow behind, so a frame
after others is the frame a fresh rasteriser draws."""

from __future__ import annotations

import math

import numpy as np

from agrihil.sim.raster import Light, Rasteriser
from agrihil.sim.sensors import ALBEDO_LINEAR, R_BODY_OPTICAL
from agrihil.sim.world import Material

from hil_tests.test_sim_camera_optics import _box

SUNNY = Light((0.5, 0.0, 0.866), (3.0, 3.0, 2.8), (0.5, 0.5, 0.6), (0.4, 0.5, 0.8),
              (0.7, 0.7, 0.8), True, 0.02)
W, H = 160, 100


def _rasteriser() -> Rasteriser:
    """Flat soil (receives shadows only) and a box on it (casts), the camera 1.5 m up."""
    f = (W / 2) / math.tan(math.radians(34.5))
    r = Rasteriser(W, H, f, f, (W - 1) / 2, (H - 1) / 2, ALBEDO_LINEAR, cull_m=None,
                   shadow_size=256)
    ground = np.array([[-2.0, -6, 0], [12.0, -6, 0], [12.0, 6, 0], [-2.0, 6, 0]])
    r.add_mesh(ground, np.array([[0, 1, 2], [0, 2, 3]]), np.full(2, Material.SOIL, np.uint8),
               np.full(2, -1), casts_shadow=np.zeros(2, bool))
    v, t = _box((-0.3, -0.3, 0.0), (0.3, 0.3, 0.8))
    r.add_mesh(v, t, np.full(len(t), Material.TRACTOR_BODY, np.uint8), np.full(len(t), -1))
    return r


def _draw(r: Rasteriser, box_xy: tuple[float, float]) -> np.ndarray:
    pose = np.eye(4)
    pose[:2, 3] = box_xy
    c, s = math.cos(0.4), -math.sin(0.4)
    R = R_BODY_OPTICAL @ np.array([[1, 0, 0], [0, c, -s], [0, s, c]])  # pitched down
    buf = r.render(np.array([0.0, 0.0, 1.5]), R, [None, pose], SUNNY, (0.6, 0.6, 0.6), 0.0, 0.0,
                   (0, 0), shadow_box=(np.array([5.0, 0.0, 0.0]), 6.0))
    return buf.rgb


def test_a_moved_caster_leaves_no_stale_shadow():
    moving = _rasteriser()
    first = _draw(moving, (4.0, 1.0))
    second = _draw(moving, (6.0, -1.0))  # the box and its shadow moved ~2.8 m
    fresh = _rasteriser()
    alone = _draw(fresh, (6.0, -1.0))
    moving.release()
    fresh.release()
    assert np.abs(first.astype(int) - second.astype(int)).max() > 50  # the scene did change
    np.testing.assert_array_equal(second, alone)
