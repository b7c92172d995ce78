"""DeepLabv3+ with a MobileNetV2 backbone (seed 000 §2.3 i) for row centre-line masks, and
its loss (dice, with cross-entropy as the auxiliary term, seed 000 §3.1).

Written in plain torch because torchvision (which has both) is not installed here: its
PyPI wheel does not pair with the CPU torch the Makefile installs from disk. The backbone is
MobileNetV2's inverted residuals (expand 1×1, depthwise 3×3, linear 1×1 projection, residual
when shapes allow) with a width multiplier, run at output stride 16 (the last stride-2 stage
dilated instead) or 8 (the last two); the stride-4 features (or, finer, the stride-2 ones)
are the decoder's shallow input. ASPP: a 1×1 branch, three dilated 3×3 branches, image
pooling; fused by a 1×1 conv. Decoder: the ASPP output upsampled to the shallow features
(×4 at the seed's strides 16 and 4), concatenated with them reduced, two 3×3 convs, a
classifier and another upsampling to the input size (×4, seed 000 Fig. 4). Two classes:
background and centre line. Neither stride changes a weight's shape, so a checkpoint
warm-starts a network with other strides.
"""

from __future__ import annotations

import io
from collections.abc import Callable
from dataclasses import asdict, dataclass
from pathlib import Path

import cv2
import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

DEFAULT_CHECKPOINT = Path(__file__).resolve().parents[2] / "models" / "rowseg_deeplab.pt"
# the normalisation every input goes through (per-channel, RGB in [0, 1])
MEAN = (0.485, 0.456, 0.406)
STD = (0.229, 0.224, 0.225)


@dataclass(frozen=True)
class DeepLabConfig:
    width: float = 0.35  # MobileNetV2 width multiplier
    aspp_channels: int = 64
    aspp_rates: tuple[int, int, int] = (2, 4, 6)  # for a ~16 × 12 stride-16 map, not 6/12/18
    shallow_channels: int = 24
    decoder_channels: int = 64
    input_w: int = 256
    input_h: int = 192
    output_stride: int = 16  # 16 (seed 000) or 8: the deep features' stride
    skip_stride: int = 4  # 4 (seed 000) or 2: the shallow features' stride

    def to_dict(self) -> dict:
        return asdict(self)


def _div8(c: float) -> int:
    """MobileNetV2's channel rounding: to a multiple of 8, never below 90 % of c."""
    n = max(8, int(c + 4) // 8 * 8)
    return n + 8 if n < 0.9 * c else n


def _cbr(cin: int, cout: int, k: int = 3, stride: int = 1, dilation: int = 1,
         groups: int = 1, act: bool = True) -> nn.Sequential:
    pad = dilation * (k - 1) // 2
    layers: list[nn.Module] = [nn.Conv2d(cin, cout, k, stride, pad, dilation, groups, bias=False),
                               nn.BatchNorm2d(cout)]
    if act:
        layers.append(nn.ReLU6(inplace=True))
    return nn.Sequential(*layers)


class InvertedResidual(nn.Module):
    def __init__(self, cin: int, cout: int, stride: int, expand: int, dilation: int = 1):
        super().__init__()
        mid = cin * expand
        layers: list[nn.Module] = [] if expand == 1 else [_cbr(cin, mid, 1)]
        layers += [_cbr(mid, mid, 3, stride, dilation, groups=mid), _cbr(mid, cout, 1, act=False)]
        self.body = nn.Sequential(*layers)
        self.residual = stride == 1 and cin == cout

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        y = self.body(x)
        return x + y if self.residual else y


# MobileNetV2 (t expansion, c channels, n repeats, s stride)
_STAGES = ((1, 16, 1, 1), (6, 24, 2, 2), (6, 32, 3, 2), (6, 64, 4, 2), (6, 96, 3, 1),
           (6, 160, 3, 2), (6, 320, 1, 1))


class MobileNetV2(nn.Module):
    """Shallow features at ``skip_stride`` (4 or 2) and deep ones at ``output_stride`` (16 or
    8: the stride-2 stages past it dilated instead)."""

    def __init__(self, width: float, output_stride: int = 16, skip_stride: int = 4):
        super().__init__()
        if output_stride not in (8, 16) or skip_stride not in (2, 4):
            raise ValueError(f"deeplab: output stride {output_stride} (8 or 16), skip stride "
                             f"{skip_stride} (2 or 4)")
        c = _div8(32 * width)
        shallow: list[nn.Module] = [_cbr(3, c, 3, 2)]
        deep: list[nn.Module] = []
        stride, dilation = 2, 1
        for k, (t, ch, n, s) in enumerate(_STAGES):
            cout = _div8(ch * width)
            first_dilation = dilation
            if s == 2 and stride == output_stride:  # dilate the rest instead
                s, dilation = 1, dilation * 2
            stride *= s
            for i in range(n):
                block = InvertedResidual(c, cout, s if i == 0 else 1, t,
                                         first_dilation if i == 0 else dilation)
                (shallow if k <= 1 else deep).append(block)  # stages 0–1 end at stride 4
                c = cout
        self.shallow = nn.Sequential(*shallow)
        self.deep = nn.Sequential(*deep)
        # shallow[:2] (the stem and stage 0) ends at stride 2; the module layout stays the
        # same for either skip, so checkpoints load across them
        self.fine = skip_stride == 2
        self.shallow_channels = _div8((16 if self.fine else 24) * width)
        self.deep_channels = c

    def forward(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        s2 = self.shallow[:2](x)
        s4 = self.shallow[2:](s2)
        return (s2 if self.fine else s4), self.deep(s4)


class ASPP(nn.Module):
    def __init__(self, cin: int, cout: int, rates: tuple[int, ...]):
        super().__init__()
        self.branches = nn.ModuleList([_cbr(cin, cout, 1)] +
                                      [_cbr(cin, cout, 3, dilation=r) for r in rates])
        self.pool = nn.Sequential(nn.AdaptiveAvgPool2d(1), nn.Conv2d(cin, cout, 1, bias=False),
                                  nn.ReLU(inplace=True))
        self.project = _cbr(cout * (len(rates) + 2), cout, 1)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        ys = [b(x) for b in self.branches]
        ys.append(self.pool(x).expand(-1, -1, x.shape[2], x.shape[3]))
        return self.project(torch.cat(ys, 1))


class DeepLabV3Plus(nn.Module):
    """Logits (N, 2, H, W) at the input size for a normalised RGB batch (N, 3, H, W); H and W
    multiples of 16."""

    def __init__(self, cfg: DeepLabConfig | None = None):
        super().__init__()
        self.cfg = cfg or DeepLabConfig()
        self.backbone = MobileNetV2(self.cfg.width, self.cfg.output_stride, self.cfg.skip_stride)
        self.aspp = ASPP(self.backbone.deep_channels, self.cfg.aspp_channels, self.cfg.aspp_rates)
        self.reduce = _cbr(self.backbone.shallow_channels, self.cfg.shallow_channels, 1)
        d = self.cfg.decoder_channels
        self.decoder = nn.Sequential(_cbr(self.cfg.aspp_channels + self.cfg.shallow_channels, d),
                                     _cbr(d, d))
        self.classifier = nn.Conv2d(d, 2, 1)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        shallow, deep = self.backbone(x)
        a = F.interpolate(self.aspp(deep), size=shallow.shape[2:], mode="bilinear",
                          align_corners=False)  # ×4 (seed 000), ×8 or ×2
        y = self.classifier(self.decoder(torch.cat([a, self.reduce(shallow)], 1)))
        return F.interpolate(y, size=x.shape[2:], mode="bilinear", align_corners=False)  # ×4 or ×2


def row_loss(logits: torch.Tensor, target: torch.Tensor, ce_weight: float = 0.5,
             ignore: int = 255, pos_weight: float = 1.0) -> torch.Tensor:
    """Seed 000 §3.1: dice loss on the centre-line class (main) + cross-entropy (auxiliary).
    ``target`` (N, H, W) holds 0, 1 or ``ignore`` (pixels no label speaks for).
    ``pos_weight``: the centre-line class's weight in the cross-entropy (1: unweighted; the
    line is ~2 % of the pixels, so plain cross-entropy mostly rewards background)."""
    valid = (target != ignore).float()
    p = logits.softmax(1)[:, 1] * valid
    t = (target == 1).float()
    inter = (p * t).sum((1, 2))
    dice = 1.0 - (2.0 * inter + 1.0) / (p.sum((1, 2)) + t.sum((1, 2)) + 1.0)
    w = None if pos_weight == 1.0 else torch.tensor([1.0, pos_weight], device=logits.device)
    return dice.mean() + ce_weight * F.cross_entropy(logits, target.long(), weight=w,
                                                     ignore_index=ignore)


def normalise(rgb: np.ndarray) -> torch.Tensor:
    """(N, H, W, 3) or (H, W, 3) uint8 RGB → (N, 3, H, W) float, normalised."""
    x = torch.from_numpy(np.ascontiguousarray(rgb)).float().div_(255.0)
    if x.ndim == 3:
        x = x[None]
    x = x.permute(0, 3, 1, 2)
    mean = torch.tensor(MEAN).view(1, 3, 1, 1)
    return (x - mean) / torch.tensor(STD).view(1, 3, 1, 1)


def save_checkpoint(path: Path, model: DeepLabV3Plus, meta: dict) -> None:
    """fp16 weights + the config that built them (the shipped form, a few MB)."""
    state = {k: (v.half() if v.is_floating_point() else v) for k, v in model.state_dict().items()}
    torch.save({"config": model.cfg.to_dict(), "state": state, "meta": meta}, path)


def load_model(path: Path) -> DeepLabV3Plus:
    ck = torch.load(path, map_location="cpu", weights_only=True)
    c = dict(ck["config"])
    c["aspp_rates"] = tuple(c["aspp_rates"])
    m = DeepLabV3Plus(DeepLabConfig(**c))
    m.load_state_dict({k: v.float() if v.is_floating_point() else v
                       for k, v in ck["state"].items()})
    return m.eval()


RUNTIMES = ("auto", "torch", "torchscript", "onnxruntime", "opencv")


def default_runtime() -> str:
    """ONNX Runtime where it is installed (half TorchScript's CPU time per frame here,
    ``benchmarks/bench_rows_camera.py``), TorchScript otherwise."""
    try:
        import onnxruntime  # noqa: F401
    except ImportError:
        return "torchscript"
    return "onnxruntime"


class DeepLabSegmenter:
    """The ``deeplab`` segmenter: RGB (any size) → 0/255 centre-line mask of the same size.
    The image is resized to the network's input, the centre-line probability resized back
    and thresholded. With ``flip`` (the default) the network also sees the image mirrored
    left to right, in the same batch, and the two probabilities, the mirror's mirrored back,
    are averaged: a field's rows mirror into rows, so the network (trained with random flips)
    errs differently on the two, and the mean keeps what both see. On CRDLD's held-out images
    (``agrihil eval camera-rows --method deeplab [--no-flip]``, the shipped checkpoint)
    line-fitting accuracy 71.9 → 73.4 %, angle error max 15.1 → 9.6°, false lines 9 → 5; CRBD's
    CRDA 0.781 → 0.773 (straight rows better, curved worse); for 2.3 times the network's time
    (``benchmarks/bench_rows_camera.py``, ``deeplab_onnxruntime_single``).
    ``runtime``: ``auto`` (:func:`default_runtime`), eager ``torch``, ``torchscript`` (traced
    and frozen), ``onnxruntime`` or ``opencv`` (OpenCV's DNN; both
    on the network exported to ONNX in memory when the segmenter is built; the same masks);
    ``benchmarks/bench_rows_camera.py`` times them all at one and two threads."""

    def __init__(self, path: Path = DEFAULT_CHECKPOINT, runtime: str = "auto",
                 threshold: float = 0.5, threads: int | None = None, flip: bool = True):
        if runtime not in RUNTIMES:
            raise ValueError(f"deeplab runtime {runtime!r}: expected one of {', '.join(RUNTIMES)}")
        if threads:
            torch.set_num_threads(threads)
        if runtime == "auto":
            runtime = default_runtime()
        self.model = load_model(path)
        self.size = (self.model.cfg.input_w, self.model.cfg.input_h)
        self.threshold = threshold
        self.runtime = runtime
        self.flip = flip
        self.run: Callable[[torch.Tensor], torch.Tensor] = self.model
        ex = torch.zeros(2 if flip else 1, 3, self.size[1], self.size[0])
        if runtime == "torchscript":
            with torch.no_grad():
                self.run = torch.jit.optimize_for_inference(
                    torch.jit.freeze(torch.jit.trace(self.model, ex)))
        elif runtime in ("onnxruntime", "opencv"):
            self.run = _onnx_runner(self.model, ex, runtime, threads or torch.get_num_threads())

    def probability(self, rgb: np.ndarray) -> np.ndarray:
        """Centre-line probability (H, W) float32 at the image's own size."""
        small = cv2.resize(rgb, self.size, interpolation=cv2.INTER_AREA)
        batch = np.stack([small, small[:, ::-1]]) if self.flip else small
        with torch.no_grad():
            logit = self.run(normalise(batch))
        p = (logit[:, 1] - logit[:, 0]).sigmoid().numpy()  # softmax over two classes
        p = 0.5 * (p[0] + p[1, :, ::-1]) if self.flip else p[0]
        return cv2.resize(p, (rgb.shape[1], rgb.shape[0]), interpolation=cv2.INTER_LINEAR)

    def __call__(self, rgb: np.ndarray) -> np.ndarray:
        return (self.probability(rgb) > self.threshold).astype(np.uint8) * 255


def _onnx_runner(model: DeepLabV3Plus, example: torch.Tensor, runtime: str,
                 threads: int) -> Callable[[torch.Tensor], torch.Tensor]:
    """The network exported to ONNX (in memory) and run by ONNX Runtime or OpenCV's DNN."""
    buf = io.BytesIO()
    with torch.no_grad():
        torch.onnx.export(model, (example,), buf, dynamo=False, opset_version=17)
    if runtime == "opencv":
        net = cv2.dnn.readNetFromONNX(np.frombuffer(buf.getvalue(), np.uint8))

        def run_cv(x: torch.Tensor) -> torch.Tensor:
            net.setInput(x.numpy())
            return torch.from_numpy(np.asarray(net.forward()))

        return run_cv
    import onnxruntime as ort

    opts = ort.SessionOptions()
    opts.intra_op_num_threads = threads
    opts.inter_op_num_threads = 1
    sess = ort.InferenceSession(buf.getvalue(), opts, providers=["CPUExecutionProvider"])
    name = sess.get_inputs()[0].name

    def run_ort(x: torch.Tensor) -> torch.Tensor:
        return torch.from_numpy(sess.run(None, {name: x.numpy()})[0])

    return run_ort
