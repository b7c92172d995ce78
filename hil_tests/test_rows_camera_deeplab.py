"""Camera rows, learned front end (seed 000 §2.3): the DeepLabv3+ network's shape and loss,
the trainer's resume, and the shipped checkpoint segmenting a held-out CRBD image."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest
import torch

from agrihil.perception.rows_camera.deeplab import (DEFAULT_CHECKPOINT, DeepLabConfig,
                                                    DeepLabV3Plus, normalise, row_loss)
from agrihil.perception.rows_camera.rowdata import IGNORE, crbd_images, label_mask
from agrihil.perception.rows_camera.train import Sample, TrainConfig, epoch_indices, train

@pytest.fixture(autouse=True)
def one_thread():
    """One torch thread, as training and inference here run: two threads spinning on a busy
    2-core machine made a 3-step test take a minute and a half."""
    n = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(n)


TINY = DeepLabConfig(width=0.25, aspp_channels=16, shallow_channels=8, decoder_channels=16,
                     input_w=64, input_h=48)


def _tiny_sample(seed: int = 0) -> Sample:
    rng = np.random.default_rng(seed)
    rgb = rng.integers(60, 120, (48, 64, 3), dtype=np.uint8)
    lab = np.zeros((48, 64), np.uint8)
    for x in (16, 32, 48):
        cv2.line(rgb, (x, 47), (32 + (x - 32) // 3, 0), (40, 180, 40), 3)
        cv2.line(lab, (x, 47), (32 + (x - 32) // 3, 0), 1, 3)
    return Sample(f"tiny/{seed}", rgb, lab)


def test_deeplab_gives_two_class_logits_at_the_input_size():
    m = DeepLabV3Plus(TINY).eval()
    with torch.no_grad():
        y = m(torch.zeros(2, 3, 48, 64))
    assert y.shape == (2, 2, 48, 64)


def test_the_loss_falls_over_three_steps_on_one_image():
    torch.manual_seed(0)
    m = DeepLabV3Plus(TINY).train()
    s = _tiny_sample()
    x, y = normalise(s.rgb), torch.from_numpy(s.label[None].astype(np.int64))
    opt = torch.optim.Adam(m.parameters(), lr=1e-2)
    losses = []
    for _ in range(3):
        loss = row_loss(m(x), y)
        opt.zero_grad()
        loss.backward()
        opt.step()
        losses.append(loss.item())
    assert losses[2] < losses[0]


def test_ignored_pixels_do_not_count_in_the_loss():
    logits = torch.randn(1, 2, 8, 8)
    t = torch.zeros(1, 8, 8, dtype=torch.long)
    t[0, 2:4, 2:4] = 1
    spoilt = t.clone()
    spoilt[0, :, 6:] = IGNORE
    wrong = logits.clone()
    wrong[0, 1, :, 6:] += 50.0  # confident nonsense where nothing is labelled
    assert row_loss(wrong, spoilt).item() == pytest.approx(row_loss(logits, spoilt).item(),
                                                           rel=1e-5)


def test_an_interrupted_training_resumes_to_the_same_weights(tmp_path: Path):
    samples = [_tiny_sample(0), _tiny_sample(1)]
    cfg = TrainConfig(epochs=2, batch=2, model=TINY, seed=3)
    whole, hist = train(samples, cfg, tmp_path / "whole", resume=False)
    assert hist["epochs_done"] == 2

    def kill_in_second_epoch(i: int, n: int, loss: float) -> None:
        if i == 2:
            raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        train(samples, cfg, tmp_path / "cut", resume=False, progress=kill_in_second_epoch)
    resumed, hist2 = train(samples, cfg, tmp_path / "cut", resume=True)
    assert hist2["epochs_done"] == 2 and len(hist2["loss"]) == 2
    for (k, a), b in zip(whole.state_dict().items(), resumed.state_dict().values()):
        assert torch.equal(a, b), k


def test_the_split_holds_out_every_fourth_image_of_each_dataset(realdata: Path):
    from agrihil.perception.rows_camera.rowdata import all_images

    items = all_images(realdata)
    held = {(i.dataset, i.image.stem) for i in items if i.heldout}
    by = {ds: [i for i in items if i.dataset == ds] for ds in {i.dataset for i in items}}
    assert {ds: sum(i.heldout for i in v) for ds, v in by.items()} == {
        ds: len(v) // 4 for ds, v in by.items()}
    assert ("CRBD", "crop_row_005") in held and ("CRDLDv2_test_subset", "20") in held


def test_the_crbd_comb_is_drawn_where_the_ground_truth_puts_its_rows(realdata: Path):
    item = crbd_images(realdata)[0]
    gt = np.loadtxt(item.label)
    m = label_mask(item, 320, 240)
    y = 239
    c, d = gt[-1]
    xs = [160 + c + k * d for k in range(-3, 4) if 2 <= 160 + c + k * d < 318]
    assert xs and all(m[y, int(x)] == 1 for x in xs)
    mid = [160 + c + (k + 0.5) * d for k in range(-3, 3) if 0 <= 160 + c + (k + 0.5) * d < 320]
    assert all(m[y, int(x)] == 0 for x in mid)


def test_the_shipped_checkpoint_finds_the_rows_of_a_held_out_crbd_image(realdata: Path):
    from agrihil.perception.rows_camera.deeplab import DeepLabSegmenter

    assert DEFAULT_CHECKPOINT.stat().st_size <= 10 * 2**20
    item = next(i for i in crbd_images(realdata) if i.heldout)
    rgb = cv2.cvtColor(cv2.imread(str(item.image)), cv2.COLOR_BGR2RGB)
    mask = DeepLabSegmenter(runtime="torch")(rgb) > 0
    lab = label_mask(item, rgb.shape[1], rgb.shape[0])
    truth = lab == 1
    valid = lab != IGNORE
    near = cv2.dilate(truth.astype(np.uint8), np.ones((9, 9), np.uint8)) > 0  # ±4 px
    pred = mask & valid
    precision = (pred & near).sum() / max(pred.sum(), 1)
    found = cv2.dilate(pred.astype(np.uint8), np.ones((9, 9), np.uint8)) > 0
    recall = (truth & found).sum() / max(truth.sum(), 1)
    assert precision > 0.6 and recall > 0.6, (precision, recall)


def test_the_mirrored_view_makes_the_probability_mirror_symmetric(realdata: Path):
    """With ``flip`` the segmenter averages its view of the image and of its mirror, so a
    mirrored image gets the mirrored probability; a single view does not (the network is
    not symmetric), and the average is the mean of the two single views."""
    from agrihil.perception.rows_camera.deeplab import DeepLabSegmenter

    item = next(i for i in crbd_images(realdata) if i.heldout)
    rgb = cv2.cvtColor(cv2.imread(str(item.image)), cv2.COLOR_BGR2RGB)
    mirror = np.ascontiguousarray(rgb[:, ::-1])
    both, one = DeepLabSegmenter(runtime="torch"), DeepLabSegmenter(runtime="torch", flip=False)
    assert both.flip and not one.flip
    p, q = both.probability(rgb), both.probability(mirror)
    assert np.abs(q[:, ::-1] - p).max() < 1e-3
    a, b = one.probability(rgb), one.probability(mirror)[:, ::-1]
    assert np.abs(a - b).max() > 0.05
    assert np.abs(0.5 * (a + b) - p).max() < 1e-2  # resized before, not after, the mean


def test_a_warm_start_begins_from_the_given_checkpoints_weights(tmp_path: Path):
    from agrihil.perception.rows_camera.deeplab import load_model, save_checkpoint

    torch.manual_seed(7)
    start = tmp_path / "start.pt"
    save_checkpoint(start, DeepLabV3Plus(TINY), {"command": "made up"})
    # no time to train: the returned model is the one the run began with
    cfg = TrainConfig(epochs=1, batch=2, model=TINY, max_minutes=0.0, init=start)
    model, hist = train([_tiny_sample(0)], cfg, tmp_path / "work", resume=False)
    assert hist["epochs_done"] == 0
    want = load_model(start).state_dict()
    assert all(torch.equal(v, want[k]) for k, v in model.state_dict().items())


def test_onnx_runtime_segments_as_torch_does(realdata: Path):
    from agrihil.perception.rows_camera.deeplab import DeepLabSegmenter

    item = next(i for i in crbd_images(realdata) if i.heldout)
    rgb = cv2.cvtColor(cv2.imread(str(item.image)), cv2.COLOR_BGR2RGB)
    ort = DeepLabSegmenter(threads=1)  # the default: ONNX Runtime, installed with agrihil
    assert ort.runtime == "onnxruntime"
    p_ort, p_torch = ort.probability(rgb), DeepLabSegmenter(runtime="torch").probability(rgb)
    assert np.abs(p_ort - p_torch).max() < 1e-4
    assert (ort(rgb) > 0).sum() > 1000


def test_oversampling_draws_the_named_datasets_images_k_times_an_epoch(tmp_path: Path):
    rgb, lab = _tiny_sample().rgb, _tiny_sample().label
    names = ["CRBD/a", "CRDLDv2_test_subset/b", "CRDLDv1_rgbd_test_subset/c", "sim/d"]
    samples = [Sample(n, rgb, lab) for n in names]
    counts = np.bincount(epoch_indices(samples, {"CRDLD": 3}), minlength=4)
    assert counts.tolist() == [1, 3, 3, 1]
    # the loop draws from that pool: 8 draws at batch 2 are 4 steps an epoch, not 2
    steps = []
    train(samples, TrainConfig(epochs=1, batch=2, model=TINY, oversample={"CRDLD": 3}),
          tmp_path, resume=False, progress=lambda i, n, loss: steps.append(n))
    assert steps[-1] == 4


def test_crop_min_sets_how_far_the_augmentation_zooms_in():
    from agrihil.perception.rows_camera.train import augment

    lab = np.zeros((48, 64), np.uint8)
    lab[:, 30:34] = 1  # a 4-px row; a crop of side f widens it to 4 / f
    s = Sample("tiny/0", np.full((48, 64, 3), 90, np.uint8), lab)

    def widest(crop_min: float) -> float:
        rng = np.random.default_rng(0)
        return max(float(augment(s, rng, crop_min)[1].sum(1).mean()) for _ in range(40))

    assert widest(0.8) <= 4 / 0.8 + 0.5
    assert widest(0.5) > 6.5


def test_finer_strides_halve_the_feature_grids_and_keep_every_weight():
    from dataclasses import replace

    torch.manual_seed(0)
    seed = DeepLabV3Plus(TINY).eval()  # output stride 16, skip from stride 4 (seed 000)
    fine = DeepLabV3Plus(replace(TINY, output_stride=8, skip_stride=2)).eval()
    fine.load_state_dict(seed.state_dict())  # strict: a checkpoint warm-starts either
    x = torch.randn(1, 3, 48, 64)
    with torch.no_grad():
        (s4, d16), (s2, d8) = seed.backbone(x), fine.backbone(x)
        assert fine(x).shape == (1, 2, 48, 64)
    assert s4.shape[2:] == (12, 16) and d16.shape[2:] == (3, 4)
    assert s2.shape[2:] == (24, 32) and d8.shape[2:] == (6, 8)
    with pytest.raises(ValueError, match="output stride 4"):
        DeepLabV3Plus(replace(TINY, output_stride=4))


def test_training_can_be_limited_to_the_named_real_datasets(realdata: Path):
    from agrihil.commands.train_rowseg import _real

    got = _real(realdata, (64, 48), False, 3, ["CRDLDv1"])
    assert [s.name.split("/")[0] for s in got] == ["CRDLDv1_rgbd_test_subset"] * 3
    assert got[0].rgb.shape == (48, 64, 3)


def test_a_warm_start_chain_keeps_every_command_that_rebuilds_it():
    from agrihil.commands.train_rowseg import rebuild_chain

    first = rebuild_chain(None, "train A")
    second = rebuild_chain({"command": "train A", "rebuild": first}, "train B --init A.pt")
    third = rebuild_chain({"command": "train B --init A.pt", "rebuild": second},
                          "train C --init B.pt")
    assert third == ["train A", "train B --init A.pt", "train C --init B.pt"]
    # a checkpoint from before the chain was kept names its own command and its init's
    old = {"command": "train D --init C.pt", "init_command": "train C --init B.pt"}
    assert rebuild_chain(old, "train E")[-3:] == ["train C --init B.pt",
                                                   "train D --init C.pt", "train E"]


def test_a_thickened_label_widens_the_line_and_keeps_the_ignored_pixels():
    from agrihil.perception.rows_camera.rowdata import thicken

    lab = np.zeros((20, 30), np.uint8)
    lab[:15, 10] = 1  # a 1-px row that ends at image row 14
    lab[:5] = IGNORE
    out = thicken(lab, 3)
    assert out[10].tolist().count(1) == 3 and out[10, 9] == out[10, 11] == 1
    assert (out[:5] == IGNORE).all()  # an ignored pixel stays ignored beside a line
    assert out[10, 13] == 0 and (thicken(lab, 1) == lab).all()
    # widened along the image row only, where the line stage averages: a square dilation
    # would also lengthen the row and thicken a near-horizontal one across image rows
    assert (out[:, 10] == lab[:, 10]).all()


def test_the_trainer_fits_the_thickened_label_with_the_weighted_loss(tmp_path: Path,
                                                                      monkeypatch):
    import agrihil.perception.rows_camera.train as tr

    seen = []

    def spy(logits, target, ce_weight=0.5, ignore=255, pos_weight=1.0):
        seen.append(((target == 1).float().mean().item(), ce_weight, pos_weight))
        return row_loss(logits, target, ce_weight, ignore, pos_weight)

    monkeypatch.setattr(tr, "row_loss", spy)
    s = _tiny_sample()  # 3-px lines
    for px in (0, 7):
        train([s], TrainConfig(epochs=1, batch=1, model=TINY, label_px=px, ce_weight=1.0,
                               pos_weight=4.0), tmp_path / str(px), resume=False)
    (thin, ce, pw), (thick, _, _) = seen
    assert (ce, pw) == (1.0, 4.0)
    assert thick > 1.8 * thin  # 3 px → 7 px (a crop-and-resize keeps the ratio)


def test_the_centre_line_class_weight_scales_its_cross_entropy():
    import torch.nn.functional as F

    torch.manual_seed(0)
    logits = torch.randn(1, 2, 8, 8)
    t = torch.zeros(1, 8, 8, dtype=torch.long)
    t[0, :, 3] = 1
    dice = row_loss(logits, t, ce_weight=0.0).item()
    ce = F.cross_entropy(logits, t, weight=torch.tensor([1.0, 5.0])).item()
    assert row_loss(logits, t, 1.0, pos_weight=5.0).item() == pytest.approx(dice + ce, rel=1e-5)
    assert row_loss(logits, t, 1.0, pos_weight=5.0).item() != pytest.approx(
        row_loss(logits, t, 1.0).item(), rel=1e-3)


def test_the_train_command_builds_the_asked_aspp_and_writes_the_target_and_loss_on_the_card(
        realdata: Path, tmp_path: Path):
    from typer.testing import CliRunner

    from agrihil.cli import app
    from agrihil.perception.rows_camera.deeplab import load_model

    out = tmp_path / "c.pt"
    args = ["train", "row-seg", "--data", str(realdata), "--out", str(out), "--work",
            str(tmp_path / "w"), "--input", "64x48", "--sim-frames", "0", "--limit", "1",
            "--max-minutes", "0", "--fresh"]  # no time to train: the network as built
    r = CliRunner().invoke(app, [*args, "--aspp-channels", "16", "--label-px", "3",
                                 "--ce-weight", "1.0", "--pos-weight", "5"])
    assert r.exit_code == 0, r.output
    assert load_model(out).aspp.project[0].out_channels == 16
    card = out.with_suffix(".md").read_text()
    assert "1.0 × cross-entropy" in card and "class weight 5.0" in card
    assert "widened to 3 px" in card
    r = CliRunner().invoke(app, [*args, "--pos-weight", "0"])
    assert "--pos-weight 0" in str(r.exception)  # a UserError: one line, exit 2 from agrihil
