"""Luxonis OAK stereo camera through depthai v3: colour + depth aligned to colour + IMU.

Three parts, so that everything but the USB link is tested without a camera:

- **conversions** (plain functions): depthai timestamps → integer ns, calibration →
  :class:`CameraIntrinsics` (scaled to the output size, distortion in the stack's names),
  depthai IMU packets → :class:`ImuSample` in the camera's optical frame, and the arrays of
  one colour/depth pair → :class:`RgbdFrame`. Tests call them with arrays, and with
  ``dai.ImgFrame`` / ``dai.CalibrationHandler`` objects built on the host (depthai creates
  those without a device).
- :class:`OakDevice`: the one thin class that touches the device — builds the v3 pipeline
  (``Camera`` nodes on CAM_A/B/C, ``StereoDepth`` with a preset, subpixel, LR check and
  confidence threshold, depth aligned to CAM_A by ``StereoDepth.setDepthAlign`` on RVC2 or
  an ``ImageAlign`` node on RVC4, a ``Sync`` node pairing colour and depth, the ``IMU``
  node), reads the calibration, and hands back raw depthai messages.
- :class:`DepthaiCamera`: the runtime component. A reader thread (live mode only) blocks on
  the device queues, converts, and hands each frame to the scheduler with ``call_soon``; it
  publishes ``/<name>/rgbd`` and a Diagnostic every second, and reopens the device after a
  disconnect.

Time: ``ImgFrame.getTimestamp()`` is depthai's host-synchronised time, i.e. the device clock
mapped onto the host's ``std::chrono::steady_clock`` by depthai's own clock sync. On Linux
that is CLOCK_MONOTONIC, the same base as :class:`agrihil.clock.WallClock`, so it is used
as ``stamp_ns`` directly (mid-exposure); the raw device clock goes to ``device_time``.
"""

from __future__ import annotations

import datetime as _dt
import logging
import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any, Literal
from urllib.parse import urlsplit

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, field_validator, model_validator

from agrihil.clock import NS_PER_S
from agrihil.config import Device, validate_options
from agrihil.drivers.camera.live_base import LiveCamera
from agrihil.drivers.camera.convert import (depth_u16_to_m, frame_problem, normalise_distortion,
                                            with_calibrated_intrinsics)
from agrihil.drivers.camera.frames import optical_frame_id
from agrihil.messages import CameraIntrinsics, DiagnosticLevel, ImuSample, Pose, RgbdFrame

log = logging.getLogger("agrihil.camera")

DepthPreset = Literal["DEFAULT", "FAST_ACCURACY", "FAST_DENSITY", "HIGH_DETAIL", "ROBOTICS",
                      "FACE", "DENSITY", "ACCURACY"]


class DepthaiOptions(BaseModel):
    """``devices.<name>.options`` of a ``driver: depthai`` device."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    rgb_resolution: tuple[int, int] = Field((1280, 720), description="colour (and aligned depth) width, height")
    mono_resolution: tuple[int, int] = Field((640, 400), description="stereo pair width, height")
    fps: float = Field(30.0, gt=0, le=120)
    depth_preset: DepthPreset = "DEFAULT"
    subpixel: bool = True
    extended_disparity: bool = False
    lr_check: bool = True
    confidence_threshold: int = Field(200, ge=0, le=255,
                                      description="disparities less confident than this are dropped (0..255)")
    min_depth_m: float = Field(0.2, ge=0)
    max_depth_m: float = Field(20.0, gt=0)
    undistort_rgb: bool = Field(True, description="undistort colour on the device so depth aligns exactly")
    imu_rate_hz: int = Field(200, ge=0, le=1000, description="accelerometer + gyro rate; 0 disables")
    queue_size: int = Field(4, ge=1, le=64)
    stale_after_s: float = Field(2.0, gt=0, description="no frame for this long: reopen the device")

    @field_validator("rgb_resolution", "mono_resolution")
    @classmethod
    def _sizes(cls, v: tuple[int, int]) -> tuple[int, int]:
        w, h = v
        if not (16 <= w <= 4056 and 16 <= h <= 3040):
            raise ValueError(f"{w}x{h} is not a camera output size (16..4056 x 16..3040)")
        if w % 16:  # StereoDepth's aligned output (RVC2) needs it
            raise ValueError(f"width {w} must be a multiple of 16 for depth aligned to colour")
        return v

    @model_validator(mode="after")
    def _depth_range(self) -> DepthaiOptions:
        if self.min_depth_m >= self.max_depth_m:
            raise ValueError(f"min_depth_m {self.min_depth_m} must be below max_depth_m {self.max_depth_m}")
        return self


# --------------------------------------------------------------------------- conversions


def timedelta_ns(td: _dt.timedelta) -> int:
    """A depthai timestamp (``datetime.timedelta``, µs resolution) → integer nanoseconds."""
    return ((td.days * 86_400 + td.seconds) * 1_000_000 + td.microseconds) * 1_000


def distortion_from_dai(model_name: str, coeffs: Sequence[float]) -> tuple[str, tuple[float, ...]]:
    """depthai ``CameraModel`` name + coefficients → the stack's (model, coefficients).

    depthai orders Perspective coefficients k1 k2 p1 p2 k3 k4 k5 k6 s1 s2 s3 s4 τx τy — the
    OpenCV order — and Fisheye as k1..k4 (OpenCV fisheye = ROS ``equidistant``).
    """
    name = model_name.rsplit(".", 1)[-1].lower()
    if name == "perspective":
        return normalise_distortion("rational_polynomial", tuple(coeffs))
    if name == "fisheye":
        return normalise_distortion("equidistant", tuple(coeffs))
    raise ValueError(f"depthai camera model {model_name!r} is not supported (Perspective or Fisheye)")


def intrinsics_from_matrix(k: Sequence[Sequence[float]], width: int, height: int,
                           model_name: str = "Perspective", coeffs: Sequence[float] = (),
                           undistorted: bool = False) -> CameraIntrinsics:
    """A 3x3 K (depthai returns lists) + distortion → CameraIntrinsics."""
    model, d = ("none", ()) if undistorted else distortion_from_dai(model_name, coeffs)
    return CameraIntrinsics(int(width), int(height), float(k[0][0]), float(k[1][1]),
                            float(k[0][2]), float(k[1][2]), model, d)


def intrinsics_from_calibration(calib: Any, socket: Any, width: int, height: int,
                                undistorted: bool = False) -> CameraIntrinsics:
    """Intrinsics of ``socket`` at the output size from a ``dai.CalibrationHandler``.

    ``getCameraIntrinsics(socket, w, h)`` scales K from the calibrated resolution and, when
    the aspect ratio differs, crops like the Camera node's default CROP resize mode.
    """
    k = calib.getCameraIntrinsics(socket, int(width), int(height))
    return intrinsics_from_matrix(k, width, height, str(calib.getDistortionModel(socket)),
                                  calib.getDistortionCoefficients(socket), undistorted)


def intrinsics_from_transformation(tr: Any, undistorted: bool = False) -> CameraIntrinsics | None:
    """Intrinsics a v3 ``ImgFrame.getTransformation()`` carries (exact for the crop and scale
    the device applied), or None when the frame has none (host-made frames)."""
    if tr is None or not tr.isValid():
        return None
    w, h = tr.getSize()
    return intrinsics_from_matrix(tr.getIntrinsicMatrix(), w, h, str(tr.getDistortionModel()),
                                  tr.getDistortionCoefficients(), undistorted)


def rotation_from_extrinsics(m: Sequence[Sequence[float]]) -> np.ndarray:
    """The 3x3 rotation of a depthai 4x4 extrinsics matrix (translation is not needed for
    rotating IMU vectors)."""
    return np.asarray(m, dtype=np.float64)[:3, :3]


def imu_samples_from_packets(packets: Sequence[Any], frame_id: str,
                             r_cam_imu: np.ndarray | None = None,
                             recv_ns: int | None = None) -> tuple[ImuSample, ...]:
    """depthai ``IMUPacket``s (accelerometer + gyroscope reports) → ImuSamples.

    Vectors are rotated into the camera's optical frame with ``r_cam_imu`` (from
    ``CalibrationHandler.getImuToCameraExtrinsics``); stamps are the accelerometer report's
    host-synchronised time, ``device_time`` its device time in ns.
    """
    r = np.eye(3) if r_cam_imu is None else np.asarray(r_cam_imu, dtype=np.float64)
    out = []
    for p in packets:
        a, g = p.acceleroMeter, p.gyroscope
        acc = r @ np.array([a.x, a.y, a.z], dtype=np.float64)
        gyr = r @ np.array([g.x, g.y, g.z], dtype=np.float64)
        stamp = timedelta_ns(a.getTimestamp())
        out.append(ImuSample(
            stamp_ns=stamp, recv_ns=stamp if recv_ns is None else recv_ns, frame_id=frame_id,
            angular_velocity=(float(gyr[0]), float(gyr[1]), float(gyr[2])),
            linear_acceleration=(float(acc[0]), float(acc[1]), float(acc[2])),
            packet_counter=int(a.sequence), device_time=timedelta_ns(a.getTimestampDevice())))
    return tuple(out)


def rgbd_from_arrays(camera: str, bgr: np.ndarray, depth_mm: np.ndarray,
                     intrinsics: CameraIntrinsics, mount: Pose, stamp_ns: int, recv_ns: int,
                     device_ns: int | None = None, sequence: int | None = None,
                     imu: tuple[ImuSample, ...] = (), min_depth_m: float = 0.0,
                     max_depth_m: float = math.inf) -> RgbdFrame:
    """One aligned OAK pair → RgbdFrame: BGR (as depthai's ``getCvFrame``) → RGB, uint16 mm
    → float32 m with NaN for 0 (no match) and out-of-range values."""
    rgb = np.ascontiguousarray(bgr[..., ::-1]) if bgr.ndim == 3 else np.repeat(bgr[..., None], 3, 2)
    return RgbdFrame(
        stamp_ns=int(stamp_ns), recv_ns=int(recv_ns), frame_id=optical_frame_id(camera),
        rgb=rgb, depth=depth_u16_to_m(depth_mm, 0.001, max_depth_m, min_depth_m),
        intrinsics=intrinsics, mount=mount, imu=imu, device_time=device_ns, sequence=sequence)


def frame_time_ns(img: Any) -> tuple[int, int]:
    """(host-synchronised mid-exposure ns, device ns) of a ``dai.ImgFrame``."""
    import depthai as dai

    mid = dai.CameraExposureOffset.MIDDLE
    return timedelta_ns(img.getTimestamp(mid)), timedelta_ns(img.getTimestampDevice(mid))


def rgbd_from_dai(camera: str, rgb_frame: Any, depth_frame: Any, calib_intrinsics: CameraIntrinsics,
                  mount: Pose, recv_ns: int, imu: tuple[ImuSample, ...] = (),
                  opts: DepthaiOptions = DepthaiOptions()) -> RgbdFrame:
    """A synced ``dai.ImgFrame`` pair (colour, depth aligned to colour) → RgbdFrame.

    Intrinsics come from the colour frame's own transformation when it has one (exact for
    the device's crop/scale), else ``calib_intrinsics``, scaled to the frame's size.
    """
    stamp, dev = frame_time_ns(rgb_frame)
    bgr = rgb_frame.getCvFrame()
    depth = depth_frame.getFrame()
    intr = intrinsics_from_transformation(rgb_frame.getTransformation(), opts.undistort_rgb)
    if intr is None or (intr.width, intr.height) != (bgr.shape[1], bgr.shape[0]):
        intr = calib_intrinsics
    return rgbd_from_arrays(camera, bgr, depth, intr, mount, stamp, recv_ns, dev,
                            int(rgb_frame.getSequenceNum()), imu, opts.min_depth_m,
                            opts.max_depth_m)


def parse_device_id(url: str) -> str | None:
    """``depthai://`` → None (first device found); ``depthai://<MXID or IP>`` → that id."""
    parts = urlsplit(url)
    ident = (parts.netloc or parts.path.lstrip("/")).strip()
    return ident or None


# --------------------------------------------------------------------------- the device


def _looks_like_ip(ident: str | None) -> bool:
    """PoE OAKs given by address are opened directly (they may not answer discovery)."""
    parts = (ident or "").split(".")
    return len(parts) == 4 and all(p.isdigit() for p in parts)


@dataclass
class OakReading:
    rgb: Any  # dai.ImgFrame, colour
    depth: Any  # dai.ImgFrame, uint16 mm aligned to colour
    imu_packets: list[Any]


class OakDevice:
    """The only code that talks to an OAK. Needs a device; nothing here runs in CI."""

    def __init__(self, opts: DepthaiOptions, device_id: str | None) -> None:
        self.opts = opts
        self.device_id = device_id
        self.intrinsics: CameraIntrinsics | None = None
        self.r_cam_imu: np.ndarray | None = None
        self.info: dict[str, str] = {}
        self._pipeline: Any = None
        self._device: Any = None
        self._q_sync: Any = None
        self._q_imu: Any = None

    @staticmethod
    def available() -> list[str]:
        """Ids of the OAKs depthai can see (empty when none, or no USB access)."""
        import depthai as dai

        try:
            return [d.getDeviceId() for d in dai.Device.getAllAvailableDevices()]
        except RuntimeError:
            return []

    def open(self) -> None:
        import depthai as dai

        o = self.opts
        # dai.Device() blocks for seconds searching; ask the (fast) device list first, so a
        # missing camera is one prompt line and the reader thread never sits in a long C++
        # call (a thread inside depthai at interpreter exit aborts the process)
        if not _looks_like_ip(self.device_id):
            seen = self.available()
            if not seen:
                raise RuntimeError("no OAK found (X_LINK_DEVICE_NOT_FOUND)")
            if self.device_id and self.device_id not in seen:
                raise RuntimeError(f"OAK {self.device_id} not found; attached: {', '.join(seen)}")
        self._device = dai.Device(dai.DeviceInfo(self.device_id)) if self.device_id else dai.Device()
        p = dai.Pipeline(self._device)
        cam = p.create(dai.node.Camera).build(dai.CameraBoardSocket.CAM_A)
        rgb_out = cam.requestOutput(tuple(o.rgb_resolution), type=dai.ImgFrame.Type.BGR888i,
                                    fps=o.fps, enableUndistortion=o.undistort_rgb)
        left = p.create(dai.node.Camera).build(dai.CameraBoardSocket.CAM_B)
        right = p.create(dai.node.Camera).build(dai.CameraBoardSocket.CAM_C)
        stereo = p.create(dai.node.StereoDepth).build(
            left.requestOutput(tuple(o.mono_resolution), fps=o.fps),
            right.requestOutput(tuple(o.mono_resolution), fps=o.fps),
            presetMode=dai.node.StereoDepth.PresetMode.__members__[o.depth_preset])
        stereo.setSubpixel(o.subpixel)
        stereo.setLeftRightCheck(o.lr_check)
        stereo.setExtendedDisparity(o.extended_disparity)
        stereo.initialConfig.setConfidenceThreshold(o.confidence_threshold)
        sync = p.create(dai.node.Sync)
        sync.setSyncThreshold(_dt.timedelta(seconds=0.5 / o.fps))
        if self._device.getPlatform() == dai.Platform.RVC2:
            stereo.setDepthAlign(dai.CameraBoardSocket.CAM_A)
            stereo.setOutputSize(*o.rgb_resolution)
            stereo.depth.link(sync.inputs["depth"])
        else:  # RVC4: StereoDepth cannot align to colour itself
            align = p.create(dai.node.ImageAlign)
            stereo.depth.link(align.input)
            rgb_out.link(align.inputAlignTo)
            align.outputAligned.link(sync.inputs["depth"])
        rgb_out.link(sync.inputs["rgb"])
        self._q_sync = sync.out.createOutputQueue(maxSize=o.queue_size, blocking=False)
        imu_type = str(self._device.getConnectedIMU())
        use_imu = o.imu_rate_hz > 0 and imu_type.upper() not in ("", "NONE")
        if use_imu:
            imu = p.create(dai.node.IMU)
            imu.enableIMUSensor([dai.IMUSensor.ACCELEROMETER_RAW, dai.IMUSensor.GYROSCOPE_RAW],
                                o.imu_rate_hz)
            imu.setBatchReportThreshold(1)
            imu.setMaxBatchReports(10)
            self._q_imu = imu.out.createOutputQueue(maxSize=100, blocking=False)
        calib = self._device.readCalibration()
        w, h = o.rgb_resolution
        self.intrinsics = intrinsics_from_calibration(calib, dai.CameraBoardSocket.CAM_A, w, h,
                                                      o.undistort_rgb)
        if use_imu:
            try:
                self.r_cam_imu = rotation_from_extrinsics(
                    calib.getImuToCameraExtrinsics(dai.CameraBoardSocket.CAM_A))
            except RuntimeError:
                self.r_cam_imu = None  # no IMU extrinsics in EEPROM: samples stay in IMU axes
        self.info = {"device_id": self._device.getDeviceId(),
                     "platform": self._device.getPlatformAsString(),
                     "imu": imu_type if use_imu else "off",
                     "baseline_cm": f"{calib.getBaselineDistance():.2f}"}
        self._pipeline = p
        p.start()

    def read(self, timeout_s: float) -> OakReading | None:
        group = self._q_sync.get(_dt.timedelta(seconds=timeout_s))
        if group is None:
            return None
        imu = []
        if self._q_imu is not None:
            for m in self._q_imu.tryGetAll():
                imu.extend(m.packets)
        return OakReading(group["rgb"], group["depth"], imu)

    def close(self) -> None:
        for action in (lambda: self._pipeline.stop(), lambda: self._device.close()):
            try:
                action()
            except Exception:  # closing a device that already vanished must not raise
                pass


# --------------------------------------------------------------------------- the component


class DepthaiCamera(LiveCamera):
    """``driver: depthai`` — publishes RgbdFrame on ``/<name>/rgbd``. Live mode only.

    ``device_factory`` exists for tests (a fake device built from host-made depthai
    messages); on the vehicle it is :class:`OakDevice`.
    """

    def __init__(self, name: str, device: Device,
                 device_factory: Callable[[DepthaiOptions, str | None], Any] = OakDevice) -> None:
        super().__init__(name, device, extra_counters=("reconnects",))
        self.opts = validate_options(DepthaiOptions, name, device.options)
        self.device_id = parse_device_id(device.url)
        self._factory = device_factory
        self._window_frames = 0
        self._info: dict[str, str] = {}

    def on_start(self) -> None:
        if self.runtime.mode != "live":
            self.report(DiagnosticLevel.ERROR, "an OAK runs only in live mode; in lockstep use "
                        "emulate: true (the simulated camera) or a recorded camera")
            return
        self._stop_evt.clear()
        self.runtime.spawn(self._reader, f"{self.name}-depthai")
        self.every(1.0, self._diagnose)

    def on_stop(self) -> None:
        self._stop_evt.set()

    # -- reader thread (blocking depthai calls live here only) -------------------------
    def _reader(self) -> None:
        while not self._stop_evt.is_set():
            dev = self._factory(self.opts, self.device_id)
            try:
                dev.open()
            except Exception as exc:  # no device, busy, USB error: say so, retry
                dev.close()  # a half-built pipeline may hold the device
                self._hand(self._problem, f"cannot open OAK {self.device_id or '(first found)'}: {exc}")
                self._stop_evt.wait(2.0)
                continue
            self._hand(self._opened, dict(getattr(dev, "info", {})))
            try:
                self._stream(dev)
            finally:
                dev.close()
            if not self._stop_evt.is_set():
                self.counts["reconnects"] += 1
                self._stop_evt.wait(0.5)

    def _stream(self, dev: Any) -> None:
        last = self._clock.now_ns()
        imu_id = optical_frame_id(self.name)
        while not self._stop_evt.is_set():
            try:
                reading = dev.read(0.2)
            except Exception as exc:  # device unplugged mid-stream
                self._hand(self._problem, f"OAK read failed: {exc}")
                return
            now = self._clock.now_ns()
            if reading is None:
                if now - last > self.opts.stale_after_s * NS_PER_S:
                    self._hand(self._problem, f"no frame for {self.opts.stale_after_s:.1f} s; reopening")
                    return
                continue
            last = now
            try:
                imu = imu_samples_from_packets(reading.imu_packets, imu_id, dev.r_cam_imu, now)
                frame = rgbd_from_dai(self.name, reading.rgb, reading.depth, dev.intrinsics,
                                      self.mount, now, imu, self.opts)
            except Exception as exc:  # a malformed message is counted, not fatal
                self._hand(self._bad, f"frame conversion failed: {exc}")
                continue
            self._hand(self._publish, frame)

    def _hand(self, fn: Callable[..., None], *args: Any) -> None:
        self.runtime.scheduler.call_soon(fn, *args, owner=self.name)

    # -- scheduler thread ---------------------------------------------------------------
    def _publish(self, frame: RgbdFrame) -> None:
        frame = with_calibrated_intrinsics(frame, self.device.intrinsics)
        problem = frame_problem(frame)
        if problem is not None:
            self._bad(problem)
            return
        self.counts["frames"] += 1
        self._window_frames += 1
        self.publish(self.topic, frame)

    def _opened(self, info: dict[str, str]) -> None:
        self._info = info
        self.report(DiagnosticLevel.OK, "OAK streaming", **info)

    def _diagnose(self) -> None:
        fps = self._window_frames
        self._window_frames = 0
        if not self._info:  # not open yet: the open failure was already reported
            return
        level = DiagnosticLevel.OK if fps >= 0.5 * self.opts.fps else DiagnosticLevel.WARN
        self.report(level, "streaming" if level == DiagnosticLevel.OK else "frame rate low",
                    fps=fps, **self.counts, **self._info)
