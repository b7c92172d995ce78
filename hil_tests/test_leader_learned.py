"""The project's own learned leader detector: output decoding, the shipped model on a
simulated frame, and the trainer (resume, the CLI on two images)."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

torch = pytest.importorskip("torch")

from agrihil.config import LeaderConfig  # noqa: E402
from agrihil.perception.leader import train_window as tw  # noqa: E402
from agrihil.perception.leader.component import make_detector  # noqa: E402
from agrihil.perception.leader.detector import box_iou  # noqa: E402
from agrihil.perception.leader.window_net import STRIDE, WindowNet, decode  # noqa: E402


def _logit(p: float) -> float:
    return math.log(p / (1 - p))


def test_decode_reads_peaks_sizes_and_offsets_off_a_synthetic_map() -> None:
    C, h, w = 2, 20, 32
    out = np.full((5 * C, h, w), 0.0, np.float32)
    out[:C] = _logit(0.01)
    out[0, 5, 10] = _logit(0.9)   # a window: 3 × 2 cells, centre offset (+0.25, −0.25)
    out[0, 5, 11] = _logit(0.6)   # its neighbour: not a local maximum
    out[C + 0:C + 2, 5, 10] = math.log(3.0), math.log(2.0)
    out[3 * C + 0:3 * C + 2, 5, 10] = 0.25, -0.25
    out[1, 12, 20] = _logit(0.7)  # a tractor, 4 × 4 cells, no offset
    out[C + 2:C + 4, 12, 20] = math.log(4.0)
    out[0, 18, 2] = _logit(0.2)   # under the threshold
    boxes = decode(out, C, 0.3, scale_u=2.0, scale_v=1.0)
    assert [(b.cls, round(b.score, 3)) for b in boxes] == [(0, 0.9), (1, 0.7)]
    win, trac = boxes
    cx, cy = (10.75 * STRIDE, 5.25 * STRIDE)
    np.testing.assert_allclose([win.u0, win.v0, win.u1, win.v1],
                               [(cx - 12) * 2, cy - 8, (cx + 12) * 2, cy + 8], atol=1e-4)
    np.testing.assert_allclose([trac.u0, trac.v0, trac.u1, trac.v1],
                               [(164 - 16) * 2, 100 - 16, (164 + 16) * 2, 100 + 16], atol=1e-4)


def test_the_mirrored_average_cancels_a_networks_own_left_right_bias() -> None:
    from agrihil.perception.leader.window_net import mirror_average

    C, h, w, bias = 2, 20, 32, -0.3  # the network puts every box 0.3 cells left of the truth
    true_cx = 10.6 * STRIDE  # a window at x = 84.8 input px, 2 × 1 cells

    def seen(cx: float) -> np.ndarray:  # the map of a frame whose window is centred at cx
        out = np.full((5 * C, h, w), _logit(0.01), np.float32)
        x = int(cx / STRIDE + bias)
        out[0, 5, x] = _logit(0.9)
        out[C:C + 2, 5, x] = math.log(2.0), 0.0
        out[3 * C, 5, x] = cx / STRIDE + bias - x - 0.5
        return out

    plain = decode(seen(true_cx), C, 0.3)[0]
    assert (plain.u0 + plain.u1) / 2 == pytest.approx(true_cx + bias * STRIDE, abs=1e-4)
    avg = mirror_average(seen(true_cx), seen(w * STRIDE - true_cx), C)
    win = decode(avg, C, 0.3)[0]
    assert (win.u0 + win.u1) / 2 == pytest.approx(true_cx, abs=1e-4)
    assert win.u1 - win.u0 == pytest.approx(2 * STRIDE, abs=1e-4) and win.score == pytest.approx(0.9)


def test_training_targets_decode_back_to_their_boxes() -> None:
    boxes = np.array([[0, 101.0, 40.0, 131.0, 62.0], [1, 80.0, 30.0, 150.0, 110.0]], np.float32)
    heat, reg, _ = tw.targets(boxes, 2)
    out = np.concatenate([np.log(np.clip(heat, 1e-6, 1 - 1e-6) / np.clip(1 - heat, 1e-6, 1)), reg])
    got = decode(out, 2, 0.99)
    assert sorted(b.cls for b in got) == [0, 1]
    for b in got:
        np.testing.assert_allclose([b.u0, b.v0, b.u1, b.v1], boxes[b.cls, 1:], atol=1e-3)


def _receptive_field_centre(net: WindowNet, y: int, x: int) -> tuple[float, float]:
    """Input (u, v), pixel-edge coordinates, of the centroid of |∂ x-offset(y, x) / ∂ input|."""
    inp = torch.rand(1, 3, 160, 256, requires_grad=True)
    net(inp)[0, 3 * net.classes, y, x].backward()
    g = inp.grad[0].abs().sum(0).double()
    u = float((g.sum(0) * (torch.arange(256) + 0.5)).sum() / g.sum())
    v = float((g.sum(1) * (torch.arange(160) + 0.5)).sum() / g.sum())
    return u, v


def test_each_output_cell_looks_where_decoding_puts_it() -> None:
    # The first network's cells looked 6-8 input px left (and up) of (x + 1/2) * STRIDE: its
    # 3 x 3 stride-2 convs and nearest upsampling were off-centre, and its trained window
    # boxes sat 4-5.5 px left of the truth at 640 px, flipped frames or not.
    torch.manual_seed(0)
    net = WindowNet().eval()
    for m in net.modules():  # equal weights: the centroid is the layers' geometry alone
        if isinstance(m, torch.nn.Conv2d):
            torch.nn.init.constant_(m.weight, 0.01)
    for y, x in ((10, 10), (10, 11), (9, 16), (11, 15)):
        u, v = _receptive_field_centre(net, y, x)
        assert u == pytest.approx((x + 0.5) * STRIDE, abs=0.05), (x, u)
        assert v == pytest.approx((y + 0.5) * STRIDE, abs=0.05), (y, v)


def test_a_model_of_the_off_centre_geometry_is_refused(tmp_path: Path) -> None:
    from agrihil.perception.leader.window_net import save

    path = tmp_path / "old.pt"
    save(WindowNet((4, 4, 4, 8, 8, 8, 8)), str(path), {})
    ck = torch.load(path, weights_only=True)
    del ck["geometry"]  # as the first network's checkpoints were written
    torch.save(ck, path)
    with pytest.raises(ValueError, match="retrain"):
        make_detector(LeaderConfig(detector="learned", model=str(path)))


def test_learned_defaults_to_the_shipped_model() -> None:
    det = make_detector(LeaderConfig(detector="learned"))  # a .onnx model: test_leader_yolo
    assert type(det).__name__ == "WindowDetector" and det.name == "learned"
    assert det.meta["epochs"] >= 1 and det.meta["ap50"]["window"] > 0.8
    assert det.runtime == "opencv"  # the faster here (benchmarks/bench_leader.py --only window)
    x = np.random.default_rng(0).uniform(0, 1, (1, 3, 160, 256)).astype(np.float32)
    other = make_detector(LeaderConfig(detector="learned", runtime="torch"))
    np.testing.assert_allclose(det.forward(x), other.forward(x), atol=2e-3)


def test_shipped_model_finds_the_cab_window_on_a_rendered_frame() -> None:
    from agrihil.sim.leader_frames import camera, variants

    v = next(x for x in variants() if x.path == "s_curve" and x.light == "overcast")
    cam, truth = camera(v)
    frame = cam.sample(int(7.0e9))  # leader about 9 m away, on the S-curve
    pts = truth[f"/truth/{cam.name}/leader"]
    win = pts.points[pts.labels == 8][:, :2].reshape(-1)  # Material.CAB_WINDOW corners
    det = make_detector(LeaderConfig(detector="learned"))
    found = [d for d in det.detect(frame) if d.label == "cab_window"]
    assert found, "no window found"
    iou = box_iou((found[0].u0, found[0].v0, found[0].u1, found[0].v1), tuple(win))
    assert iou > 0.6, iou


def _two_images(root: Path) -> None:
    import cv2

    (root / "images").mkdir(parents=True)
    (root / "labels").mkdir()
    for k in range(2):
        img = np.full((200, 320, 3), (90, 120, 140), np.uint8)
        cv2.rectangle(img, (100 + 20 * k, 50), (180 + 20 * k, 150), (30, 30, 200), -1)
        cv2.rectangle(img, (115 + 20 * k, 60), (165 + 20 * k, 95), (70, 60, 50), -1)
        cv2.imwrite(str(root / "images" / f"f{k}.png"), img)
        (root / "labels" / f"f{k}.txt").write_text(
            f"0 {(140 + 20 * k) / 320} {77.5 / 200} {50 / 320} {35 / 200}\n"
            f"1 {(140 + 20 * k) / 320} {0.5} {80 / 320} {0.5}\n")


def test_trainer_resumes_from_its_checkpoint(tmp_path: Path) -> None:
    _two_images(tmp_path / "data")
    data = tw.read_folder(tmp_path / "data")
    assert len(data) == 2 and data[0].boxes.shape == (2, 5)
    ck = tmp_path / "checkpoint.pt"
    torch.manual_seed(1)
    net = WindowNet((4, 4, 4, 8, 8, 8, 8))
    h1 = tw.train(net, data, tw.TrainConfig(epochs=2, batch=2), ck, stop_after=1)  # cut short
    net2 = WindowNet((4, 4, 4, 8, 8, 8, 8))
    h2 = tw.train(net2, data, tw.TrainConfig(epochs=2, batch=2), ck)
    assert h1.epoch == 1 and h2.epoch == 2
    assert h2.losses[0] == h1.losses[0]  # epoch 1 came from the checkpoint, not re-run
    torch.manual_seed(1)
    fresh = WindowNet((4, 4, 4, 8, 8, 8, 8))
    h3 = tw.train(fresh, data, tw.TrainConfig(epochs=2, batch=2), tmp_path / "other.pt")
    assert h3.losses == pytest.approx(h2.losses)  # resumed = uninterrupted (seeded)


def test_train_command_writes_a_model_and_its_card(tmp_path: Path) -> None:
    from typer.testing import CliRunner

    from agrihil.cli import app

    _two_images(tmp_path / "user")
    out = tmp_path / "out"
    r = CliRunner().invoke(app, ["train", "leader-detector", "--out", str(out), "--images",
                                 str(tmp_path / "user"), "--frames-per-variant", "0",
                                 "--epochs", "1", "--batch", "2"])
    assert r.exit_code == 0, r.output
    det = make_detector(LeaderConfig(detector="learned", model=str(out / "leader_window.pt")))
    assert det.meta["train_frames"] == 1 and det.meta["epochs"] == 1
    card = (out / "leader_window.md").read_text()
    assert "agrihil train leader-detector" in card and "user" in card
    r = CliRunner().invoke(app, ["train", "leader-detector", "--out", str(out), "--images",
                                 str(tmp_path / "nope"), "--frames-per-variant", "0"])
    assert "not a folder" in str(r.exception)  # a UserError: one line, exit 2 from agrihil


def _window_frame(left: float, right: float) -> np.ndarray:
    """A 640 × 400 frame: a red cab, in it a grey window whose edges fall inside pixels
    (each mixed pixel holds the area-weighted colours), sensor noise."""
    cab, glass = np.array([150.0, 40, 40]), np.array([60.0, 66, 75])
    cols = np.arange(640, dtype=float)
    share = np.clip(np.minimum(cols + 1 - left, right - cols), 0, 1)  # glass share per column
    row = cab + share[:, None] * (glass - cab)
    img = np.tile(row, (400, 1, 1))
    img[:, :230] = img[:, 450:] = (120, 140, 160)  # sky beside the cab
    img[:100], img[180:] = (120, 140, 160), (110, 90, 70)
    img[100:120] = img[170:180] = cab  # cab above and below the glass
    img += np.random.default_rng(3).normal(0, 3, img.shape)
    return np.clip(img, 0, 255).astype(np.uint8)


def test_window_edges_are_refined_to_a_fraction_of_a_pixel() -> None:
    from agrihil.perception.leader.window_edges import refine_columns

    rgb = _window_frame(300.3, 380.6)
    for u0, u1 in ((296.0, 385.0), (304.5, 377.0)):  # the network's box, 3-5 px off
        got = refine_columns(rgb, u0, 122.0, u1, 168.0)
        assert got == pytest.approx((300.3, 380.6), abs=0.15), (u0, u1, got)
    flat = np.full_like(rgb, 128)  # no edge to find: the box is kept
    assert refine_columns(flat, 296.0, 122.0, 385.0, 168.0) == (296.0, 385.0)
