"""The monitoring's learned segmenter: the network's shapes, a loss that learns, the centre-vote
decoding that splits touching plants, and the shipped model on a rendered frame of a seed it
was not trained on."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from agrihil.perception.monitoring.plantnet import (CROP, DecodeConfig, PlantNet, decode, loss,
                                                    net_input, targets)
from agrihil.perception.monitoring.plantnet_train import TrainConfig, batch, samples
from hil_tests.monitoring_scene import Disc, base_pose, scene

SIM_SOIL, SIM_CROP = 1, 3


def _disc_frame(discs: list[Disc]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    frame, inst = scene(base_pose(0.0), discs)
    labels = np.where(inst > 0, SIM_CROP, SIM_SOIL).astype(np.uint8)
    return frame.rgb, labels, inst


def test_forward_keeps_the_image_size_with_six_channels() -> None:
    net = PlantNet(width=4).eval()
    x, (h, w) = net_input(np.zeros((90, 122, 3), np.uint8))  # the network sees half size
    assert x.shape == (1, 3, 48, 64) and (h, w) == (45, 61)
    with torch.no_grad():
        assert net(torch.from_numpy(x)).shape == (1, 6, 48, 64)


def test_loss_decreases_over_three_steps_on_one_tiny_frame() -> None:
    torch.manual_seed(0)
    data = samples([_disc_frame([Disc(0.6, 0.0, 0.10, 0.3), Disc(0.6, 0.25, 0.08, 0.2)])])
    cfg = TrainConfig(batch=1, crop_px=48)
    net = PlantNet(width=4)
    opt = torch.optim.Adam(net.parameters(), lr=1e-2)
    x, sem, heat, off, on = batch(data, cfg, np.random.default_rng(0))
    values = []
    for _ in range(3):
        opt.zero_grad()
        value = loss(net(x), sem, heat, off, on)
        value.backward()
        opt.step()
        values.append(value.item())
    assert values[2] < values[1] < values[0]


def test_centre_votes_split_two_touching_plants() -> None:
    # two discs that touch: one colour blob, two plants; a perfect network output must decode
    # into two instances, each mostly one plant
    rgb, labels, inst = _disc_frame([Disc(0.6, -0.09, 0.10, 0.3), Disc(0.6, 0.09, 0.09, 0.3)])
    import cv2

    n_blobs, _ = cv2.connectedComponents((inst > 0).astype(np.uint8))
    assert n_blobs - 1 == 1
    t = targets(labels, inst)
    out = np.zeros((6,) + labels.shape, np.float32)
    out[0] = np.where(t.semantic == 0, 5.0, -5.0)
    out[1] = np.where(t.semantic == CROP, 5.0, -5.0)
    out[2] = -5.0
    out[3] = np.log(np.clip(t.heat, 1e-4, 1 - 1e-4) / (1 - np.clip(t.heat, 1e-4, 1 - 1e-4)))
    out[4:6] = t.offset
    sem, pred = decode(out, DecodeConfig())
    ids = [i for i in np.unique(pred) if i > 0]
    assert len(ids) == 2
    for true_id in (1, 2):
        got = pred[inst == true_id]
        assert np.bincount(got).max() > 0.95 * len(got)


@pytest.fixture(scope="module")
def rendered() -> tuple:
    from agrihil.sim.labelled_frames import labelled_frames

    (f,) = labelled_frames("strawberry", 3, [12.0], 0.5)  # the scenario's own seed: unseen
    return f


@pytest.mark.slow  # a World build, a render and the ONNX export: ~10–20 s
def test_shipped_model_finds_the_plants_of_an_unseen_rendered_frame(rendered) -> None:
    from agrihil.messages import CameraIntrinsics, RgbdFrame
    from agrihil.perception.monitoring.learned import LearnedSegmenter

    h, w = rendered.labels.shape
    k = CameraIntrinsics(w, h, 400.0, 400.0, (w - 1) / 2, (h - 1) / 2)
    frame = RgbdFrame(0, 0, "camera_optical", rendered.rgb, np.ones((h, w), np.float32), k)
    insts = LearnedSegmenter().segment(frame)
    pred = np.zeros(h * w, bool)
    for i in insts:
        pred[i.pixels] = True
    pred = pred.reshape(h, w)
    true = np.isin(rendered.labels, (3, 4))  # crop, weed
    iou = (pred & true).sum() / (pred | true).sum()
    assert iou > 0.6
    assert len(insts) >= 10


def test_trainer_writes_a_model_and_card_and_resumes_its_checkpoint(tmp_path) -> None:
    # frames already in the trainer's cache (two disc frames), so nothing is rendered
    import torch

    from hil_tests.field_fixtures import run_cli

    rgb, labels, inst = _disc_frame([Disc(0.6, 0.0, 0.10, 0.3), Disc(0.6, 0.25, 0.08, 0.2)])
    cache = tmp_path / "work" / "frames"
    cache.mkdir(parents=True)
    for name, n in (("strawberry_seed21_n2_scale0.5", 2), ("strawberry_seed3_n1_scale0.5", 1)):
        np.savez(cache / f"{name}.npz", rgb=np.stack([rgb] * n), labels=np.stack([labels] * n),
                 instances=np.stack([inst] * n))
    model = tmp_path / "m.pt"
    args = ["train", "plant-seg", "--out", str(tmp_path / "work"), "--model", str(model),
            "--scenarios", "strawberry", "--train-seeds", "21", "--frames", "2",
            "--eval-frames", "1", "--batch", "1", "--crop", "48", "--width", "4",
            "--no-progress"]
    r = run_cli(*args, "--steps", "1")
    assert r.exit_code == 0, r.output
    assert torch.load(tmp_path / "work" / "checkpoint.pt", weights_only=False)["step"] == 1
    r = run_cli(*args, "--steps", "2")
    assert r.exit_code == 0, r.output
    ck = torch.load(tmp_path / "work" / "checkpoint.pt", weights_only=False)
    assert ck["step"] == 2 and len(ck["losses"]) == 2  # resumed, not restarted
    meta = torch.load(model, weights_only=False)["meta"]
    assert meta["steps"] == 2 and set(meta["scores"]) == {"strawberry"}
    card = model.with_suffix(".md").read_text()
    assert "agrihil train plant-seg" in card and "| strawberry |" in card
