"""Sensor models: what each device of a vehicle config would measure in the simulated field,
as a ``SampleSource`` for its emulator (``agrihil.drivers.sources``).

Time convention: ``sample(t_ns)`` returns the measurement the device takes at ``t_ns`` (a LiDAR:
the sweep that starts then; the Hokuyo emulator asks when that sweep has ended, so motor-driven
runs stay causal):

- ``LidarSource``   → LaserScan of the sweep that starts (device step 0) at t_ns, every valid
  step of the model's grid (the emulator resamples to the driver's request); step i at
  stamp + i·time_increment, each ray-cast from the pose the vehicle had at that instant
  (per-step timing while moving). Range noise σ = range_sigma_m up to 1 m, range_sigma_ratio·r beyond; dropouts
  (random, and most returns from water); NaN beyond range.
- ``CameraSource``  → RgbdFrame exposed at t_ns, rasterised (``agrihil.sim.raster``: one GL
  context per camera, the static field uploaded once in 2 m tiles); pinhole intrinsics from
  the device options (``hfov_deg``) at the perception resolution (the stereo pair's
  ``mono_resolution``, 640×400 on an OAK) or ``render_scale`` × ``rgb_resolution``; depth
  as a stereo matcher measures it (``agrihil.sim.stereo``: disparity noise, 1/8-px steps,
  left/right occlusion, range, confidence map and threshold); RGB under sunny / cloudy /
  overcast skies with soft sun shadows, world-anchored texture, auto-exposure, white balance
  and sensor noise; optionally motion blur over ``exposure_ms`` and Brown–Conrady lens
  distortion (``agrihil.sim.optics``; the frames' intrinsics then carry the coefficients); the
  camera's own IMU (``imu_rate_hz``, 200 Hz on an OAK) rides in each
  frame. Per-camera truth (visible plants, image rows, leader boxes) comes from the same
  buffers as the picture.
- ``AhrsSource``    → ImuSample at t_ns: orientation, rates (body frame), specific force,
  free acceleration and magnetic field from the vehicle's motion (finite differences over
  2 ms), with white noise and constant biases drawn at start.
- ``GnssSource``    → GnssFix of the antenna (lever arm from the mount) at t_ns, with the
  dual-antenna GnssHeading as a (fix, heading) tuple when the receiver has one: fix quality
  from the scenario's schedule and outages, Gauss–Markov position error scaled by fix type,
  latitude/longitude through the vehicle's projection (pyproj); the heading is the true
  (meridian convergence applied) yaw of the baseline main → secondary antenna, as a receiver
  reports it (fusion turns it into base_link's yaw from ``secondary_antenna``);
  ``heading_source`` gives the heading alone.

Each source draws its noise from its own generator (``world.rng("<device>/<what>")``), so a run
is reproducible and adding a sensor does not change another's noise. Sources may hand
per-frame ground truth to ``truth(topic, msg)`` (the camera's visible plants and image rows).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from agrihil.clock import NS_PER_S
from agrihil.config import Device, DriverType, Projection, Vehicle
from agrihil.fusion.clock_sync import GPS_EPOCH_UNIX_NS, GPS_UTC_LEAP_S
from agrihil.messages import (
    CameraIntrinsics, FixQuality, GnssFix, GnssHeading, ImuSample, LabelImage, LaserScan,
    PointCloud, Pose,
    RgbdFrame, RowEstimate, RowLine, quat_from_rpy,
)
from agrihil.drivers.camera.convert import normalise_distortion
from agrihil.sim.optics import LensWarp, motion_blur
from agrihil.sim.raster import Light, Rasteriser
from agrihil.sim.scenario import QUALITY, Illumination, Scenario
from agrihil.sim.segmentation import LABEL_OF_MATERIAL
from agrihil.sim.stereo import NormalPool, StereoModel, local_contrast, occluded
from agrihil.sim.vehicle import SimVehicle
from agrihil.sim.world import Material, World

TruthSink = Callable[[str, Any], None]
G = 9.80665


def mount_of(device: Device) -> tuple[np.ndarray, np.ndarray, Pose]:
    pose = device.mount.pose()
    return np.array([pose.x, pose.y, pose.z]), pose.rotation(), pose


def _rpy_of(R: np.ndarray) -> tuple[float, float, float]:
    """roll, pitch, yaw of R = Rz·Ry·Rx."""
    pitch = -math.asin(max(-1.0, min(1.0, R[2, 0])))
    roll = math.atan2(R[2, 1], R[2, 2])
    yaw = math.atan2(R[1, 0], R[0, 0])
    return roll, pitch, yaw


# --------------------------------------------------------------------------- LiDAR


@dataclass(frozen=True)
class LidarSpec:
    """A 2D LiDAR model: SCIP step grid, rotation period and range limits."""

    steps_per_rev: int
    front_step: int
    first_step: int
    last_step: int
    period_s: float
    range_min_m: float
    range_max_m: float
    intensity: bool = False


def lidar_spec(name: str, device: Device) -> LidarSpec:
    """The model's grid from the Hokuyo driver's own table (what PP would report)."""
    from agrihil.config import validate_options
    from agrihil.drivers.hokuyo.driver import HokuyoOptions

    p = validate_options(HokuyoOptions, name, device.options).params()
    return LidarSpec(p.ares, p.afrt, p.amin, p.amax, p.scan_time_s, p.dmin_mm / 1000,
                     p.dmax_mm / 1000, p.intensity)


INTENSITY = {Material.SOIL: 900, Material.WATER: 150, Material.CROP: 1600, Material.WEED: 1400,
             Material.MOUND: 900, Material.MULCH_FOIL: 300, Material.TRACTOR_BODY: 2500,
             Material.CAB_WINDOW: 400, Material.TYRE: 300}


class LidarSource:
    def __init__(self, name: str, device: Device, world: World, vehicle: SimVehicle,
                 scenario: Scenario) -> None:
        base = lidar_spec(name, device)
        self.spec = base
        # every valid step at cluster 1: the emulator resamples to whatever the driver asks
        self.first, self.last, self.cluster = base.first_step, base.last_step, 1
        self.name = name
        self.world = world
        self.vehicle = vehicle
        self.noise = scenario.sensors.lidar
        self.mount_p, self.mount_R, _ = mount_of(device)
        self.rng = world.rng(f"{name}/lidar")
        step_angle = 2 * math.pi / base.steps_per_rev
        n_steps = self.last - self.first + 1
        self.n = n_steps // self.cluster
        self.angle_min = (self.first - base.front_step) * step_angle
        self.angle_increment = step_angle * self.cluster
        self.step_dt = base.period_s / base.steps_per_rev  # s per step
        sub = np.arange(self.n * self.cluster)
        self._sub_angles = self.angle_min + sub * step_angle
        self._sub_times = sub * self.step_dt
        self._last: tuple[int, LaserScan] | None = None
        self.stamps: list[int] = []  # true acquisition times handed out (first valid step)

    def sample(self, t_ns: int) -> LaserScan:
        if self._last is not None and self._last[0] == t_ns:
            return self._last[1]
        # t_ns is the start of the sweep (step 0); the first valid step comes first·dt later
        stamp_ns = t_ns + int(round(self.first * self.step_dt * NS_PER_S))
        ranges, inten = self.ranges(stamp_ns / NS_PER_S + self._sub_times)
        if self.cluster > 1:  # SCIP clustering reports the nearest return of each group
            r = ranges.reshape(self.n, self.cluster)
            ranges = np.where(np.isnan(r).all(1), np.nan, np.nanmin(np.where(np.isnan(r), np.inf, r), 1))
            inten = inten.reshape(self.n, self.cluster).max(1)
        scan = LaserScan(
            stamp_ns=stamp_ns, recv_ns=t_ns, frame_id=self.name, angle_min=self.angle_min,
            angle_increment=self.angle_increment, time_increment_s=self.step_dt * self.cluster,
            scan_time_s=self.spec.period_s, range_min=self.spec.range_min_m,
            range_max=self.spec.range_max_m, ranges=ranges.astype(np.float32),
            intensities=inten.astype(np.float32) if self.spec.intensity else None)
        self._last = (t_ns, scan)
        self.stamps.append(stamp_ns)
        return scan

    def ranges(self, times_s: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Noisy ranges (NaN = no return) and intensities of the sub-steps at ``times_s``."""
        P = self.vehicle.poses(times_s)
        origin, R = P.compose(self.mount_p, self.mount_R)
        a = self._sub_angles
        d_s = np.stack([np.cos(a), np.sin(a), np.zeros_like(a)], 1)
        dirs = np.einsum("nij,nj->ni", R, d_s)
        hits = self.world.cast(origin, dirs, times_s)
        r = np.where(np.isfinite(hits.t), hits.t, 0.0)
        m = self.noise
        sigma = np.where(r <= 1.0, m.range_sigma_m, m.range_sigma_ratio * r)
        noise = self.rng.normal(0.0, 1.0, len(r))
        drop_u = self.rng.random(len(r))
        r = r + noise * sigma
        lost = (drop_u < m.dropout_ratio) | (
            (hits.material == Material.WATER) & (drop_u < m.dropout_ratio + m.water_dropout_ratio))
        bad = ~np.isfinite(hits.t) | lost | (r < self.spec.range_min_m) | (r > self.spec.range_max_m)
        r[bad] = np.nan
        lut = np.zeros(16)
        for k, v in INTENSITY.items():
            lut[k] = v
        inten = lut[hits.material] * np.exp(-0.05 * np.nan_to_num(r, nan=0.0))
        inten[bad] = 0
        return r, inten


# --------------------------------------------------------------------------- camera

# optical frame (z forward, x right, y down) in the camera body frame (REP-103)
R_BODY_OPTICAL = np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])

# reflectance per material as it looks in a photo (display values, near the colour statistics
# of the CRBD and CRDLDv2 photos: benchmarks/camera_realism.py); rendering works on their
# linear values (the rasteriser encodes with gamma 2)
ALBEDO = np.zeros((16, 3))
for _m, _c in {
    Material.SOIL: (0.46, 0.40, 0.33), Material.WATER: (0.30, 0.34, 0.36),
    # leaves and weeds less saturated, frames brighter: CRBD's colour statistics
    # (benchmarks/camera_realism.py: ExG mean, brightness, saturation)
    Material.CROP: (0.36, 0.47, 0.26), Material.WEED: (0.40, 0.47, 0.27),
    Material.MOUND: (0.50, 0.43, 0.35), Material.MULCH_FOIL: (0.07, 0.07, 0.08),
    Material.TRACTOR_BODY: (0.70, 0.12, 0.08), Material.CAB_WINDOW: (0.10, 0.13, 0.16),
    Material.TYRE: (0.04, 0.04, 0.04), Material.OBSTACLE: (0.62, 0.52, 0.30),  # straw bales
}.items():
    ALBEDO[_m] = _c
ALBEDO_LINEAR = ALBEDO ** 2


@dataclass(frozen=True)
class Sky:
    """Linear-light sky of one illumination (seed 000's three): sun and sky-dome irradiance,
    the sky as seen, shadow softness, and the sensor gain (ISO) the camera needs."""

    sun: tuple[float, float, float]
    dome: tuple[float, float, float]
    zenith: tuple[float, float, float]
    horizon: tuple[float, float, float]
    shadows: bool
    penumbra: float  # shadow-filter radius per metre between blocker and ground
    iso: float


SKIES = {
    Illumination.SUNNY: Sky((3.0, 2.85, 2.55), (0.30, 0.40, 0.60), (0.35, 0.55, 1.10),
                            (1.00, 1.10, 1.25), True, 0.02, 1.0),
    # under cloud the sun is a bright patch of sky: shading, no shadow map (a pass saved)
    Illumination.CLOUDY: Sky((0.8, 0.78, 0.74), (0.90, 0.93, 1.00), (1.30, 1.33, 1.38),
                             (1.50, 1.52, 1.55), False, 0.0, 1.0),
    Illumination.OVERCAST: Sky((0.0, 0.0, 0.0), (0.45, 0.47, 0.52), (0.65, 0.67, 0.71),
                               (0.75, 0.75, 0.77), False, 0.0, 2.0),
}
AE_TARGET = 0.24  # linear mean the auto-exposure aims at (mid grey)
AE_MAX_GAIN = 2.0  # exposure × ISO limit at 30 fps: overcast frames stay darker


class CameraSource:
    def __init__(self, name: str, device: Device, world: World, vehicle: SimVehicle,
                 scenario: Scenario) -> None:
        self.name = name
        self.world = world
        self.vehicle = vehicle
        self.model = scenario.sensors.camera
        self.sky = SKIES[scenario.illumination]
        el = math.radians(scenario.sun_elevation_deg)
        az = math.radians(scenario.sun_azimuth_deg)
        self.sun = np.array([math.cos(el) * math.cos(az), math.cos(el) * math.sin(az), math.sin(el)])
        opts = device.options
        w_full, h_full = opts.get("rgb_resolution", [1280, 720])
        w_st, h_st = opts.get("mono_resolution", [640, 400])
        hfov = math.radians(self.model.hfov_deg or float(opts.get("hfov_deg", 69.0)))
        # disparity is matched on the stereo imagers, at their resolution
        self.f_stereo = (w_st / 2) / math.tan(hfov / 2)
        s = self.model.render_scale
        if s is None:  # the perception resolution: the stereo pair's (OAK 400p: 640×400)
            W, H = int(w_st), int(h_st)
        else:
            W, H = max(8, int(round(w_full * s))), max(8, int(round(h_full * s)))
        fx = (W / 2) / math.tan(hfov / 2)
        self.intr = CameraIntrinsics(W, H, fx, fx, (W - 1) / 2, (H - 1) / 2)
        # lens distortion: render a pinhole canvas, warp it to the lens (an OAK that
        # undistorts on the device publishes undistorted frames: nothing to warp)
        self.warp: LensWarp | None = None
        on_device = device.driver == DriverType.DEPTHAI and bool(opts.get("undistort_rgb", True))
        if self.model.distortion is not None and not on_device:
            model, coeffs = normalise_distortion("plumb_bob", self.model.distortion)
            if model != "none":
                self.intr = CameraIntrinsics(W, H, fx, fx, (W - 1) / 2, (H - 1) / 2, model, coeffs)
                self.warp = LensWarp(self.intr)
        self.render_intr = self.warp.canvas if self.warp is not None else self.intr
        self.max_depth = min(self.model.max_depth_m, float(opts.get("max_depth_m", 1e9)))
        m = self.model
        subpixel = bool(opts.get("subpixel", True))
        self.stereo = StereoModel(
            self.f_stereo, m.baseline_m, m.disparity_sigma_px,
            m.disparity_step_px if m.disparity_step_px is not None else (0.125 if subpixel else 1.0),
            m.min_depth_m, self.max_depth, int(opts.get("confidence_threshold", 255)), m.hole_ratio)
        self.mount_p, self.mount_R, self.mount_pose = mount_of(device)
        self.rng = world.rng(f"{name}/camera")
        self.normals = NormalPool(world.rng(f"{name}/camera_pixels"))
        # the camera's own IMU (OAK: BMI270), in the optical frame as the depthai driver gives it
        self.imu_rate_hz = float(opts.get("imu_rate_hz", 200 if device.driver == DriverType.DEPTHAI else 0))
        self.imu = AhrsSource(f"{name}_imu", device, world, vehicle, scenario) if self.imu_rate_hz > 0 else None
        self._imu_next = 1
        self.truth: TruthSink | None = None
        self._rows_all: tuple[np.ndarray, np.ndarray] | None = None
        self._raster: Rasteriser | None = None
        self._occluder_part: int | None = None
        self._gain: float | None = None
        self.seq = 0
        self._last: tuple[int, RgbdFrame] | None = None
        self.stamps: list[int] = []

    def camera_pose(self, t_s: float) -> tuple[np.ndarray, np.ndarray]:
        """(position, R world←optical) of the optical frame at t."""
        P = self.vehicle.pose(t_s)
        c, R = P.compose(self.mount_p, self.mount_R)
        return c[0], R[0] @ R_BODY_OPTICAL

    # ------------------------------------------------------------------ rendering
    def _rasteriser(self) -> Rasteriser:
        """The GL context with the static field uploaded in 2 m tiles (once per camera), the
        leader, and a far ground plane under everything (tiles beyond the cull distance are
        not drawn; the plane fills the horizon they leave)."""
        if self._raster is None:
            i = self.render_intr
            r = Rasteriser(i.width, i.height, i.fx, i.fy, i.cx, i.cy, ALBEDO_LINEAR,
                           noise_rng=self.world.rng(f"{self.name}/camera_noise"),
                           shade_step=self.model.shade_step)
            mesh = self.world.camera_mesh()
            parts = [(mesh.vertices, mesh.triangles, mesh.material, mesh.instance, 2.0)]
            if self.world.leader is not None:
                lm = self.world.leader_scene.mesh
                parts.append((lm.vertices, lm.triangles, lm.material,
                              np.full(len(lm.triangles), -1, np.int32), None))
            self._occluder_part = None
            if self.world.occluder is not None:
                om = self.world.occluder_scene.mesh
                self._occluder_part = len(parts)
                parts.append((om.vertices, om.triangles, om.material,
                              np.full(len(om.triangles), -1, np.int32), None))
            z0 = float(mesh.vertices[:, 2].min()) - 0.02 if len(mesh.vertices) else 0.0
            far = np.array([[-2e3, -2e3, z0], [2e3, -2e3, z0], [2e3, 2e3, z0], [-2e3, 2e3, z0]])
            parts.append((far, np.array([[0, 1, 2], [0, 2, 3]]),
                          np.full(2, Material.SOIL, np.uint8), np.full(2, -1, np.int32), None))
            self._parts = len(parts)
            for v, t, mat, inst, tile in parts:  # flat ground only receives shadows
                r.add_mesh(v, t, mat, inst, tile, ~np.isin(mat, (Material.SOIL, Material.WATER)))
            idx = r.caller_index()  # prim → 1 + triangle in the order above
            mat_of = np.concatenate([[Material.NONE], *(p[2] for p in parts)]).astype(np.uint8)
            inst_of = np.concatenate([[-1], *(p[3] for p in parts)]).astype(np.int32)
            self._mat_of, self._inst_of = mat_of[idx], inst_of[idx]
            self._has_water = bool((mat_of == Material.WATER).any())
            self._n_inst = int(self._inst_of.max()) + 1  # plant indices that can show
            self._raster = r
        return self._raster

    def _light(self) -> Light:
        k = self.sky
        return Light(tuple(float(v) for v in self.sun), k.sun, k.dome, k.zenith, k.horizon,
                     k.shadows and self.sun[2] > 0.05, k.penumbra)

    def _exposure(self) -> tuple[float, float, float]:
        """Exposure × white balance: the auto-exposure of the previous frame (first frame:
        from the sky's irradiance), and a daylight white balance that leaves the light's tint."""
        k = self.sky
        if self._gain is None:
            e = 0.12 * (np.mean(k.sun) * max(self.sun[2], 0.0) + np.mean(k.dome))
            self._gain = min(AE_TARGET / max(e, 1e-3), AE_MAX_GAIN)
        tint = np.asarray(k.sun) * max(self.sun[2], 0.0) + np.asarray(k.dome)
        wb = (tint[1] / np.maximum(tint, 1e-6)) ** 0.8
        g = self._gain * wb
        return float(g[0]), float(g[1]), float(g[2])

    def _adapt(self, rgb: np.ndarray) -> None:
        """Auto-exposure step from this frame's linear mean (half-way to the target)."""
        thumb = np.square(rgb[::8, ::8].astype(np.float32) / 255.0)
        mean = float(thumb.mean()) / max(self._gain or 1.0, 1e-6)
        want = AE_TARGET / max(mean, 1e-4)
        assert self._gain is not None
        self._gain = float(min(math.sqrt(self._gain * want), AE_MAX_GAIN))

    def sample(self, t_ns: int) -> RgbdFrame:
        import cv2

        if self._last is not None and self._last[0] == t_ns:
            return self._last[1]
        t_s = t_ns / NS_PER_S
        c, R = self.camera_pose(t_s)
        r = self._rasteriser()
        poses: list[np.ndarray | None] = [None] * self._parts
        if self.world.leader is not None:
            P = self.world.leader_poses(t_s)
            M = np.eye(4)
            M[:3, :3], M[:3, 3] = P.R[0], P.p[0]
            poses[1] = M
        if self._occluder_part is not None and self.world.occluder_present(t_s)[0]:
            poses[self._occluder_part] = np.eye(4)  # world coordinates already; None: absent
        poses[-1] = np.eye(4)
        fwd = R[:, 2].copy()
        fwd[2] = 0.0
        fwd /= max(float(np.linalg.norm(fwd)), 1e-9)
        reach = min(self.max_depth, 24.0) / 2
        box = (c + fwd * reach - np.array([0.0, 0.0, c[2]]), reach + 1.0)
        tex = self.model.texture_noise
        shift = self.rng.integers(0, 512, 2)
        # the rasteriser's passes run on llvmpipe's threads while this thread does the CPU
        # work each needs no later pass for: the IMU burst during the geometry, the truth
        # and the occlusion test (depth and ids only) during shading
        r.draw_geometry(c, R, poses, self._light(), box)
        imu = self._imu_burst(t_ns)
        z_true, prim, material = r.read_geometry()
        r.draw_colour(self._exposure(), 0.05 * tex * self.sky.iso, 0.02 * tex * self.sky.iso,
                      (int(shift[0]), int(shift[1])))
        z_true[prim == 0] = np.inf
        hidden = occluded(z_true, self.intr.fx, self.model.baseline_m)
        if self.truth is not None:
            self._publish_frame_truth(t_ns, z_true, prim, material, c, R)
        rgb = r.read_colour()
        self._adapt(rgb)
        contrast = local_contrast(cv2.cvtColor(rgb, cv2.COLOR_RGB2GRAY))
        if self._has_water:
            contrast[material == Material.WATER] *= 0.2  # reflections: the views disagree
        depth, conf = self.stereo.measure(z_true, ~hidden, contrast,
                                          self.normals.normals((3, *z_true.shape)))
        if self.model.exposure_ms > 0:
            half = self.model.exposure_ms / 2000
            rgb = motion_blur(rgb, z_true, self.render_intr, (c, R), self.camera_pose(t_s - half),
                              self.camera_pose(t_s + half))
        if self.warp is not None:
            rgb = self.warp.colour(rgb)
            depth, conf = self.warp.depth(depth), self.warp.nearest(conf)
        frame = RgbdFrame(stamp_ns=t_ns, recv_ns=t_ns, frame_id=f"{self.name}_optical",
                          rgb=rgb, depth=depth, intrinsics=self.intr, mount=self.mount_pose,
                          confidence=conf, sequence=self.seq, imu=imu)
        self.seq += 1
        self.stamps.append(t_ns)
        self._last = (t_ns, frame)
        return frame

    def _publish_frame_truth(self, t_ns: int, z_true: np.ndarray, prim: np.ndarray,
                             material: np.ndarray, c: np.ndarray, R: np.ndarray) -> None:
        """Labels, instances, visible plants, image rows and leader boxes of one frame, in
        the published image's pixels (through the lens warp when there is one)."""
        # numba loads here, with the first camera frame, not with every simulated sensor (0.4 s)
        from agrihil.sim.camera_truth import frame_truth

        assert self.truth is not None
        if self.warp is not None:
            z_true, prim = self.warp.depth(z_true), self.warp.nearest(prim)
            material = np.take(self._mat_of, prim)
        labels, instances, area, boxes = frame_truth(
            prim, z_true, material, self._inst_of, LABEL_OF_MATERIAL, self.intr.fx * self.intr.fy,
            self._n_inst)
        self.truth(f"/truth/{self.name}/segmentation", LabelImage(
            t_ns, t_ns, f"{self.name}_optical", labels, instances, self.intr))
        self._publish_truth(t_ns, area, boxes, c, R)

    def _imu_burst(self, t_ns: int) -> tuple[ImuSample, ...]:
        """The camera IMU's samples since the previous frame, on its own fixed-rate grid."""
        if self.imu is None:
            return ()
        period = NS_PER_S / self.imu_rate_hz
        last = int(t_ns // period)
        ks = np.arange(self._imu_next, last + 1)
        self._imu_next = max(self._imu_next, last + 1)
        if len(ks) == 0:
            return ()
        ts_ns = np.round(ks * period).astype(np.int64)
        w, f = self.imu.rates_many(ts_ns / NS_PER_S)
        m = self.imu.m
        n = self.imu.rng.normal(0.0, 1.0, (len(ks), 6))
        w = (w + self.imu.gyro_bias + m.gyro_noise_rad_s * n[:, :3]) @ R_BODY_OPTICAL
        f = (f + self.imu.accel_bias + m.accel_noise_mps2 * n[:, 3:]) @ R_BODY_OPTICAL
        return tuple(ImuSample(int(t), int(t_ns), f"{self.name}_imu",
                               angular_velocity=tuple(float(v) for v in wi),
                               linear_acceleration=tuple(float(v) for v in fi),
                               packet_counter=int(k) & 0xFFFF)
                     for t, wi, fi, k in zip(ts_ns, w, f, ks))

    def _publish_truth(self, t_ns: int, area: np.ndarray,
                       boxes: list[tuple[int, np.ndarray, int]], c: np.ndarray,
                       R: np.ndarray) -> None:
        """Visible plants (``area`` per plant: seed 002's A = Σ d²/(fx·fy) over its pixels),
        image rows and, with a leader, its boxes (:func:`camera_truth.frame_truth`)."""
        assert self.truth is not None
        ids = np.flatnonzero(area > 0)
        if len(ids):
            plants = self.world.plants
            self.truth(f"/truth/{self.name}/plants", PointCloud(
                stamp_ns=t_ns, frame_id="world", points=plants.position[ids].astype(np.float32),
                intensities=area[ids].astype(np.float32), labels=plants.cls[ids].astype(np.int32)))
        lines = []
        if self._rows_all is None:
            pls = self.world.row_polylines()
            self._rows_all = (np.concatenate(pls) if pls else np.zeros((0, 3)),
                              np.concatenate([np.full(len(p), i) for i, p in enumerate(pls)])
                              if pls else np.zeros(0, int))
        pts, ids = self._rows_all
        q = (pts - c) @ R  # every row vertex in the optical frame at once
        if self.warp is not None:  # (points behind the camera are dropped below)
            u, v = self.warp.project(q)
        else:
            with np.errstate(divide="ignore", invalid="ignore"):
                u = self.intr.fx * q[:, 0] / q[:, 2] + self.intr.cx
                v = self.intr.fy * q[:, 1] / q[:, 2] + self.intr.cy
        ok = ((q[:, 2] > 0.3) & (q[:, 2] < self.max_depth) & (u >= 0) & (u < self.intr.width)
              & (v >= 0) & (v < self.intr.height))
        for i in np.unique(ids[ok]):
            sel = ok & (ids == i)
            if sel.sum() < 2:
                continue
            us, vs = u[sel], v[sel]
            near, far = int(np.argmax(vs)), int(np.argmin(vs))  # image bottom is nearest
            d = np.array([us[far] - us[near], vs[far] - vs[near]])
            norm = float(np.hypot(*d))
            if norm < 1e-6:
                continue
            lines.append(RowLine(int(i), (float(us[near]), float(vs[near]), 0.0),
                                 (float(d[0] / norm), float(d[1] / norm), 0.0)))
        self.truth(f"/truth/{self.name}/rows", RowEstimate(
            stamp_ns=t_ns, source="truth", rows=tuple(lines), valid=bool(lines),
            frame_id=f"{self.name}_image"))
        if self.world.leader is not None:
            self._publish_leader_boxes(t_ns, boxes)

    def _publish_leader_boxes(self, t_ns: int, boxes: list[tuple[int, np.ndarray, int]]) -> None:
        """Image boxes of the leader (seed 004 detects its cab): per class, two corners
        (u_min, v_min, z_min) and (u_max, v_max, z_max) in pixels and metres of depth,
        labels = material (cab_window, or tractor for the whole machine), intensities = the
        visible pixel count."""
        assert self.truth is not None
        pts = [b[1] for b in boxes]
        self.truth(f"/truth/{self.name}/leader", PointCloud(
            stamp_ns=t_ns, frame_id=f"{self.name}_image",
            points=np.concatenate(pts).astype(np.float32) if pts else np.zeros((0, 3), np.float32),
            intensities=np.asarray([n for _, _, n in boxes for _ in range(2)], np.float32),
            labels=np.asarray([cls for cls, _, _ in boxes for _ in range(2)], np.int32)))


# --------------------------------------------------------------------------- AHRS


def _vee(S: np.ndarray) -> np.ndarray:
    return np.array([S[2, 1] - S[1, 2], S[0, 2] - S[2, 0], S[1, 0] - S[0, 1]]) / 2


EARTH_FIELD_ENU = np.array([0.0, 0.45, -0.89])  # normalised, mid-latitude northern hemisphere


class AhrsSource:
    H_S = 0.002

    def __init__(self, name: str, device: Device, world: World, vehicle: SimVehicle,
                 scenario: Scenario) -> None:
        self.name = name
        self.vehicle = vehicle
        self.m = scenario.sensors.ahrs
        self.mount_p, self.mount_R, _ = mount_of(device)
        self.rng = world.rng(f"{name}/ahrs")
        bias_rng = world.device_rng(f"{name}/ahrs_bias")
        self.gyro_bias = bias_rng.normal(0, self.m.gyro_bias_rad_s, 3)
        self.accel_bias = bias_rng.normal(0, self.m.accel_bias_mps2, 3)
        self.stamps: list[int] = []

    def truth(self, t_s: float) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Noise-free (R world←sensor at t, ω sensor, specific force sensor, accel world)."""
        h = self.H_S
        ts = np.array([t_s - 2 * h, t_s - h, t_s])
        ts = np.maximum(ts, 0.0) if t_s >= 2 * h else np.array([t_s, t_s + h, t_s + 2 * h])
        P = self.vehicle.poses(ts)
        p, R = P.compose(self.mount_p, self.mount_R)
        acc = (p[2] - 2 * p[1] + p[0]) / h**2
        omega_w = _vee((R[2] - R[0]) @ R[1].T) / (2 * h)  # world-frame rate at the middle
        omega_s = R[1].T @ omega_w
        f = R[1].T @ (acc - np.array([0.0, 0.0, -G]))
        Rnow = R[2] if t_s >= 2 * h else R[0]
        return Rnow, omega_s, f, acc

    def rates_many(self, ts: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Noise-free (ω (N, 3), specific force (N, 3)) in the sensor frame at times ``ts``,
        from one vectorised pose query (a camera's IMU burst between two frames)."""
        h = self.H_S
        ts = np.maximum(np.asarray(ts, float), 2 * h)
        q = np.stack([ts - 2 * h, ts - h, ts], 1).ravel()
        P = self.vehicle.poses(q)
        p, R = P.compose(self.mount_p, self.mount_R)
        p = p.reshape(-1, 3, 3)
        R = R.reshape(-1, 3, 3, 3)
        acc = (p[:, 2] - 2 * p[:, 1] + p[:, 0]) / h**2
        S = np.einsum("nij,nkj->nik", R[:, 2] - R[:, 0], R[:, 1]) / (2 * h)
        omega_w = 0.5 * np.stack([S[:, 2, 1] - S[:, 1, 2], S[:, 0, 2] - S[:, 2, 0],
                                  S[:, 1, 0] - S[:, 0, 1]], 1)
        Rt = np.transpose(R[:, 1], (0, 2, 1))
        omega_s = np.einsum("nij,nj->ni", Rt, omega_w)
        f = np.einsum("nij,nj->ni", Rt, acc + np.array([0.0, 0.0, G]))
        return omega_s, f

    def sample(self, t_ns: int) -> ImuSample:
        t_s = t_ns / NS_PER_S
        R, w, f, acc = self.truth(t_s)
        m = self.m
        rp = math.radians(m.roll_pitch_sigma_deg)
        roll, pitch, yaw = _rpy_of(R)
        n = self.rng.normal(0.0, 1.0, 9)
        q = quat_from_rpy(roll + rp * n[0], pitch + rp * n[1], yaw + math.radians(m.yaw_sigma_deg) * n[2])
        gyro = w + self.gyro_bias + m.gyro_noise_rad_s * n[3:6]
        accel = f + self.accel_bias + m.accel_noise_mps2 * n[6:9]
        mag = R.T @ EARTH_FIELD_ENU
        self.stamps.append(t_ns)
        return ImuSample(
            stamp_ns=t_ns, recv_ns=t_ns, frame_id=self.name, orientation=q,
            angular_velocity=tuple(float(v) for v in gyro),
            linear_acceleration=tuple(float(v) for v in accel),
            free_acceleration=tuple(float(v) for v in acc),
            magnetic_field=tuple(float(v) for v in mag))


# --------------------------------------------------------------------------- GNSS

SATS = {FixQuality.NONE: 3, FixQuality.SINGLE: 9, FixQuality.DGPS: 12,
        FixQuality.RTK_FLOAT: 16, FixQuality.RTK_FIXED: 18}
HDOP = {FixQuality.NONE: 99.0, FixQuality.SINGLE: 1.4, FixQuality.DGPS: 1.0,
        FixQuality.RTK_FLOAT: 0.9, FixQuality.RTK_FIXED: 0.7}
UTC_START_S = 2 * 3600.0  # field time 0 is 02:00:00 UTC (10:00 in the seeds' Chinese fields)
GPS_EPOCH_TO_START_NS = 1_403_056_818 * NS_PER_S  # 2024-06-22T02:00:00Z in GPS time (+18 s)
# the same instant in UTC (Unix ns): the calendar time of the simulator's stack clock 0
UNIX_AT_START_NS = GPS_EPOCH_TO_START_NS + GPS_EPOCH_UNIX_NS - GPS_UTC_LEAP_S * NS_PER_S


class Projector:
    """World (local ENU on the vehicle's transverse-Mercator grid) ↔ WGS-84, through the
    stack's own :class:`agrihil.geodesy.LocalProjection` with the field origin as its origin,
    so the simulator's world and fusion's plane are the same plane."""

    def __init__(self, projection: Projection, lat0: float, lon0: float, alt0: float) -> None:
        from agrihil.geodesy import LocalProjection

        self.local = LocalProjection(projection.model_copy(update={
            "origin_lat_deg": lat0, "origin_lon_deg": lon0}))
        self.local.origin_from(lat0, lon0, alt0)
        # true = grid − convergence: a heading is true, the world is grid
        self.convergence = -self.local.convergence_rad(lat0, lon0)

    def to_wgs84(self, x: float, y: float, z: float) -> tuple[float, float, float]:
        return self.local.to_geodetic(float(x), float(y), float(z))

    def to_world(self, lat: float, lon: float, alt: float) -> tuple[float, float, float]:
        return self.local.to_local(lat, lon, alt)

    def true_yaw(self, grid_yaw: float) -> float:
        """ENU yaw from true east of a direction with ``grid_yaw`` on the projection grid."""
        return grid_yaw - self.convergence


class GnssSource:
    def __init__(self, name: str, device: Device, world: World, vehicle: SimVehicle,
                 scenario: Scenario, projection: Projection) -> None:
        self.name = name
        self.world = world
        self.vehicle = vehicle
        self.m = scenario.sensors.gnss
        f = scenario.field
        self.proj = Projector(projection, f.origin_lat_deg, f.origin_lon_deg, f.origin_alt_m)
        self.lever, _, _ = mount_of(device)
        sec = device.options.get("secondary_antenna")
        if sec is None:  # unknown to fusion too, which then takes the baseline along +x
            sec = [self.lever[0] + 1.0, self.lever[1], self.lever[2]]
        self.secondary = np.asarray(sec, float)
        base = self.secondary - self.lever
        self.baseline = float(np.linalg.norm(base))
        self.has_heading = str(device.options.get("heading", "")) == "dual_antenna"
        self.rng = world.rng(f"{name}/gnss")
        self._err = self.rng.normal(0, 1, 3)
        self._herr = float(self.rng.normal())
        self._t_err: float | None = None
        self.heading_source = _HeadingSource(self)
        self._last_heading: GnssHeading | None = None
        self.stamps: list[int] = []

    def quality(self, t_s: float) -> FixQuality:
        for o in self.m.outages:
            if o.start_s <= t_s < o.start_s + o.duration_s:
                return FixQuality.NONE
        q = FixQuality.NONE
        for ph in self.m.schedule:
            if t_s >= ph.from_s:
                q = QUALITY[ph.quality]
        return q

    def sigma(self, q: FixQuality) -> float:
        m = self.m
        return {FixQuality.RTK_FIXED: m.sigma_fixed_m, FixQuality.RTK_FLOAT: m.sigma_float_m,
                FixQuality.DGPS: m.sigma_dgps_m, FixQuality.SINGLE: m.sigma_single_m}.get(q, 0.0)

    def _advance_error(self, t_s: float) -> None:
        """Unit-variance Gauss–Markov error, stepped to t (first call: stationary draw)."""
        if self._t_err is not None and t_s > self._t_err:
            dt = t_s - self._t_err
            tau = self.m.correlation_s
            phi = math.exp(-dt / tau) if tau > 0 else 0.0
            k = math.sqrt(max(0.0, 1 - phi**2))
            self._err = phi * self._err + k * self.rng.normal(0, 1, 3)
            self._herr = phi * self._herr + k * float(self.rng.normal())
        if self._t_err is None or t_s > self._t_err:
            self._t_err = t_s

    def antenna_world(self, t_s: float, lever: np.ndarray) -> np.ndarray:
        P = self.vehicle.pose(t_s)
        return P.p[0] + P.R[0] @ lever

    def fix(self, t_ns: int) -> GnssFix:
        t_s = t_ns / NS_PER_S
        self._advance_error(t_s)
        q = self.quality(t_s)
        utc = (UTC_START_S + t_s) % 86400.0
        dev = GPS_EPOCH_TO_START_NS + t_ns
        p = self.antenna_world(t_s, self.lever)
        if q == FixQuality.NONE:
            # no fix: the receiver sends empty position fields (the emulator blanks them for
            # quality 0); the true antenna position rides along, finite, for encoders that
            # format before they look at the quality
            self._last_heading = None
            lat, lon, alt = self.proj.to_wgs84(*p)
            return GnssFix(t_ns, t_ns, self.name, lat, lon, alt, q, 0, HDOP[q],
                           utc_time_s=utc, device_time=dev)
        sig = self.sigma(q)
        e = self._err * np.array([sig, sig, sig * self.m.vertical_factor])
        lat, lon, alt = self.proj.to_wgs84(*(p + e))
        p_prev = self.antenna_world(max(0.0, t_s - 0.1), self.lever)
        v = (p - p_prev) / 0.1 if t_s >= 0.1 else np.zeros(3)
        speed = float(math.hypot(v[0], v[1]))
        track = self.proj.true_yaw(math.atan2(v[1], v[0])) if speed > 0.05 else None
        cov = (sig**2, 0.0, 0.0, 0.0, sig**2, 0.0, 0.0, 0.0, (sig * self.m.vertical_factor) ** 2)
        rtk = q in (FixQuality.RTK_FIXED, FixQuality.RTK_FLOAT, FixQuality.DGPS)
        fix = GnssFix(t_ns, t_ns, self.name, lat, lon, alt, q, SATS[q], HDOP[q], cov, speed,
                      track, 1.0 if rtk else None, 1 if rtk else None, utc, dev)
        self._last_heading = self._heading(t_ns, t_s, q, utc, dev) if self.has_heading else None
        return fix

    def sample(self, t_ns: int) -> GnssFix | tuple[GnssFix, GnssHeading]:
        """The fix of the main antenna, and with a dual-antenna receiver its heading too
        (the GNSS emulator takes a GnssFix, a GnssHeading or a tuple of both)."""
        fix = self.fix(t_ns)
        self.stamps.append(t_ns)
        h = self._last_heading
        return (fix, h) if h is not None else fix

    def _heading(self, t_ns: int, t_s: float, q: FixQuality, utc: float, dev: int
                 ) -> GnssHeading | None:
        if q not in (FixQuality.RTK_FIXED, FixQuality.RTK_FLOAT):
            return None
        a = self.antenna_world(t_s, self.lever)
        b = self.antenna_world(t_s, self.secondary)
        d = b - a
        grid = math.atan2(d[1], d[0])  # a receiver reports its baseline's (main → secondary) yaw
        if self.m.heading_sigma_deg is not None:
            sig = math.radians(self.m.heading_sigma_deg)
        else:  # carrier-phase baseline: ~5 mm relative precision along the baseline
            sig = 0.005 / max(self.baseline, 0.1)
        if q == FixQuality.RTK_FLOAT:
            sig *= 10
        yaw = self.proj.true_yaw(grid) + sig * self._herr
        yaw = (yaw + math.pi) % (2 * math.pi) - math.pi
        pitch = math.atan2(d[2], math.hypot(d[0], d[1]))
        return GnssHeading(t_ns, t_ns, self.name, yaw, pitch, None, sig, self.baseline, utc, dev)


class _HeadingSource:
    """The dual-antenna heading of a GnssSource, as a SampleSource of its own."""

    def __init__(self, gnss: GnssSource) -> None:
        self.gnss = gnss

    def sample(self, t_ns: int) -> GnssHeading | None:
        h = self.gnss._last_heading
        if h is None or h.stamp_ns != t_ns:
            self.gnss.fix(t_ns)
            h = self.gnss._last_heading
        return h


# --------------------------------------------------------------------------- factory

SENSOR_KINDS = {
    DriverType.HOKUYO: "lidar", DriverType.XSENS: "ahrs", DriverType.GNSS: "gnss",
    DriverType.DEPTHAI: "camera", DriverType.REALSENSE: "camera",
    DriverType.RECORDED_CAMERA: "camera", DriverType.SIM_CAMERA: "camera",
}


def build_sources(vehicle_cfg: Vehicle, world: World, vehicle: SimVehicle, scenario: Scenario
                  ) -> dict[str, Any]:
    """One source per sensor device of the vehicle config (motor controllers excluded), each
    measuring through its true mount (the config's plus the scenario's ``mount_errors``)."""
    from agrihil.sim.mount_errors import check_names, true_device, vehicle_for

    check_names(scenario, vehicle_cfg)
    out: dict[str, Any] = {}
    for name, cfg_dev in vehicle_cfg.devices.items():
        kind = SENSOR_KINDS.get(cfg_dev.driver)
        err = scenario.mount_errors.get(name)
        dev, veh = true_device(cfg_dev, err), vehicle_for(vehicle, err)
        if kind == "lidar":
            out[name] = LidarSource(name, dev, world, veh, scenario)
        elif kind == "camera":
            out[name] = CameraSource(name, dev, world, veh, scenario)
            out[name].mount_pose = cfg_dev.mount.pose()  # frames carry the mount the stack knows
        elif kind == "ahrs":
            out[name] = AhrsSource(name, dev, world, veh, scenario)
        elif kind == "gnss":
            out[name] = GnssSource(name, dev, world, veh, scenario, vehicle_cfg.projection)
    return out


def device_rate_hz(device: Device) -> float:
    """The rate a device produces samples at (options, else the model's default)."""
    o = device.options
    if device.driver == DriverType.HOKUYO:
        return 1.0 / lidar_spec("lidar", device).period_s
    if SENSOR_KINDS.get(device.driver) == "camera":
        return float(o.get("fps", 30))
    return float(o.get("rate_hz", {DriverType.XSENS: 100, DriverType.GNSS: 10}.get(device.driver, 10)))

