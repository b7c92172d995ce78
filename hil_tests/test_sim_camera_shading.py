"""The simulated camera's shading at half resolution: colour shaded at every second pixel and
upsampled along the full-resolution surface ids keeps plant edges as sharp as the ids, and
the truth (depth, primitive ids) stays exact."""

from __future__ import annotations

import math

import numpy as np

from agrihil.sim.raster import Light, Rasteriser
from agrihil.sim.sensors import ALBEDO_LINEAR, R_BODY_OPTICAL
from agrihil.sim.world import Material

from hil_tests.test_sim_camera_optics import _box

OVERCAST = Light((0.0, 0.0, 1.0), (0.0, 0.0, 0.0), (0.5, 0.5, 0.5), (0.6, 0.6, 0.6),
                 (0.7, 0.7, 0.7), False, 0.0)


def _frame(step: int):
    """Green leaf boxes (crop) in front of a soil wall, at shading step ``step``."""
    W, H = 160, 100
    f = (W / 2) / math.tan(math.radians(34.5))
    r = Rasteriser(W, H, f, f, (W - 1) / 2, (H - 1) / 2, ALBEDO_LINEAR, cull_m=None,
                   shade_step=step)
    wall_v = np.array([[4.0, -10, -5], [4.0, 10, -5], [4.0, 10, 5], [4.0, -10, 5]])
    r.add_mesh(wall_v, np.array([[0, 1, 2], [0, 2, 3]]), np.full(2, Material.SOIL, np.uint8),
               np.full(2, -1))
    for k, y in enumerate((-0.45, -0.1, 0.3)):  # edges at odd and even pixels
        v, t = _box((1.5, y, 0.7 + 0.05 * k), (1.6, y + 0.13 + 0.02 * k, 1.3))
        r.add_mesh(v, t, np.full(len(t), Material.CROP, np.uint8), np.full(len(t), k))
    buf = r.render(np.array([0.0, 0.0, 1.0]), R_BODY_OPTICAL, [None] + [np.eye(4)] * 4, OVERCAST,
                   (4.0, 4.0, 4.0), 0.0, 0.0, (0, 0))
    r.release()
    return buf


def test_half_resolution_shading_keeps_leaf_edges_sharp_and_the_truth_exact():
    full, half = _frame(1), _frame(2)
    np.testing.assert_array_equal(full.prim, half.prim)
    np.testing.assert_array_equal(full.z, half.z)
    leaf = full.prim > 2  # the wall's two triangles come first
    edge = np.zeros_like(leaf)  # pixels beside the other surface
    edge[:, 1:] |= leaf[:, 1:] != leaf[:, :-1]
    edge[:, :-1] |= leaf[:, 1:] != leaf[:, :-1]
    edge[1:] |= leaf[1:] != leaf[:-1]
    assert edge.sum() > 200
    g = lambda b: b.rgb.astype(float)  # noqa: E731
    gap = np.linalg.norm(g(full)[leaf].mean(0) - g(full)[~leaf].mean(0))
    assert gap > 30  # leaf and soil differ: mixed edges would show
    # an edge pixel keeps its own surface's colour (mixing the other side's, as a plain
    # upsampling does, costs half the gap on every pixel between two samples; far soil
    # texture finer than two pixels is the rest)
    err = np.linalg.norm(g(half) - g(full), axis=2)[edge]
    assert err.mean() < 0.2 * gap, (err.mean(), gap)  # measured: 0.14 guided, 0.34 plain
