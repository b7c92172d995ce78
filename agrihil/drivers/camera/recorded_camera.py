"""Recorded camera: RGB-D frames from a recording, played at their recorded timing.

Two parts:

- **decoding** — plain functions from ROS-style message fields to RgbdFrame pieces, duck-typed
  so they take rosbags' ROS 2 *and* ROS 1 message objects (``k``/``K``, ``d``/``D``):
  ``sensor_msgs/Image`` (``rgb8 bgr8 rgba8 bgra8 mono8`` colour; ``16UC1``/``mono16`` depth in
  mm, ``32FC1`` depth in m; row padding via ``step``; big-endian data), ``CompressedImage``
  (JPEG/PNG via OpenCV; 16-bit PNG depth in mm; image_transport's ``compressedDepth`` with its
  12-byte header, ``16UC1`` in mm or ``32FC1`` as quantised inverse depth) and ``CameraInfo``
  (K, D, distortion model). :class:`RgbdAssembler` pairs colour and depth by header stamp
  (within a tolerance) with the latest CameraInfo; :func:`read_bag_frames` does it for a bag
  on disk with rosbags' ``AnyReader`` (rosbag2 sqlite3/MCAP, ROS 1 ``.bag``).
- :class:`RecordedCamera` — the component: takes an iterable of RgbdFrame (or builds one from
  ``url: file:///path/to/bag`` and the topic options) and publishes each frame on
  ``/<name>/rgbd`` re-stamped on the runtime's clock: ``stamp_ns = start + (recorded stamp −
  first stamp) / rate``, published (``recv_ns``) at the recorded arrival offset, so recorded
  latency survives (scaled by the rate). The recorded stamp stays in ``device_time``. A
  SampleSource is polled at ``fps`` instead.

Depth must already be aligned to colour (RealSense ``aligned_depth_to_color``, ZED
``depth/depth_registered``, OAK ``stereo`` aligned to CAM_A); a pair whose sizes differ is
counted and named, never silently resampled.
"""

from __future__ import annotations

import math
import struct
from collections import deque
from collections.abc import Iterable, Iterator
from dataclasses import replace
from pathlib import Path
from typing import Any
from urllib.parse import unquote, urlsplit

import numpy as np
from pydantic import BaseModel, ConfigDict, Field

from agrihil.clock import NS_PER_MS, NS_PER_S
from agrihil.config import Device, validate_options
from agrihil.drivers.camera.convert import (depth_f32_clean, depth_u16_to_m, frame_problem,
                                            normalise_distortion)
from agrihil.drivers.camera.frames import optical_frame_id
from agrihil.errors import UserError
from agrihil.messages import CameraIntrinsics, DiagnosticLevel, Pose, RgbdFrame
from agrihil.runtime import Component

# --------------------------------------------------------------------------- field access


def _field(msg: Any, *names: str) -> Any:
    for n in names:
        if hasattr(msg, n):
            return getattr(msg, n)
    raise AttributeError(f"message {type(msg).__name__} has none of the fields {', '.join(names)}")


def stamp_ns(msg: Any) -> int:
    """header.stamp → integer ns (ROS 2 ``sec/nanosec``; ROS 1 ``secs/nsecs`` too)."""
    s = msg.header.stamp
    return int(_field(s, "sec", "secs")) * NS_PER_S + int(_field(s, "nanosec", "nsecs"))


def _data(msg: Any) -> np.ndarray:
    d = msg.data
    return d if isinstance(d, np.ndarray) else np.frombuffer(bytes(d), np.uint8)


# --------------------------------------------------------------------------- Image

_COLOUR = {"rgb8": (3, "rgb"), "bgr8": (3, "bgr"), "rgba8": (4, "rgb"), "bgra8": (4, "bgr"),
           "mono8": (1, "mono"), "8uc1": (1, "mono"), "8uc3": (3, "bgr")}
_DEPTH = {"16uc1": np.dtype("<u2"), "mono16": np.dtype("<u2"), "32fc1": np.dtype("<f4")}


def _rows(msg: Any, row_bytes: int) -> np.ndarray:
    """(H, row_bytes) uint8 view of an Image's data, with the ``step`` padding cut off."""
    h, step = int(msg.height), int(msg.step) or row_bytes
    data = _data(msg)
    if step < row_bytes or data.size < h * step - (step - row_bytes):
        raise ValueError(f"image data: {data.size} bytes cannot hold {h} rows of "
                         f"{row_bytes} bytes (step {step})")
    if data.size < h * step:  # last row's padding may be missing
        data = np.concatenate([data, np.zeros(h * step - data.size, np.uint8)])
    return data[: h * step].reshape(h, step)[:, :row_bytes]


def image_rgb(msg: Any) -> np.ndarray:
    """sensor_msgs/Image (colour or mono) → HxWx3 uint8 RGB."""
    enc = str(msg.encoding).lower()
    if enc not in _COLOUR:
        raise ValueError(f"image encoding {msg.encoding!r} is not a colour encoding "
                         f"({', '.join(sorted(_COLOUR))})")
    ch, order = _COLOUR[enc]
    w, h = int(msg.width), int(msg.height)
    px = _rows(msg, w * ch).reshape(h, w, ch)
    if order == "mono":
        return np.repeat(px, 3, axis=2)
    px = px[..., :3]
    return np.ascontiguousarray(px[..., ::-1] if order == "bgr" else px)


def image_depth_m(msg: Any, max_depth_m: float = math.inf, min_depth_m: float = 0.0) -> np.ndarray:
    """sensor_msgs/Image depth → HxW float32 metres, NaN where invalid (16UC1/mono16 in mm,
    32FC1 in m: the REP-118 conventions)."""
    enc = str(msg.encoding).lower()
    if enc not in _DEPTH:
        raise ValueError(f"image encoding {msg.encoding!r} is not a depth encoding (16UC1, mono16, 32FC1)")
    dt = _DEPTH[enc].newbyteorder(">" if msg.is_bigendian else "<")
    w, h = int(msg.width), int(msg.height)
    raw = np.ascontiguousarray(_rows(msg, w * dt.itemsize)).view(dt).reshape(h, w)
    raw = raw.astype(dt.newbyteorder("="))
    if dt.kind == "u":
        return depth_u16_to_m(raw, 0.001, max_depth_m, min_depth_m)
    return depth_f32_clean(raw, max_depth_m, min_depth_m)


# --------------------------------------------------------------------------- CompressedImage


def _imdecode(buf: np.ndarray, what: str) -> np.ndarray:
    import cv2

    img = cv2.imdecode(buf, cv2.IMREAD_UNCHANGED)
    if img is None:
        raise ValueError(f"{what}: OpenCV could not decode {buf.size} bytes")
    return img


def compressed_rgb(msg: Any) -> np.ndarray:
    """CompressedImage JPEG/PNG colour → HxWx3 uint8 RGB. OpenCV decodes to BGR, which is
    what image_transport encodes from ``bgr8``; ``… compressed rgb8`` is swapped back."""
    fmt = str(msg.format).lower()
    img = _imdecode(_data(msg), f"compressed image ({msg.format})")
    if img.dtype != np.uint8:
        raise ValueError(f"compressed colour image decodes to {img.dtype}, expected 8-bit")
    if img.ndim == 2:
        return np.repeat(img[..., None], 3, axis=2)
    img = img[..., :3]
    return np.ascontiguousarray(img if "compressed rgb" in fmt else img[..., ::-1])


def compressed_depth_m(msg: Any, max_depth_m: float = math.inf, min_depth_m: float = 0.0) -> np.ndarray:
    """CompressedImage depth → float32 m. Plain 16-bit PNG (mm) or image_transport
    ``compressedDepth``: a 12-byte header (int32 format, float32 depthQuantA, depthQuantB)
    then PNG; ``16UC1`` holds mm, ``32FC1`` holds quantised inverse depth
    ``v = A / d + B`` (so ``d = A / (v − B)``, ``v = 0`` invalid)."""
    fmt = str(msg.format).lower()
    buf = _data(msg)
    if "compresseddepth" in fmt:
        if buf.size < 12:
            raise ValueError(f"compressedDepth: {buf.size} bytes is shorter than its 12-byte header")
        _, qa, qb = struct.unpack("<iff", buf[:12].tobytes())
        img = _imdecode(buf[12:], "compressedDepth")
        if fmt.startswith("32fc1"):
            v = img.astype(np.float32)
            with np.errstate(divide="ignore"):
                d = np.where(img > 0, qa / (v - qb), np.nan).astype(np.float32)
            return depth_f32_clean(d, max_depth_m, min_depth_m)
    else:
        img = _imdecode(buf, f"compressed depth ({msg.format})")
    if img.dtype != np.uint16 or img.ndim != 2:
        raise ValueError(f"compressed depth decodes to {img.dtype} {img.shape}, expected 16-bit mono (mm)")
    return depth_u16_to_m(img, 0.001, max_depth_m, min_depth_m)


def is_compressed(msg: Any) -> bool:
    return hasattr(msg, "format") and not hasattr(msg, "encoding")


def decode_rgb(msg: Any) -> np.ndarray:
    return compressed_rgb(msg) if is_compressed(msg) else image_rgb(msg)


def decode_depth(msg: Any, max_depth_m: float = math.inf, min_depth_m: float = 0.0) -> np.ndarray:
    if is_compressed(msg):
        return compressed_depth_m(msg, max_depth_m, min_depth_m)
    return image_depth_m(msg, max_depth_m, min_depth_m)


# --------------------------------------------------------------------------- CameraInfo


def intrinsics_from_camera_info(msg: Any) -> CameraIntrinsics:
    """sensor_msgs/CameraInfo → CameraIntrinsics (K row-major; D in the model's order)."""
    k = [float(x) for x in _field(msg, "k", "K")]
    d = [float(x) for x in _field(msg, "d", "D")]
    if len(k) != 9 or k[0] <= 0 or k[4] <= 0:
        raise ValueError(f"CameraInfo.k: expected a calibrated 3x3 matrix, got {k}")
    model, coeffs = normalise_distortion(str(msg.distortion_model) or "none", d)
    return CameraIntrinsics(int(msg.width), int(msg.height), k[0], k[4], k[2], k[5], model, coeffs)


# --------------------------------------------------------------------------- pairing


class RgbdAssembler:
    """Pairs colour and depth messages by header stamp into RgbdFrames.

    Feed messages in log order with :meth:`add` (``role`` is ``color``, ``depth`` or
    ``info``); each call returns the frames it completed. A colour or depth message with no
    partner within ``tolerance_ns`` is dropped once a later one makes a match impossible,
    and counted by reason in :attr:`dropped`.
    """

    def __init__(self, camera: str, mount: Pose = Pose(), tolerance_ns: int = 10 * NS_PER_MS,
                 max_depth_m: float = math.inf, min_depth_m: float = 0.0, keep: int = 8) -> None:
        self.camera = camera
        self.mount = mount
        self.tolerance_ns = tolerance_ns
        self.max_depth_m, self.min_depth_m = max_depth_m, min_depth_m
        self.info: CameraIntrinsics | None = None
        self._color: deque[tuple[int, int, Any]] = deque(maxlen=keep)
        self._depth: deque[tuple[int, int, Any]] = deque(maxlen=keep)
        self.dropped: dict[str, int] = {"no_camera_info": 0, "unpaired_color": 0,
                                        "unpaired_depth": 0, "bad": 0}
        self.problems: list[str] = []
        self._seq = 0

    def _problem(self, why: str) -> None:
        self.dropped["bad"] += 1
        if len(self.problems) < 100:
            self.problems.append(why)

    def add(self, role: str, msg: Any, log_ns: int | None = None) -> list[RgbdFrame]:
        if role == "info":
            try:
                self.info = intrinsics_from_camera_info(msg)
            except (ValueError, AttributeError) as exc:
                self._problem(f"{self.camera}: camera_info: {exc}")
            return []
        t = stamp_ns(msg)
        recv = t if log_ns is None else int(log_ns)
        (self._color if role == "color" else self._depth).append((t, recv, msg))
        return self._match()

    def _match(self) -> list[RgbdFrame]:
        out = []
        while self._color and self._depth:
            tc, rc, c = self._color[0]
            td, _, d = self._depth[0]
            if abs(tc - td) <= self.tolerance_ns:
                self._color.popleft()
                self._depth.popleft()
                f = self._frame(tc, rc, c, d)
                if f is not None:
                    out.append(f)
            elif tc < td:
                self._color.popleft()
                self.dropped["unpaired_color"] += 1
            else:
                self._depth.popleft()
                self.dropped["unpaired_depth"] += 1
        return out

    def _frame(self, t: int, recv: int, cmsg: Any, dmsg: Any) -> RgbdFrame | None:
        if self.info is None:
            self.dropped["no_camera_info"] += 1
            return None
        try:
            rgb = decode_rgb(cmsg)
            depth = decode_depth(dmsg, self.max_depth_m, self.min_depth_m)
        except (ValueError, AttributeError) as exc:
            self._problem(f"{self.camera}: {exc}")
            return None
        intr = self.info
        f = RgbdFrame(t, recv, optical_frame_id(self.camera), rgb, depth, intr, self.mount,
                      device_time=t, sequence=self._seq)
        problem = frame_problem(f)
        if problem is not None:
            self._problem(f"{self.camera}: {problem}")
            return None
        self._seq += 1
        return f


def frames_from_messages(messages: Iterable[tuple[str, Any, int | None]],
                         assembler: RgbdAssembler) -> Iterator[RgbdFrame]:
    """``(role, msg, log_ns)`` in log order → RgbdFrames, lazily."""
    for role, msg, log_ns in messages:
        yield from assembler.add(role, msg, log_ns)


def read_bag_frames(path: str | Path, color_topic: str, depth_topic: str, info_topic: str,
                    assembler: RgbdAssembler) -> Iterator[RgbdFrame]:
    """RgbdFrames from a bag on disk (rosbag2 sqlite3/MCAP or ROS 1), via rosbags AnyReader."""
    from rosbags.highlevel import AnyReader

    roles = {color_topic: "color", depth_topic: "depth", info_topic: "info"}
    with AnyReader([Path(path)]) as reader:
        conns = [c for c in reader.connections if c.topic in roles]
        missing = set(roles) - {c.topic for c in conns}
        if missing:
            raise ValueError(f"{path}: topics not in the bag: {', '.join(sorted(missing))}")
        for conn, t, raw in reader.messages(connections=conns):
            yield from assembler.add(roles[conn.topic], reader.deserialize(raw, conn.msgtype), t)


# --------------------------------------------------------------------------- the component


class RecordedCameraOptions(BaseModel):
    """Options of a ``driver: recorded_camera`` device."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    rate: float = Field(1.0, gt=0, description="playback speed: 2 plays twice as fast")
    loop: bool = False
    start_delay_s: float = Field(0.0, ge=0)
    fps: float = Field(30.0, gt=0, description="poll rate when the source is a SampleSource")
    color_topic: str = "/camera/color/image_raw"
    depth_topic: str = "/camera/aligned_depth_to_color/image_raw"
    info_topic: str = "/camera/color/camera_info"
    pair_tolerance_ms: float = Field(10.0, ge=0)
    min_depth_m: float = Field(0.0, ge=0)
    max_depth_m: float = Field(math.inf, gt=0)


class RecordedCamera(Component):
    """``driver: recorded_camera`` — publishes recorded RgbdFrames at their recorded timing.

    ``source``: an iterable of RgbdFrame in stamp order (a list, a generator, or a callable
    returning a fresh iterator, which ``loop`` needs), or a SampleSource. Without one, the
    device URL ``file:///path/to/bag`` is read with :func:`read_bag_frames`.
    """

    def __init__(self, name: str, device: Device, source: Any = None) -> None:
        super().__init__(name)
        self.device = device
        self.opts = validate_options(RecordedCameraOptions, name, device.options)
        self.mount = device.mount.pose()
        self.topic = f"/{name}/rgbd"
        self.frame_id = optical_frame_id(name)
        self.counts = {"frames": 0, "bad_frames": 0, "out_of_order": 0, "loops": 0}
        self.finished = False
        self._source = source if source is not None else self._bag_source()
        self._it: Iterator[RgbdFrame] | None = None
        self._first_ns = 0
        self._start_ns = 0
        self._last_stamp: int | None = None
        self._seq = 0

    def _bag_source(self) -> Any:
        parts = urlsplit(self.device.url)
        if parts.scheme != "file":
            raise UserError(f"{self.name}: a recorded camera needs a source or a file:// URL, "
                            f"got {self.device.url!r}")
        path = unquote(parts.netloc + parts.path)
        o = self.opts

        def frames() -> Iterator[RgbdFrame]:
            asm = RgbdAssembler(self.name, self.mount, int(o.pair_tolerance_ms * NS_PER_MS),
                                o.max_depth_m, o.min_depth_m)
            return read_bag_frames(path, o.color_topic, o.depth_topic, o.info_topic, asm)

        return frames

    # -- lifecycle ----------------------------------------------------------------------
    def on_start(self) -> None:
        if hasattr(self._source, "sample") and not _iterable(self._source):
            self.every(1.0 / self.opts.fps, self._poll)
            return
        self._start_ns = self.now_ns() + int(round(self.opts.start_delay_s * NS_PER_S))
        self._open()
        self._schedule_next()

    def _open(self) -> None:
        src = self._source
        self._it = iter(src() if callable(src) else src)
        self._last_stamp = None

    def _next_frame(self) -> RgbdFrame | None:
        assert self._it is not None
        while True:
            try:
                f = next(self._it)
            except StopIteration:
                return None
            except Exception as exc:  # an unreadable recording ends playback, loudly
                self._bad(f"recording cannot be read further: {exc}")
                return None
            if not isinstance(f, RgbdFrame) or (why := frame_problem(f)) is not None:
                self._bad(why if isinstance(f, RgbdFrame) else
                          f"source gave {type(f).__name__}, expected RgbdFrame")
                continue
            if self._last_stamp is not None and f.stamp_ns < self._last_stamp:
                self.counts["out_of_order"] += 1
                continue
            return f

    def _schedule_next(self) -> None:
        f = self._next_frame()
        if f is None and self.opts.loop and self.counts["frames"] > 0:
            self.counts["loops"] += 1
            # the next pass starts one median-ish period after the last frame played
            self._start_ns = self.now_ns() + int(NS_PER_S / self.opts.fps)
            self._open()
            f = self._next_frame()
        if f is None:
            self.finished = True
            self.report(DiagnosticLevel.OK, "recording finished", **self.counts)
            return
        if self._last_stamp is None:
            self._first_ns = f.stamp_ns
        self._last_stamp = f.stamp_ns
        # acquisition and arrival both keep their recorded offsets (scaled by the rate), so
        # the recorded latency survives; the frame is published when it "arrives"
        stamp = self._start_ns + int(round((f.stamp_ns - self._first_ns) / self.opts.rate))
        due = self._start_ns + int(round((max(f.recv_ns, f.stamp_ns) - self._first_ns) / self.opts.rate))
        h = self.runtime.scheduler.call_at(max(due, self.now_ns()), self._play, f, stamp,
                                           owner=self.name)
        self._timers.append(h)
        if len(self._timers) > 64:  # played handles are done; keep the list short
            self._timers = self._timers[-8:]

    def _play(self, f: RgbdFrame, stamp: int) -> None:
        now = self.now_ns()
        out = replace(f, stamp_ns=min(stamp, now), recv_ns=now, frame_id=self.frame_id,
                      mount=self.mount, device_time=f.stamp_ns, sequence=self._seq)
        self._seq += 1
        self.counts["frames"] += 1
        self.publish(self.topic, out)
        self._schedule_next()

    def _poll(self) -> None:
        f = self._source.sample(self.now_ns())
        if f is None:
            return
        if not isinstance(f, RgbdFrame) or (why := frame_problem(f)) is not None:
            self._bad(why if isinstance(f, RgbdFrame) else f"source gave {type(f).__name__}")
            return
        self.counts["frames"] += 1
        self.publish(self.topic, replace(f, frame_id=self.frame_id, mount=self.mount))

    def _bad(self, why: str | None) -> None:
        self.counts["bad_frames"] += 1
        self.report(DiagnosticLevel.WARN, f"bad recorded frame: {why}")


def _iterable(obj: Any) -> bool:
    return callable(obj) or hasattr(obj, "__iter__")
