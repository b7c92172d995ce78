"""The stereo model's compiled per-pixel pass (``stereo_kernels.measure_pixels``, written as
one branch-free flat loop so that it vectorises: issue 14's speed work) gives the numpy
formulation of the model bit for bit, on a frame holding every case that makes a pixel
invalid: sky (inf), no hit (0), NaN, unseen by one imager, too far, too near, a disparity of
exactly the smallest valid one, a cost over the threshold, a dropout."""

from __future__ import annotations

import math
from statistics import NormalDist

import numpy as np
import pytest

from agrihil.sim.stereo import StereoModel


def _numpy_measure(m: StereoModel, z: np.ndarray, seen: np.ndarray, contrast: np.ndarray,
                   normals: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The model as numpy steps (the formulation before the compiled pass)."""
    f32 = np.float32
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
        d = f32(m.fb) / z.astype(f32, copy=False)
        cost = m.cost(contrast)
        cost += normals[0] * f32(12.0)
        np.clip(cost, 0, 255, out=cost)
        sig = cost * f32(2.0 * m.sigma_px / 255.0)
        sig += f32(m.sigma_px)
        sig *= normals[1]
        d += sig
        if m.step_px > 0:
            d *= f32(1 / m.step_px)
            np.round(d, out=d)
            d *= f32(m.step_px)
        depth = f32(m.fb) / d
        fin = math.isfinite(m.max_depth_m)
        min_d = max(m.step_px, m.fb / m.max_depth_m if fin else 0.0)
        bad = d < f32(min_d)
        bad |= depth < f32(m.min_depth_m)
        bad |= cost > f32(m.confidence_threshold)
        bad |= ~seen
        if fin:
            bad |= depth > f32(m.max_depth_m)
        if m.hole_ratio > 0:
            bad |= normals[2] > f32(NormalDist().inv_cdf(1.0 - m.hole_ratio))
    depth[bad] = np.nan
    conf = cost.astype(np.uint8)
    conf[~(z > 0) | ~np.isfinite(z)] = 255
    return depth, conf


def _frame(rng: np.random.Generator, H: int = 61, W: int = 97) -> tuple[np.ndarray, ...]:
    z = (rng.random((H, W)) * 40).astype(np.float32)  # beyond a 20 m range too
    z[:8] = np.inf  # sky
    z[10, :30] = 0.0  # no hit
    z[12, :5] = np.nan
    z[14, :40] = 0.1  # nearer than the minimum depth
    z[16:24] = rng.uniform(150, 600, (8, W))  # far: disparities of one step, on the bound
    seen = rng.random((H, W)) > 0.1
    contrast = (rng.random((H, W)) * 0.08).astype(np.float32)  # textureless: costs over 200
    normals = rng.standard_normal((3, H, W), dtype=np.float32)
    return z, seen, contrast, normals


@pytest.mark.parametrize("step,max_depth,holes", [(0.125, 20.0, 0.02), (0.125, math.inf, 0.0),
                                                  (0.0, math.inf, 0.0), (1.0, 8.0, 0.3)])
def test_the_compiled_stereo_pass_gives_the_numpy_models_depth_and_confidence_bit_for_bit(
        step: float, max_depth: float, holes: float):
    m = StereoModel(320.0 / math.tan(math.radians(34.5)), 0.075, 0.1, step, 0.2, max_depth,
                    200, holes)
    z, seen, contrast, normals = _frame(np.random.default_rng(int(step * 8) + 3))
    depth, conf = m.measure(z, seen, contrast, normals)
    want_depth, want_conf = _numpy_measure(m, z, seen, contrast, normals)
    assert np.isnan(want_depth).mean() > 0.05 and np.isfinite(want_depth).mean() > 0.05  # both kinds
    np.testing.assert_array_equal(depth.view(np.uint32), want_depth.view(np.uint32))
    np.testing.assert_array_equal(conf, want_conf)
