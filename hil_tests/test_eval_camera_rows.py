"""`agrihil eval camera-rows`: CRBD's CRDA port against the dataset README's TMGEM figure,
seed 000's line measures on hand-made labels, and the command on a small real-data folder."""

from __future__ import annotations

import json
import sys
from pathlib import Path

import cv2
import numpy as np
import pytest

from agrihil import cli
from agrihil.perception.rows_camera.lines import LineConfig, fit
from agrihil.perception.rows_camera.scoring import LineScores, crda, label_rows

ROOT = Path(__file__).resolve().parents[1]
REAL = ROOT.parent / "shared" / "realdata"
CRBD = REAL / "CRBD"
needs_real = pytest.mark.skipif(not CRBD.is_dir(), reason="no ../shared/realdata")


def test_crda_is_one_for_the_comb_itself_and_falls_off_within_ten_percent():
    n = 200
    gt = np.column_stack([np.full(n, 5.0), np.full(n, 40.0)])  # rows at 125, 165, 205, ...
    u = np.tile([125.0, 165.0, 205.0], (240, 1))
    assert crda(u, gt) == pytest.approx(1.0)
    assert crda(u + 40.0, gt) == pytest.approx(1.0)  # any three adjacent rows (the shift s)
    assert crda(u + 2.0, gt) == pytest.approx(1 - (2 / 4) ** 2)  # σ·d = 4 px
    assert crda(u + 4.0, gt) == 0.0


@needs_real
def test_crda_port_gives_the_readmes_tmgem_figure_on_the_development_split():
    """The README's Python port of CRDA.m gives TMGEM 0.750 on these 188 images."""
    scores = [crda(np.loadtxt(p), np.loadtxt(CRBD / "gt" / f"{p.stem}.crp"))
              for p in sorted((CRBD / "tmgem_results").glob("*.tmg"))]
    assert len(scores) == 188 and np.mean(scores) == pytest.approx(0.750, abs=0.0005)


def _label(xs_bottom: list[float], lean: float = 0.0, size: int = 512) -> np.ndarray:
    lab = np.zeros((size, size), np.uint8)
    for x in xs_bottom:
        cv2.line(lab, (int(x - lean * size), 0), (int(x), size - 1), 255, 6)
    return lab


def _row(x_bottom: float, lean: float, size: int = 512) -> object:
    ys = np.arange(size)
    px = np.column_stack([np.round(x_bottom - lean * (size - 1 - ys)), ys]).astype(int)
    return fit(px, LineConfig(), 0.0)


def test_line_fitting_accuracy_counts_mpe_and_angle_as_seed_000():
    labels = label_rows(_label([100, 250, 400], lean=0.1))
    assert len(labels) == 3 and all(abs(l.a - 0.1) < 0.01 for l in labels)
    s = LineScores()
    rows = [_row(100, 0.1), _row(262, 0.1),  # 12 px off: still correct (< 14 px)
            _row(400, 0.2),  # 5.7° off: wrong
            _row(405, 0.2)]  # a second line on the same row: a false positive
    s.add("a", rows, labels, 1.0)
    f = s.figures()
    assert f["line_fitting_accuracy_pct"] == pytest.approx(200 / 3)
    assert f["fp_count"] == 1 and f["frag_count"] == 1 and f["avg_lines_count"] == 4
    assert f["angle_error_max_deg"] == pytest.approx(np.degrees(np.arctan(0.2) - np.arctan(0.1)),
                                                     abs=0.3)


def _small_real_folder(tmp_path: Path, names: list[str]) -> Path:
    """Two CRBD images and one CRDLDv2 image, linked into a realdata-shaped folder."""
    data = tmp_path / "realdata"
    for sub in ("images", "gt", "tmgem_results"):
        (data / "CRBD" / sub).mkdir(parents=True)
    cls = []
    for n in names:
        img = next((CRBD / "images").glob(f"{n}.*"))
        (data / "CRBD" / "images" / img.name).symlink_to(img)
        for sub, ext in (("gt", "crp"), ("tmgem_results", "tmg")):
            (data / "CRBD" / sub / f"{n}.{ext}").symlink_to(CRBD / sub / f"{n}.{ext}")
        cls.append(next(l for l in (CRBD / "imageClassification.txt").read_text().splitlines()
                        if l.startswith(n)))
    (data / "CRBD" / "imageClassification.txt").write_text("\n".join(cls) + "\n")
    src = REAL / "CRDLDv2_test_subset"
    for sub in ("image", "label"):
        (data / "CRDLDv2_test_subset" / sub).mkdir(parents=True)
        (data / "CRDLDv2_test_subset" / sub / "0.jpg").symlink_to(src / sub / "0.jpg")
    return data


@needs_real
def test_eval_camera_rows_on_a_small_real_folder(tmp_path, monkeypatch, capsys):
    names = ["crop_row_001", "crop_row_004"]
    data = _small_real_folder(tmp_path, names)
    # --split all: two images are too few for a held-out one (every 4th)
    monkeypatch.setattr(sys, "argv", ["agrihil", "eval", "camera-rows", "--data", str(data),
                                      "--sim-frames", "0", "--split", "all", "--json",
                                      "--overlays", str(tmp_path / "ov"), "--worst", "1"])
    with pytest.raises(SystemExit) as exc:
        cli.main()
        sys.exit(0)
    assert not exc.value.code
    doc = json.loads(capsys.readouterr().out)
    f = doc["figures"]
    assert doc["command"] == "eval camera-rows" and f["crbd_images_count"] == 2
    tm = [crda(np.loadtxt(CRBD / "tmgem_results" / f"{n}.tmg"),
               np.loadtxt(CRBD / "gt" / f"{n}.crp")) for n in names]
    assert f["crbd_tmgem_crda_mean_ratio"] == pytest.approx(np.mean(tm))
    assert 0.0 <= f["crbd_crda_mean_ratio"] <= 1.0 and f["crdld_images_count"] == 1
    assert f["crdld_avg_labelled_lines_count"] >= 3
    assert sorted(p.name.split("_")[0] for p in (tmp_path / "ov").iterdir()) == ["crbd", "crdld"]


@needs_real
def test_an_empty_held_out_split_is_one_error_line_not_nan_figures(tmp_path, monkeypatch, capsys):
    # two images hold out none (every 4th is held out): the default --split heldout has nothing
    # to score, and said so only as NaN figures beside a numpy warning
    data = _small_real_folder(tmp_path, ["crop_row_001", "crop_row_004"])
    monkeypatch.setattr(sys, "argv", ["agrihil", "eval", "camera-rows", "--data", str(data),
                                      "--only", "crbd", "--json"])
    with pytest.raises(SystemExit) as exc:
        cli.main()
    out, err = capsys.readouterr()
    assert exc.value.code == 2 and out == ""
    assert len(err.strip().splitlines()) == 1 and "heldout split" in err and "--split all" in err


def test_eval_camera_rows_without_real_data_says_so_in_one_line(tmp_path, monkeypatch, capsys):
    monkeypatch.setattr(sys, "argv", ["agrihil", "eval", "camera-rows", "--data",
                                      str(tmp_path / "none"), "--only", "crbd", "--json"])
    with pytest.raises(SystemExit) as exc:
        cli.main()
        sys.exit(0)
    out, err = capsys.readouterr()
    assert not exc.value.code and json.loads(out)["inputs"]["parts"] == []
    assert err.strip().splitlines() == [
        f"real data: not found at {tmp_path / 'none'} (CRBD, CRDLD); crbd skipped — pass --data DIR"]


@needs_real
def test_the_oracle_scores_the_labels_through_the_line_stage(tmp_path, monkeypatch, capsys):
    # a perfect mask: what is left of 100 % / CRDA 1 is the line stage's and the measures' loss
    data = _small_real_folder(tmp_path, ["crop_row_001", "crop_row_004"])
    monkeypatch.setattr(sys, "argv", ["agrihil", "eval", "camera-rows", "--data", str(data),
                                      "--method", "deeplab", "--oracle", "--split", "all",
                                      "--json"])
    with pytest.raises(SystemExit) as exc:
        cli.main()
        sys.exit(0)
    assert not exc.value.code
    doc = json.loads(capsys.readouterr().out)
    f = doc["figures"]
    assert doc["inputs"]["oracle"] and doc["inputs"]["parts"] == ["crbd", "crdld"]
    assert f["crdld_line_fitting_accuracy_pct"] == 100.0 and f["crdld_fp_count"] == 0
    assert f["crbd_crda_mean_ratio"] > 0.9, f["crbd_crda_mean_ratio"]


def _eval_json(argv: list[str], monkeypatch, capsys) -> tuple[int, dict | None, str]:
    monkeypatch.setattr(sys, "argv", ["agrihil", "eval", "camera-rows", *argv])
    with pytest.raises(SystemExit) as exc:
        cli.main()
        sys.exit(0)
    out, err = capsys.readouterr()
    return exc.value.code or 0, json.loads(out) if out.strip() else None, err


@needs_real
def test_a_checkpoint_given_is_the_one_scored(tmp_path, monkeypatch, capsys):
    # the shipped weights under another name against weights never trained, on the same
    # architecture: were --checkpoint ignored, both would score as the shipped ones
    import shutil

    import torch

    from agrihil.perception.rows_camera.deeplab import (
        DEFAULT_CHECKPOINT, DeepLabV3Plus, load_model, save_checkpoint,
    )

    data = _small_real_folder(tmp_path, ["crop_row_001"])
    copy = tmp_path / "copy.pt"
    shutil.copy(DEFAULT_CHECKPOINT, copy)
    torch.manual_seed(0)
    untrained = tmp_path / "untrained.pt"
    save_checkpoint(untrained, DeepLabV3Plus(load_model(DEFAULT_CHECKPOINT).cfg), {})
    base = ["--data", str(data), "--method", "deeplab", "--only", "crbd", "--split", "all",
            "--json"]
    figs = {}
    for ck in (copy, untrained):
        code, doc, _ = _eval_json(base + ["--checkpoint", str(ck)], monkeypatch, capsys)
        assert code == 0 and doc is not None and doc["inputs"]["checkpoint"] == str(ck)
        figs[ck.stem] = doc["figures"]["crbd_crda_mean_ratio"]
    assert figs["copy"] > 0.3 and figs["untrained"] != figs["copy"], figs


def test_a_checkpoint_needs_deeplab_and_a_file(tmp_path, monkeypatch, capsys):
    for argv, words in ((["--checkpoint", str(tmp_path / "none.pt"), "--method", "deeplab"],
                         "no such file"),
                        (["--checkpoint", str(tmp_path / "none.pt")], "only with --method")):
        code, doc, err = _eval_json(["--data", str(tmp_path), *argv], monkeypatch, capsys)
        assert code == 2 and doc is None
        assert len(err.strip().splitlines()) == 1 and words in err, err
