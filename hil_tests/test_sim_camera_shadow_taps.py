"""Only the pixels whose shadow taps can reach a caster read the sun's shadow map; the rest
run the shading without it (issue 14's speed work). The image must be the one with taps on
every pixel, and the rectangles the shading is split into must tile the image once."""

from __future__ import annotations

import numpy as np
import pytest

from agrihil.sim.raster import Rasteriser, _split

from hil_tests.test_sim_camera_shadow_clear import _draw, _rasteriser


def test_the_untapped_pixels_shade_as_with_taps(monkeypatch: pytest.MonkeyPatch):
    r = _rasteriser()
    W, H = r.shaded.size
    tapped: list = []
    real = Rasteriser._tapped_pixels

    def spy(self, *a):  # noqa: ANN001, ANN202
        rects = real(self, *a)
        tapped.extend(rects)
        return rects

    monkeypatch.setattr(Rasteriser, "_tapped_pixels", spy)
    frames = [_draw(r, xy) for xy in ((4.0, 1.0), (6.0, -1.0))]
    inside, _ = _split(tapped, W, H)  # the pixels tapped in either frame
    area = sum((x1 - x0) * (y1 - y0) for x0, y0, x1, y1 in inside)
    assert 0 < area < 0.7 * W * H, area  # both programs drew a part of the image
    monkeypatch.setattr(Rasteriser, "_tapped_pixels", lambda self, *a: [(0, 0, W, H)])
    everywhere = _rasteriser()
    for xy, frame in zip(((4.0, 1.0), (6.0, -1.0)), frames):
        np.testing.assert_array_equal(frame, _draw(everywhere, xy))
    r.release()
    everywhere.release()


def test_split_tiles_the_image_once():
    rng = np.random.default_rng(1)
    for _ in range(300):
        W, H = (int(v) for v in rng.integers(1, 30, 2))
        rects = []
        for _ in range(int(rng.integers(0, 4))):
            x0, x1 = sorted(int(v) for v in rng.integers(0, W + 1, 2))
            y0, y1 = sorted(int(v) for v in rng.integers(0, H + 1, 2))
            if x0 < x1 and y0 < y1:
                rects.append((x0, y0, x1, y1))
        want = np.zeros((H, W), bool)
        for x0, y0, x1, y1 in rects:
            want[y0:y1, x0:x1] = True
        inside, outside = _split(rects, W, H)
        count = np.zeros((H, W), int)
        got = np.zeros((H, W), bool)
        for x0, y0, x1, y1 in inside:
            count[y0:y1, x0:x1] += 1
            got[y0:y1, x0:x1] = True
        for x0, y0, x1, y1 in outside:
            count[y0:y1, x0:x1] += 1
        assert (count == 1).all() and (got == want).all(), rects
