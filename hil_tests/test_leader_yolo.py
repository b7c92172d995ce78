"""A user's YOLO network in ONNX through OpenCV's DNN module: both output layouts, letterbox
undone, NMS, class and score filtering. The networks are tiny torch modules exported here."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

torch = pytest.importorskip("torch")
pytest.importorskip("onnx")  # torch's exporter needs it

from agrihil.config import LeaderConfig  # noqa: E402
from agrihil.messages import CameraIntrinsics, RgbdFrame  # noqa: E402
from agrihil.perception.leader.component import make_detector  # noqa: E402
from agrihil.perception.leader.detector import CAB_WINDOW, TRACTOR  # noqa: E402
from agrihil.perception.leader.yolo_onnx import decode, letterbox  # noqa: E402

SIZE = 320
# rows in input pixels (letterboxed 320×320): cx, cy, w, h, then per layout the scores
BOXES = np.array([[160.0, 120.0, 40.0, 30.0],   # the window
                  [162.0, 121.0, 40.0, 30.0],   # a duplicate NMS removes
                  [100.0, 200.0, 20.0, 20.0],   # too unsure
                  [160.0, 140.0, 120.0, 90.0]], np.float32)  # the whole tractor (class 1)
CLASS_SCORES = np.array([[0.9, 0.1], [0.8, 0.1], [0.1, 0.05], [0.1, 0.7]], np.float32)
# a real head has thousands of candidates (which is how the layouts are told apart): pad
PAD = 96
BOXES = np.concatenate([BOXES, np.tile([[10.0, 10.0, 5.0, 5.0]], (PAD, 1))]).astype(np.float32)
CLASS_SCORES = np.concatenate([CLASS_SCORES, np.zeros((PAD, 2))]).astype(np.float32)


class _Fixed(torch.nn.Module):
    """Outputs a fixed YOLO tensor (still wired to the input, as a real network is)."""

    def __init__(self, out: np.ndarray) -> None:
        super().__init__()
        self.register_buffer("out", torch.from_numpy(out))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.out + 0.0 * x.mean()


def _export(tmp: Path, layout: str) -> Path:
    if layout == "v5":  # (1, N, 5 + classes): objectness, then class scores
        obj = np.ones((len(BOXES), 1), np.float32)
        out = np.concatenate([BOXES, obj, CLASS_SCORES], axis=1)[None]
    else:  # (1, 4 + classes, N)
        out = np.concatenate([BOXES, CLASS_SCORES], axis=1).T[None].copy()
    path = tmp / f"yolo{layout}.onnx"
    torch.onnx.export(_Fixed(out), torch.zeros(1, 3, SIZE, SIZE), str(path), dynamo=False,
                      opset_version=12, input_names=["images"], output_names=["output0"])
    return path


def _frame() -> RgbdFrame:
    """640×400 → letterboxed into 320×320 at scale 0.5 with 60 px of padding above."""
    intr = CameraIntrinsics(640, 400, 466.0, 466.0, 319.5, 199.5)
    return RgbdFrame(0, 0, "camera_optical", np.zeros((400, 640, 3), np.uint8),
                     np.full((400, 640), np.nan, np.float32), intr)


@pytest.mark.parametrize("layout", ["v5", "v8"])
def test_yolo_onnx_both_layouts_give_the_window_box_in_frame_pixels(tmp_path: Path,
                                                                    layout: str) -> None:
    det = make_detector(LeaderConfig(detector="learned", model=str(_export(tmp_path, layout)),
                                     input_size=SIZE, tractor_class=1))
    dets = det.detect(_frame())
    assert [d.label for d in dets] == [CAB_WINDOW, TRACTOR]
    w = dets[0]
    assert w.score == pytest.approx(0.9, abs=1e-5)
    # un-letterboxed: x/0.5, (y − 60)/0.5
    assert (w.u0, w.v0, w.u1, w.v1) == pytest.approx((280.0, 90.0, 360.0, 150.0), abs=1e-3)


def test_letterbox_and_layout_detection() -> None:
    img, s, pad = letterbox(np.zeros((400, 640, 3), np.uint8), SIZE)
    assert img.shape == (SIZE, SIZE, 3) and s == 0.5 and pad == (0, 60)
    v8 = np.concatenate([BOXES, CLASS_SCORES], axis=1).T[None]
    boxes, scores, classes = decode(v8)
    np.testing.assert_allclose(boxes, BOXES)
    assert classes[:4].tolist() == [0, 0, 0, 1]
    np.testing.assert_allclose(scores[:4], [0.9, 0.8, 0.1, 0.7])


def test_learned_with_a_bad_onnx_model_says_so(tmp_path: Path) -> None:
    bad = tmp_path / "bad.onnx"
    bad.write_bytes(b"not a network")
    with pytest.raises(ValueError, match="cannot load it as ONNX"):
        make_detector(LeaderConfig(detector="learned", model=str(bad)))
