"""Intel RealSense (D435i and kin) through pyrealsense2 — an optional backend.

``pip install agrihil[realsense]`` adds pyrealsense2; without it this module still imports
(config validation and the conversions work in CI) and the component reports one line
saying what to install.

Same split as the OAK driver:

- **conversions** (plain functions): librealsense intrinsics → :class:`CameraIntrinsics`
  (distortion model names mapped to the stack's), z16 depth × depth scale → float32 m with
  NaN, BGR/RGB colour, and librealsense timestamps → the stack's monotonic clock.
- :class:`RealsenseDevice`: the thin class that touches pyrealsense2 — a live camera by
  serial, or a ``.bag`` file recorded by the RealSense Viewer / ``rs-record`` (played back
  with ``enable_device_from_file``, not in real time: the component paces it); depth is
  aligned to colour with ``rs.align(rs.stream.color)``; accel + gyro as motion streams.
- :class:`RealsenseCamera`: the component (live mode), publishing ``/<name>/rgbd``.

Time: with global time enabled (the default), librealsense stamps frames in host system
time (ms since the Unix epoch) corrected for the device clock. The stack's clock is
monotonic, so the stamp is moved across by the system-minus-monotonic offset read at
arrival; a hardware-clock stamp (global time off) cannot be mapped and the arrival time is
used, with the raw value kept in ``device_time``.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any, Literal
from urllib.parse import unquote, urlsplit

import numpy as np
from pydantic import BaseModel, ConfigDict, Field

from agrihil.clock import NS_PER_MS, NS_PER_S, WallClock
from agrihil.config import Device, validate_options
from agrihil.drivers.camera.live_base import LiveCamera
from agrihil.drivers.camera.convert import (depth_u16_to_m, frame_problem, normalise_distortion,
                                            with_calibrated_intrinsics)
from agrihil.drivers.camera.frames import optical_frame_id
from agrihil.errors import UserError
from agrihil.messages import CameraIntrinsics, DiagnosticLevel, ImuSample, Pose, RgbdFrame

INSTALL_HINT = ("pyrealsense2 is not installed: `pip install agrihil[realsense]` "
                "(or `pip install pyrealsense2`) to use a RealSense camera")


def import_pyrealsense2() -> Any:
    """pyrealsense2, or a UserError saying in one line how to install it."""
    try:
        import pyrealsense2 as rs  # type: ignore[import-not-found]
    except ImportError:
        raise UserError(INSTALL_HINT) from None
    return rs


class RealsenseOptions(BaseModel):
    """``devices.<name>.options`` of a ``driver: realsense`` device."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    rgb_resolution: tuple[int, int] = (1280, 720)
    depth_resolution: tuple[int, int] = (848, 480)
    fps: int = Field(30, gt=0, le=90)
    visual_preset: Literal["default", "high_accuracy", "high_density", "medium_density"] = "default"
    min_depth_m: float = Field(0.2, ge=0)
    max_depth_m: float = Field(10.0, gt=0)
    imu: bool = Field(True, description="accel + gyro motion streams (D435i, D455)")
    stale_after_s: float = Field(2.0, gt=0)


# --------------------------------------------------------------------------- conversions

# librealsense rs2_distortion names → the stack's. Brown–Conrady and its "modified" variant
# are the OpenCV pinhole model (the modified one applies tangential terms to the radially
# distorted point; the difference is below a pixel for D400 lenses). "inverse" Brown–Conrady
# coefficients undistort (pixel → ideal), which depth_cloud handles as its own model.
_RS_MODELS = {"none": "none", "brown_conrady": "plumb_bob", "modified_brown_conrady": "plumb_bob",
              "inverse_brown_conrady": "inverse_brown_conrady", "kannala_brandt4": "equidistant",
              "ftheta": "unsupported"}


def distortion_from_rs(model_name: str, coeffs: Sequence[float]) -> tuple[str, tuple[float, ...]]:
    name = model_name.rsplit(".", 1)[-1].lower()
    ours = _RS_MODELS.get(name)
    if ours is None or ours == "unsupported":
        raise ValueError(f"RealSense distortion model {model_name!r} is not supported")
    if ours == "inverse_brown_conrady":
        c = tuple(float(x) for x in coeffs[:5])
        return ("none", ()) if not any(c) else (ours, c)
    return normalise_distortion(ours, coeffs)


def intrinsics_from_rs(intr: Any) -> CameraIntrinsics:
    """An ``rs.intrinsics`` (width height fx fy ppx ppy model coeffs) → CameraIntrinsics."""
    model, d = distortion_from_rs(str(intr.model), list(intr.coeffs))
    return CameraIntrinsics(int(intr.width), int(intr.height), float(intr.fx), float(intr.fy),
                            float(intr.ppx), float(intr.ppy), model, d)


def rs_stamp_ns(ts_ms: float, domain: str, unix_now_ns: int, mono_now_ns: int) -> tuple[int, bool]:
    """A librealsense frame timestamp → (stack monotonic ns, mapped?).

    ``global_time`` and ``system_time`` stamps are host system time in ms: shift them by
    the system − monotonic offset. ``hardware_clock`` stamps are device uptime and cannot
    be mapped without a sync model: return the arrival time, unmapped.
    """
    d = domain.rsplit(".", 1)[-1].lower()
    if d in ("global_time", "system_time"):
        return int(round(ts_ms * NS_PER_MS)) - (unix_now_ns - mono_now_ns), True
    return mono_now_ns, False


def rgbd_from_rs_arrays(camera: str, color: np.ndarray, color_format: str, depth_z16: np.ndarray,
                        depth_scale_m: float, intrinsics: CameraIntrinsics, mount: Pose,
                        stamp_ns: int, recv_ns: int, device_time: int | None, sequence: int | None,
                        imu: tuple[ImuSample, ...] = (), min_depth_m: float = 0.0,
                        max_depth_m: float = math.inf) -> RgbdFrame:
    """Aligned RealSense colour + z16 depth → RgbdFrame (depth × scale → metres, NaN = 0)."""
    fmt = color_format.rsplit(".", 1)[-1].lower()
    if fmt in ("bgr8", "bgra8"):
        rgb = np.ascontiguousarray(color[..., 2::-1])
    elif fmt in ("rgb8", "rgba8"):
        rgb = np.ascontiguousarray(color[..., :3])
    elif fmt in ("y8", "mono8"):
        rgb = np.repeat(color[..., None], 3, axis=2)
    else:
        raise ValueError(f"colour format {color_format!r}: expected rgb8, bgr8, rgba8, bgra8 or y8")
    return RgbdFrame(int(stamp_ns), int(recv_ns), optical_frame_id(camera), rgb,
                     depth_u16_to_m(depth_z16, depth_scale_m, max_depth_m, min_depth_m),
                     intrinsics, mount, imu=imu, device_time=device_time, sequence=sequence)


def parse_realsense_url(url: str) -> tuple[str | None, str | None]:
    """``realsense://`` → (None, None); ``realsense://<serial>`` → (serial, None);
    ``file:///path/run.bag`` → (None, path)."""
    p = urlsplit(url)
    if p.scheme == "file":
        return None, unquote(p.netloc + p.path)
    ident = (p.netloc or p.path.lstrip("/")).strip()
    return ident or None, None


# --------------------------------------------------------------------------- the device


@dataclass
class RsReading:
    color: np.ndarray
    color_format: str
    depth: np.ndarray
    ts_ms: float
    domain: str
    frame_number: int
    imu: list[tuple[float, str, tuple[float, float, float]]]  # (ts_ms, accel|gyro, xyz)


class RealsenseDevice:
    """The only code that touches pyrealsense2. Needs a camera or a .bag file."""

    def __init__(self, opts: RealsenseOptions, serial: str | None, bag: str | None) -> None:
        self.opts, self.serial, self.bag = opts, serial, bag
        self.intrinsics: CameraIntrinsics | None = None
        self.depth_scale_m = 0.001
        self.info: dict[str, str] = {}
        self._rs: Any = None
        self._pipe: Any = None
        self._align: Any = None

    def open(self) -> None:
        rs = self._rs = import_pyrealsense2()
        o = self.opts
        cfg = rs.config()
        if self.bag:
            cfg.enable_device_from_file(self.bag, repeat_playback=False)
        elif self.serial:
            cfg.enable_device(self.serial)
        if not self.bag:  # a bag's streams are what was recorded
            cfg.enable_stream(rs.stream.color, *o.rgb_resolution, rs.format.bgr8, o.fps)
            cfg.enable_stream(rs.stream.depth, *o.depth_resolution, rs.format.z16, o.fps)
            if o.imu:
                cfg.enable_stream(rs.stream.accel)
                cfg.enable_stream(rs.stream.gyro)
        self._pipe = rs.pipeline()
        profile = self._pipe.start(cfg)
        dev = profile.get_device()
        if self.bag:
            dev.as_playback().set_real_time(False)  # the component paces playback
        depth_sensor = dev.first_depth_sensor()
        self.depth_scale_m = float(depth_sensor.get_depth_scale())
        if not self.bag and o.visual_preset != "default" and \
                depth_sensor.supports(rs.option.visual_preset):
            presets = {"high_accuracy": 3, "high_density": 4, "medium_density": 5}
            depth_sensor.set_option(rs.option.visual_preset, presets[o.visual_preset])
        self._align = rs.align(rs.stream.color)
        color_profile = profile.get_stream(rs.stream.color).as_video_stream_profile()
        self.intrinsics = intrinsics_from_rs(color_profile.get_intrinsics())
        self.info = {"device": dev.get_info(rs.camera_info.name),
                     "serial": dev.get_info(rs.camera_info.serial_number)}

    def read(self, timeout_s: float) -> RsReading | None:
        rs = self._rs
        ok, frames = self._pipe.try_wait_for_frames(int(timeout_s * 1000))
        if not ok:
            return None
        imu = []
        for f in frames:
            if f.is_motion_frame():
                v = f.as_motion_frame().get_motion_data()
                kind = "gyro" if f.get_profile().stream_type() == rs.stream.gyro else "accel"
                imu.append((f.get_timestamp(), kind, (v.x, v.y, v.z)))
        aligned = self._align.process(frames)
        c, d = aligned.get_color_frame(), aligned.get_depth_frame()
        if not c or not d:
            return None
        return RsReading(np.asanyarray(c.get_data()).copy(), str(c.get_profile().format()),
                         np.asanyarray(d.get_data()).copy(), c.get_timestamp(),
                         str(c.get_frame_timestamp_domain()), c.get_frame_number(), imu)

    def close(self) -> None:
        try:
            self._pipe.stop()
        except Exception:  # already gone
            pass


def imu_from_rs(entries: Sequence[tuple[float, str, tuple[float, float, float]]],
                frame_id: str, to_stack: Callable[[float], int], recv_ns: int) -> tuple[ImuSample, ...]:
    """Motion frames (ts_ms, 'accel' | 'gyro', xyz) → ImuSamples. librealsense motion axes
    are the depth camera's optical axes (x right, y down, z forward), so no rotation."""
    out = []
    for ts, kind, v in entries:
        t = to_stack(ts)
        vec = (float(v[0]), float(v[1]), float(v[2]))
        out.append(ImuSample(t, recv_ns, frame_id,
                             angular_velocity=vec if kind == "gyro" else None,
                             linear_acceleration=vec if kind == "accel" else None))
    return tuple(out)


# --------------------------------------------------------------------------- the component


class RealsenseCamera(LiveCamera):
    """``driver: realsense`` — RgbdFrame on ``/<name>/rgbd`` from a RealSense or a .bag."""

    def __init__(self, name: str, device: Device,
                 device_factory: Callable[..., Any] = RealsenseDevice) -> None:
        super().__init__(name, device, extra_counters=("unmapped_stamps",))
        self.opts = validate_options(RealsenseOptions, name, device.options)
        self.serial, self.bag = parse_realsense_url(device.url)
        self._factory = device_factory

    def on_start(self) -> None:
        if self.runtime.mode != "live":
            self.report(DiagnosticLevel.ERROR, "a RealSense runs only in live mode; in lockstep "
                        "use emulate: true or a recorded camera")
            return
        self._stop_evt.clear()
        self.runtime.spawn(self._reader, f"{self.name}-realsense")

    def on_stop(self) -> None:
        self._stop_evt.set()

    def _reader(self) -> None:
        while not self._stop_evt.is_set():
            dev = self._factory(self.opts, self.serial, self.bag)
            try:
                dev.open()
            except Exception as exc:  # not installed, no camera, bad bag: one line, retry
                self._hand(self._problem, f"cannot open RealSense: {exc}")
                if isinstance(exc, UserError) or self.bag:
                    return  # retrying will not install a package or mend a file
                self._stop_evt.wait(2.0)
                continue
            try:
                self._stream(dev)
            finally:
                dev.close()
            if self.bag:
                return

    def _stream(self, dev: Any) -> None:
        last = self._clock.now_ns()
        prev_stamp = None
        while not self._stop_evt.is_set():
            try:
                r = dev.read(0.2)
            except Exception as exc:
                self._hand(self._problem, f"RealSense read failed: {exc}")
                return
            mono, unix = self._clock.now_ns(), WallClock.unix_ns()
            if r is None:
                if mono - last > self.opts.stale_after_s * NS_PER_S:
                    if not self.bag:
                        self._hand(self._problem, "no frame; reopening")
                    return
                continue
            last = mono
            stamp, mapped = rs_stamp_ns(r.ts_ms, r.domain, unix, mono)
            if self.bag and prev_stamp is not None:  # pace a bag at its recorded rate
                self._stop_evt.wait(max(0.0, (stamp - prev_stamp) / NS_PER_S))
            prev_stamp = stamp
            try:
                imu = imu_from_rs(r.imu, optical_frame_id(self.name),
                                  lambda ts: rs_stamp_ns(ts, r.domain, unix, mono)[0], mono)
                frame = rgbd_from_rs_arrays(
                    self.name, r.color, r.color_format, r.depth, dev.depth_scale_m,
                    dev.intrinsics, self.mount, stamp, mono,
                    int(round(r.ts_ms * NS_PER_MS)), r.frame_number, imu,
                    self.opts.min_depth_m, self.opts.max_depth_m)
            except ValueError as exc:
                self._hand(self._bad, str(exc))
                continue
            self._hand(self._publish, frame, mapped)

    def _hand(self, fn: Callable[..., None], *args: Any) -> None:
        self.runtime.scheduler.call_soon(fn, *args, owner=self.name)

    def _publish(self, frame: RgbdFrame, mapped: bool) -> None:
        frame = with_calibrated_intrinsics(frame, self.device.intrinsics)
        if (why := frame_problem(frame)) is not None:
            self._bad(why)
            return
        if not mapped:
            self.counts["unmapped_stamps"] += 1
        self.counts["frames"] += 1
        self.publish(self.topic, frame)

