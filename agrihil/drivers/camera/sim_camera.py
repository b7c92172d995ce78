"""Simulated RGB-D camera: the hook the simulator plugs into, and every camera's emulator.

A camera has no wire we can emulate (USB3 into a Myriad X), so its twin sits one level up:
at the configured frame rate :class:`SimulatedCamera` asks a
:class:`~agrihil.drivers.sources.SampleSource` for the frame the camera would see at
``t_ns`` — ``source.sample(t_ns) -> RgbdFrame | None``, rendered by the simulator (issue 7),
taken from a recording, or a fixed list in tests — and publishes it on ``/<name>/rgbd`` the
way a real driver would:

- ``stamp_ns`` = the acquisition time ``t_ns``; ``recv_ns`` = ``t_ns`` + latency (a mean
  and seeded jitter from the runtime's generator, so lockstep runs repeat exactly); the
  message is published at ``recv_ns``, so consumers see the latency;
- ``device_time`` = a device clock with an offset and drift (ppm), for clock-sync tests;
- ``frame_id`` and ``mount`` from the vehicle config (the source renders in the optical
  frame of that mount); depth outside the device's range becomes NaN;
- frames the source does not have are counted (``no_sample``), malformed ones are counted
  and named in one line (``bad_frames``), injected drops (``drop_pct``) are counted too.

What the source must return: an :class:`RgbdFrame` with ``rgb`` HxWx3 uint8, ``depth`` HxW
float32 metres along the optical axis (NaN = no measurement), ``intrinsics`` of that size,
optional ``confidence`` and ``imu``; its stamps are ignored (the camera stamps).

Registered as the emulator of every camera driver type (``agrihil.drivers.registry``): a
``depthai`` device with ``emulate: true`` becomes this class, reading the same ``fps`` and
depth range from the device's options and ignoring the options only the real device has.

:class:`GroundPlaneSource` renders flat ground with a checkerboard analytically — a stand-in
scene for tests and benchmarks until the simulator supplies real fields, and what a
``sim_camera`` built without a source (``resolution``, ``hfov_deg``) looks at.
"""

from __future__ import annotations

import math
from dataclasses import replace
import numpy as np
from pydantic import BaseModel, ConfigDict, Field

from agrihil.clock import NS_PER_MS, NS_PER_S
from agrihil.config import Device, DriverType, validate_options
from agrihil.drivers.camera.convert import frame_problem, with_calibrated_intrinsics
from agrihil.drivers.camera.frames import optical_frame_id, optical_to_base
from agrihil.drivers.sources import SampleSource
from agrihil.messages import CameraIntrinsics, DiagnosticLevel, Pose, RgbdFrame
from agrihil.runtime import Component


class SimCameraOptions(BaseModel):
    """Options of a ``driver: sim_camera`` device (or the same keys on an emulated camera)."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    fps: float = Field(30.0, gt=0, le=240)
    latency_ms: float = Field(0.0, ge=0, description="mean acquisition-to-arrival latency")
    jitter_ms: float = Field(0.0, ge=0, description="std-dev of the latency (seeded)")
    device_clock_offset_s: float = 0.0
    device_clock_drift_ppm: float = 0.0
    min_depth_m: float = Field(0.0, ge=0)
    max_depth_m: float = Field(math.inf, gt=0)
    drop_pct: float = Field(0.0, ge=0, le=100, description="inject frame drops (seeded)")
    # used only when no source is given: the camera then renders flat ground by itself
    resolution: tuple[int, int] = Field((640, 400), description="stand-alone scene: width, height")
    hfov_deg: float = Field(72.0, gt=0, lt=180, description="stand-alone scene: horizontal view")


class _LenientSimOptions(SimCameraOptions):
    model_config = ConfigDict(extra="ignore", frozen=True)


def sim_options(name: str, device: Device) -> SimCameraOptions:
    """Strict for ``sim_camera`` devices; for an emulated real camera, keep the keys both
    understand (fps, depth range) and ignore the rest (depth_preset, subpixel, ...)."""
    if device.driver == DriverType.SIM_CAMERA:
        return validate_options(SimCameraOptions, name, device.options)
    return validate_options(_LenientSimOptions, name, device.options)


class SimulatedCamera(Component):
    """``driver: sim_camera`` (and every camera's emulator): frames from a SampleSource."""

    def __init__(self, name: str, device: Device, source: SampleSource | None = None) -> None:
        super().__init__(name)
        self.device = device
        self.opts = sim_options(name, device)
        self.mount: Pose = device.mount.pose()
        # built as a driver (no simulator attached): look at flat ground, so a vehicle file
        # with a sim_camera runs on its own
        self.source = source if source is not None else GroundPlaneSource(
            pinhole(*self.opts.resolution, self.opts.hfov_deg), self.mount)
        self.topic = f"/{name}/rgbd"
        self.frame_id = optical_frame_id(name)
        self.period_ns = int(round(NS_PER_S / self.opts.fps))
        self.counts = {"frames": 0, "no_sample": 0, "bad_frames": 0, "dropped": 0}
        self._seq = 0
        self._window = 0
        self._t0: int | None = None

    def on_start(self) -> None:
        self._rng = self.runtime.rng(self.name)
        self._t0 = self.now_ns()
        self.every(self.period_ns / NS_PER_S, self._tick)
        self.every(1.0, self._diagnose)

    # -- per frame ----------------------------------------------------------------------
    def device_clock_ns(self, t_ns: int) -> int:
        """The camera's own clock at stack time ``t_ns``: offset + (1 + drift) · elapsed."""
        t0 = self._t0 or 0
        return int(round(self.opts.device_clock_offset_s * NS_PER_S
                         + (t_ns - t0) * (1.0 + self.opts.device_clock_drift_ppm * 1e-6)))

    def _latency_ns(self) -> int:
        lat = self.opts.latency_ms
        if self.opts.jitter_ms > 0:
            lat += float(self._rng.normal(0.0, self.opts.jitter_ms))
        return max(0, int(round(lat * NS_PER_MS)))

    def _tick(self) -> None:
        t = self.now_ns()
        if self.opts.drop_pct > 0 and self._rng.uniform(0, 100) < self.opts.drop_pct:
            self.counts["dropped"] += 1
            self._seq += 1  # a dropped frame still used a sequence number on the device
            return
        try:
            sample = self.source.sample(t)
        except Exception as exc:  # a broken source must not stop the camera
            self._bad(f"source failed at t={t} ns: {exc}")
            return
        if sample is None:
            self.counts["no_sample"] += 1
            return
        if not isinstance(sample, RgbdFrame):
            self._bad(f"source gave {type(sample).__name__}, expected RgbdFrame")
            return
        problem = frame_problem(sample)
        if problem is not None:
            self._bad(problem)
            return
        lat = self._latency_ns()
        frame = with_calibrated_intrinsics(self._stamp(sample, t, t + lat), self.device.intrinsics)
        self._seq += 1
        if lat == 0:
            self._publish(frame)
        else:
            self.runtime.scheduler.call_at(t + lat, self._publish, frame, owner=self.name)

    def _stamp(self, s: RgbdFrame, t: int, recv: int) -> RgbdFrame:
        depth = s.depth
        if self.opts.min_depth_m > 0 or math.isfinite(self.opts.max_depth_m):
            with np.errstate(invalid="ignore"):
                out = (depth < self.opts.min_depth_m) | (depth > self.opts.max_depth_m)
            if out.any():
                depth = depth.copy()
                depth[out] = np.nan
        return replace(s, stamp_ns=t, recv_ns=recv, frame_id=self.frame_id, depth=depth,
                       mount=self.mount, device_time=self.device_clock_ns(t), sequence=self._seq)

    def _publish(self, frame: RgbdFrame) -> None:
        self.counts["frames"] += 1
        self._window += 1
        self.publish(self.topic, frame)

    def _bad(self, why: str) -> None:
        self.counts["bad_frames"] += 1
        self.report(DiagnosticLevel.WARN, f"bad frame from source: {why}")

    def _diagnose(self) -> None:
        fps, self._window = self._window, 0
        self.report(DiagnosticLevel.OK, "simulated camera", fps=fps, **self.counts)


# --------------------------------------------------------------------------- a stand-in scene


def pinhole(width: int, height: int, hfov_deg: float) -> CameraIntrinsics:
    """Square-pixel pinhole intrinsics with the principal point at the image centre."""
    f = (width / 2) / math.tan(math.radians(hfov_deg) / 2)
    return CameraIntrinsics(width, height, f, f, (width - 1) / 2, (height - 1) / 2)


class GroundPlaneSource:
    """Renders flat ground (z = 0 in base_link) seen through ``mount``: exact depth, and a
    checkerboard of ``square_m`` in the colour image. Pixels above the horizon are NaN."""

    def __init__(self, intrinsics: CameraIntrinsics, mount: Pose, square_m: float = 0.25,
                 ground_z_m: float = 0.0) -> None:
        self.intrinsics = intrinsics
        self.mount = mount
        t = optical_to_base(mount)
        i = intrinsics
        u, v = np.meshgrid(np.arange(i.width, dtype=np.float64), np.arange(i.height, dtype=np.float64))
        rays = np.stack([(u - i.cx) / i.fx, (v - i.cy) / i.fy, np.ones_like(u)], -1)
        d = rays @ t[:3, :3].T  # ray directions in base_link, per unit optical depth
        h = t[2, 3] - ground_z_m
        with np.errstate(divide="ignore", invalid="ignore"):
            depth = np.where(d[..., 2] < -1e-9, -h / d[..., 2], np.nan)
        self.depth = depth.astype(np.float32)
        gx = t[0, 3] + d[..., 0] * depth
        gy = t[1, 3] + d[..., 1] * depth
        with np.errstate(invalid="ignore"):
            check = (np.floor(gx / square_m) + np.floor(gy / square_m)) % 2
        rgb = np.zeros((i.height, i.width, 3), np.uint8)
        rgb[check == 0] = (90, 60, 30)  # soil
        rgb[check == 1] = (40, 140, 40)  # green
        rgb[~np.isfinite(depth)] = (150, 190, 255)  # sky
        self.rgb = rgb

    def sample(self, t_ns: int) -> RgbdFrame:
        return RgbdFrame(t_ns, t_ns, "", self.rgb, self.depth, self.intrinsics, self.mount)

