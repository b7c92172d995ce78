"""The shading pass is split into rectangles that run cheaper programs where they give the
same colour (issue 14's speed work): shadow taps only where they can reach a caster, the
sky's colour alone at the top of each column strip where only sky shows. The image must be
the one the full program draws everywhere, and the rectangles must tile the image once."""

from __future__ import annotations

import numpy as np
import pytest

from agrihil.sim import raster
from agrihil.sim.raster import Rasteriser, _below, _skyline, _split

from hil_tests.test_sim_camera_shadow_clear import _draw, _rasteriser

MOVES = ((4.0, 1.0), (6.0, -1.0))  # the box caster, two frames


def _full_program_frames(monkeypatch: pytest.MonkeyPatch) -> list[np.ndarray]:
    """The frames with taps on every pixel and no sky-only strips."""
    with monkeypatch.context() as m:
        m.setattr(Rasteriser, "_tapped_pixels", lambda self, *a: [(0, 0, *self.shaded.size)])
        m.setattr(raster, "_skyline", lambda solid: (np.array([0, solid.shape[1]]), np.zeros(1, int)))
        r = _rasteriser()
        frames = [_draw(r, xy) for xy in MOVES]
        r.release()
    return frames


def test_the_split_shading_draws_the_full_programs_image(monkeypatch: pytest.MonkeyPatch):
    want = _full_program_frames(monkeypatch)
    r = _rasteriser()
    W, H = r.shaded.size
    tapped: list = []
    real = Rasteriser._tapped_pixels

    def spy(self, *a):  # noqa: ANN001, ANN202
        rects = real(self, *a)
        tapped.extend(rects)
        return rects

    monkeypatch.setattr(Rasteriser, "_tapped_pixels", spy)
    got = [_draw(r, xy) for xy in MOVES]
    assert r._skyline is not None
    sky_rows = r._skyline[1]
    r.release()
    inside, _ = _split(tapped, W, H)  # the pixels tapped in either frame
    area = sum((x1 - x0) * (y1 - y0) for x0, y0, x1, y1 in inside)
    assert 0 < area < 0.7 * W * H, area  # the tapped and the untapped program both drew
    assert 0 < sky_rows.min() and sky_rows.max() < H  # and the sky's
    for a, b in zip(got, want):
        np.testing.assert_array_equal(a, b)


def test_the_rectangles_tile_the_image_once():
    rng = np.random.default_rng(1)
    for _ in range(300):
        W, H = (int(v) for v in rng.integers(1, 40, 2))
        rects = []
        for _ in range(int(rng.integers(0, 4))):
            x0, x1 = sorted(int(v) for v in rng.integers(0, W + 1, 2))
            y0, y1 = sorted(int(v) for v in rng.integers(0, H + 1, 2))
            if x0 < x1 and y0 < y1:
                rects.append((x0, y0, x1, y1))
        want = np.zeros((H, W), bool)
        for x0, y0, x1, y1 in rects:
            want[y0:y1, x0:x1] = True
        solid = rng.random((H, W)) < rng.random() * 0.2
        solid[rng.integers(0, H):] |= rng.random() < 0.5  # a horizon
        edges, tops = _skyline(solid, strips=3)
        sky = np.zeros((H, W), bool)
        for k in range(len(tops)):
            sky[:tops[k], edges[k]:edges[k + 1]] = True
        assert not (sky & solid).any()
        inside, outside = _split(rects, W, H)
        count = np.zeros((H, W), int)
        got = np.zeros((H, W), bool)
        got_sky = np.zeros((H, W), bool)
        for x0, y0, x1, y1 in _below(inside, edges, tops):
            count[y0:y1, x0:x1] += 1
            got[y0:y1, x0:x1] = True
        for x0, y0, x1, y1 in _below(outside, edges, tops):
            count[y0:y1, x0:x1] += 1
        for x0, y0, x1, y1 in _below([(0, 0, W, H)], edges, np.zeros_like(tops), tops):
            count[y0:y1, x0:x1] += 1
            got_sky[y0:y1, x0:x1] = True
        assert (count == 1).all(), rects
        assert (got == (want & ~sky)).all() and (got_sky == sky).all(), rects
