"""`agrihil rows images`: the `.tmg` (CRBD) and `.json` (lines) writers' exact formats, and a
bad image skipped with one line and counted."""

from __future__ import annotations

import json
import re
import sys

import cv2
import numpy as np
import pytest

from agrihil import cli
from agrihil.perception.rows_camera.formats import crbd_matrix, write_tmg
from agrihil.perception.rows_camera.lines import LineConfig, fit

ROW_X = (80, 160, 240)


def _field(w: int = 320, h: int = 240) -> np.ndarray:
    """Soil with three rows of green plants (BGR), a gap in the middle row."""
    img = np.full((h, w, 3), (60, 90, 120), np.uint8)
    for x in ROW_X:
        for y in range(6, h, 14):
            if x == 160 and 100 < y < 140:
                continue  # missing plants
            cv2.circle(img, (x * w // 320, y), max(2, w // 80), (40, 170, 60), -1)
    return img


def _run(argv, monkeypatch, capsys) -> tuple[int, str, str]:
    monkeypatch.setattr(sys, "argv", ["agrihil", *argv])
    with pytest.raises(SystemExit) as exc:
        cli.main()
        sys.exit(0)
    out, err = capsys.readouterr()
    return exc.value.code or 0, out, err


def _vertical(x: float, h: int = 240) -> object:
    px = np.array([(x + k, y) for y in range(h) for k in (-1, 0, 1)])
    return fit(px, LineConfig(), 0.0)


def test_tmg_is_crbds_result_format_byte_for_byte(tmp_path):
    # three vertical rows on a 640 × 480 image land at half their x on 320 × 240
    u = crbd_matrix([_vertical(x, 480) for x in (200, 320, 440)], 640, 480)
    assert u.shape == (240, 3) and np.allclose(u, [100, 160, 220])
    p = tmp_path / "a.tmg"
    write_tmg(p, u)
    text = p.read_bytes().decode()
    lines = text.split("\n")
    assert len(lines) == 241 and lines[-1] == ""  # 240 lines, each LF-terminated
    assert lines[0] == "100.000000\t160.000000\t220.000000\t"  # as the authors' .tmg files
    assert all(re.fullmatch(r"(-?\d+\.\d{6}\t){3}", ln) for ln in lines[:-1])


def test_tmg_fills_a_missing_neighbour_one_spacing_out():
    u = crbd_matrix([_vertical(x) for x in (160, 200)], 320, 240)
    assert np.allclose(u, [120, 160, 200])


def test_rows_images_writes_both_formats_and_skips_a_bad_image(tmp_path, monkeypatch, capsys):
    src = tmp_path / "in"
    src.mkdir()
    cv2.imwrite(str(src / "a.png"), _field())
    cv2.imwrite(str(src / "b.jpg"), _field(640, 240))  # another size
    (src / "broken.jpg").write_bytes(b"not a jpeg")
    (src / "notes.txt").write_text("ignored")
    rc, out, err = _run(["rows", "images", str(src), "--out", str(tmp_path / "lines"),
                         "--format", "lines"], monkeypatch, capsys)
    assert rc == 0
    assert [ln for ln in err.splitlines() if ln.strip()] == [
        f"skipped {src / 'broken.jpg'}: not a readable image"]
    assert out.strip().endswith("; 1 skipped") and out.startswith("2 images,")
    doc = json.loads((tmp_path / "lines" / "b.json").read_text())
    assert list(doc) == ["width", "height", "rows"] and (doc["width"], doc["height"]) == (640, 240)
    assert [list(r) for r in doc["rows"]] == [["id", "points"]] * len(doc["rows"])
    assert [r["id"] for r in doc["rows"]] == list(range(len(doc["rows"])))
    bottoms = []
    for r in doc["rows"]:
        pts = np.array(r["points"])
        assert pts.shape[1] == 2 and np.all(np.diff(pts[:, 1]) > 0)  # top to bottom
        bottoms.append(pts[-1, 0])
    assert np.allclose(sorted(bottoms), [2 * x for x in ROW_X], atol=4)  # the image's own pixels
    rc, out, _ = _run(["rows", "images", str(src), "--out", str(tmp_path / "tmg"),
                       "--format", "crbd"], monkeypatch, capsys)
    assert rc == 0 and sorted(p.name for p in (tmp_path / "tmg").iterdir()) == ["a.tmg", "b.tmg"]
    u = np.loadtxt(tmp_path / "tmg" / "b.tmg")
    assert u.shape == (240, 3) and np.allclose(u[-1], ROW_X, atol=3)


def test_rows_images_with_no_readable_image_exits_2(tmp_path, monkeypatch, capsys):
    (tmp_path / "x.png").write_bytes(b"")
    rc, _, err = _run(["rows", "images", str(tmp_path), "--out", str(tmp_path / "o")],
                      monkeypatch, capsys)
    assert rc == 2 and "none of the 1 images could be read" in err.splitlines()[-1]
