"""Ground-plane and time-offset components on the lockstep bus."""

from __future__ import annotations

import math

import numpy as np
import pytest

from agrihil.fusion.components import (
    GROUND_CLOUD_TOPIC,
    POSE_TOPIC,
    GroundPlaneComponent,
    TimeOffsetComponent,
)
from agrihil.messages import (
    CameraIntrinsics,
    FixQuality,
    GnssFix,
    ImuSample,
    Odometry,
    Pose,
    PoseEstimate,
    RgbdFrame,
    quat_from_rpy,
)
from agrihil.runtime import DIAGNOSTICS_TOPIC, Component, Runtime

CFG = Pose(0.6, 0.0, 1.3, 0.0, math.radians(40.0), 0.0)  # rice_weeder.yaml camera
TRUE = Pose(0.6, 0.0, 1.27, 0.0, math.radians(42.0), 0.0)
INTR = CameraIntrinsics(640, 400, 400.0, 400.0, 320.0, 200.0)


def depth_image(rng) -> np.ndarray:
    """640×400 depth of level ground seen through the TRUE mount, with 30 % plant pixels."""
    v, u = np.mgrid[0:400, 0:640]
    x, y = (u - INTR.cx) / INTR.fx, (v - INTR.cy) / INTR.fy
    rays = np.stack([np.ones_like(x), -x, -y], -1) @ TRUE.rotation().T
    with np.errstate(divide="ignore", invalid="ignore"):
        s = np.where(rays[..., 2] < -0.02, -TRUE.z / rays[..., 2], np.nan)
        plants = rng.random(s.shape) < 0.3  # plant tops 10–30 cm up: the ray stops earlier
        h = rng.uniform(0.1, 0.3, s.shape)
        s = np.where(plants, (h - TRUE.z) / rays[..., 2], s)
    d = (s + rng.normal(0, 0.004, s.shape)).astype(np.float32)
    d[(d > 6) | (d < 0)] = np.nan
    return d


class Camera(Component):
    def on_start(self):
        rng = self.runtime.rng(self.name)
        self.images = [depth_image(rng) for _ in range(4)]  # cycled: generating costs more
        self.k = 0
        self.every(1 / 15, self.frame)
        self.every(0.02, self.pose)

    def frame(self):
        t = self.now_ns()
        self.publish("/fusion/sync/camera/rgbd", RgbdFrame(
            t, t, "camera_optical_frame", np.zeros((400, 640, 3), np.uint8),
            self.images[self.k % 4], INTR, CFG))
        self.k += 1

    def pose(self):
        t = self.now_ns()
        self.publish(POSE_TOPIC, PoseEstimate(t, "world", "base_link", (0.0, 0.0, 0.0),
                                              quat_from_rpy(0.0, 0.0, 0.3)))


def test_ground_plane_component_reports_mount_correction():
    rt = Runtime("lockstep", seed=1, strict=True)
    diags, clouds = [], []
    rt.bus.subscribe(DIAGNOSTICS_TOPIC, lambda m: diags.append(m) if m.name == "ground_plane" else None)
    rt.bus.subscribe(GROUND_CLOUD_TOPIC, clouds.append)
    rt.add(Camera("camera"))
    gp = rt.add(GroundPlaneComponent(rgbd_topic="/fusion/sync/camera/rgbd", mount=CFG))
    rt.run_for(2.0)
    rt.stop()
    d = diags[-1]
    pitch = float(d.value("mount_pitch_correction_deg"))
    height = float(d.value("mount_height_correction_m"))
    print(f"\nground plane on the bus: pitch correction {pitch:.2f}° (true 2.00°), "
          f"height {height * 100:.1f} cm (true -3.0 cm), {len(clouds)} ground clouds")
    assert pitch == pytest.approx(2.0, abs=0.2)
    assert height == pytest.approx(-0.03, abs=0.01)
    assert d.value("gravity") == "True"
    assert len(clouds) >= 25 and clouds[-1].frame_id == "base_link"
    g = clouds[-1]
    ground = g.points[g.labels == 1]
    assert abs(float(np.median(ground[:, 2]))) < 0.005
    assert gp.est.stats.accepted == len(clouds)


class YawMotion(Component):
    """AHRS at 100 Hz and odometry at 50 Hz seeing the same yaw rate; odometry 40 ms late."""

    def on_start(self):
        self.rng = self.runtime.rng(self.name)
        self.every(0.01, self.imu)
        self.every(0.02, self.odom)

    @staticmethod
    def rate(t):
        return 0.2 * math.sin(2 * math.pi * 0.3 * t) + 0.1 * math.sin(2 * math.pi * 0.9 * t + 1)

    def imu(self):
        t = self.now_ns()
        w = self.rate(t / 1e9) + self.rng.normal(0, 0.002)
        self.publish("/ahrs/imu", ImuSample(t, t, "ahrs", angular_velocity=(0.0, 0.0, w)))

    def odom(self):
        t = self.now_ns()
        w = self.rate(t / 1e9 - 0.040) + self.rng.normal(0, 0.005)
        self.publish("/odom", Odometry(t, 0, 0, 0, 1.0, w))


def test_time_offset_component_finds_odometry_lag():
    rt = Runtime("lockstep", seed=2, strict=True)
    diags = []
    rt.bus.subscribe(DIAGNOSTICS_TOPIC, lambda m: diags.append(m) if m.name == "time_offset" else None)
    rt.add(YawMotion("motion"))
    to = rt.add(TimeOffsetComponent(imu_topic="/ahrs/imu", odom_topic="/odom", window_s=20.0,
                                    every_s=10.0))
    rt.run_for(20.5)
    rt.stop()
    lag_ms = float(diags[-1].value("odom_lag_ms"))
    print(f"\nodometry lag behind AHRS: {lag_ms:.1f} ms (injected 40)")
    assert lag_ms == pytest.approx(40.0, abs=5.0)
    assert to.last["odom"] == pytest.approx(0.040, abs=0.005)


def test_clock_sync_component_corrects_frames_and_their_imu_samples():
    from agrihil.fusion.components import ClockSyncComponent, StreamClock

    class OakLike(Component):
        """Frames at 15 fps stamped on arrival (35–45 ms late), device clock 5 s ahead and
        100 ppm fast; each frame carries the IMU samples since the previous one."""

        def on_start(self):
            self.rng = self.runtime.rng(self.name)
            self.every(1 / 15, self.frame)

        def frame(self):
            t = self.now_ns()  # exposure time
            dev = lambda tt: int(5e9 + tt * (1 + 100e-6))  # noqa: E731
            imu = tuple(ImuSample(t - j * 5_000_000 + 35_000_000, t - j * 5_000_000 + 35_000_000,
                                  "camera_imu", angular_velocity=(0.0, 0.0, 0.0),
                                  device_time=dev(t - j * 5_000_000)) for j in range(13, -1, -1))
            late = int(35e6 + self.rng.uniform(0, 10e6))
            self.runtime.scheduler.call_later(late, self.publish, "/camera/rgbd", RgbdFrame(
                t + late, t + late, "camera_optical_frame", np.zeros((2, 2, 3), np.uint8),
                np.zeros((2, 2), np.float32), INTR, CFG, imu=imu, device_time=dev(t)))

    rt = Runtime("lockstep", seed=4, strict=True)
    got = []
    rt.bus.subscribe("/fusion/sync/camera/rgbd", got.append)
    rt.add(OakLike("oak"))
    rt.add(ClockSyncComponent({"/camera/rgbd": StreamClock("camera", None, 1.0, 35_000_000)}))
    rt.run_for(20.0)
    rt.stop()
    assert len(got) > 250
    for f in got[-50:]:
        # the exposure time is a multiple of 1/15 s on the sim clock
        exposure = round(f.stamp_ns / (1e9 / 15)) * (1e9 / 15)
        assert abs(f.stamp_ns - exposure) < 1e6
        for s in f.imu:
            assert abs(s.stamp_ns - (exposure - (f.imu[-1].device_time - s.device_time)
                                     / (1 + 100e-6))) < 1e6


class NmeaReceiver(Component):
    """10 Hz fixes whose only clock is the NMEA UTC time of day, arriving 25–30 ms after
    their epoch; the stack's clock is ``unix0`` (UTC, Unix ns) at stack time 0."""

    def __init__(self, unix0: int) -> None:
        super().__init__("gnss")
        self.unix0 = unix0

    def on_start(self):
        self.rng = self.runtime.rng(self.name)
        self.every(0.1, self.epoch)

    def epoch(self):
        t = self.now_ns()
        tod = ((self.unix0 + t) % (86_400 * 10**9)) / 1e9
        late = int(25e6 + self.rng.uniform(0, 5e6))
        self.runtime.scheduler.call_later(late, self.publish, "/gnss/fix", GnssFix(
            t + late, t + late, "gnss", 23.24, 113.64, 20.0, FixQuality.RTK_FIXED,
            utc_time_s=round(tod, 3)))


@pytest.mark.parametrize("stack", ["calendar", "from_zero"])
def test_nmea_time_of_day_lands_on_the_stack_clock_across_a_date_change(stack):
    """A replayed bag's clock reads UTC (calendar); a lockstep sim's starts at 0 with its UTC
    known. Either way the GNSS clock model's offset is the 25 ms delay, across midnight."""
    from agrihil.fusion.components import ClockSyncComponent, StreamClock
    from agrihil.fusion.clock_sync import GNSS_TIME_NS

    midnight = 1_704_067_200 * 10**9  # 2024-01-01T00:00:00Z
    unix0 = midnight - 5 * 10**9
    rt = Runtime("lockstep", seed=1, strict=True, start_ns=unix0 if stack == "calendar" else 0)
    got, diags = [], []
    rt.bus.subscribe("/fusion/sync/gnss/fix", got.append)
    rt.bus.subscribe(DIAGNOSTICS_TOPIC, diags.append)
    rt.add(NmeaReceiver(0 if stack == "calendar" else unix0))
    known = {} if stack == "calendar" else {"stack_unix_ns": unix0}
    rt.add(ClockSyncComponent({"/gnss/fix": StreamClock("gnss", *GNSS_TIME_NS)}, **known))
    rt.run_for(10.0)
    rt.stop()
    t = np.array([f.stamp_ns for f in got])
    assert len(t) > 90
    # once the model has a few samples: 100 ms steps, no jump of a day at midnight
    assert np.all(np.abs(np.diff(t[10:]) - 100_000_000) < 5_000_000)
    offsets = [float(dict(d.values)["offset_ms"]) for d in diags if d.name == "gnss/fix clock"]
    assert offsets and 24.0 < offsets[-1] < 26.0, offsets[-3:]


def test_the_ground_plane_fit_waits_for_the_frames_other_handlers():
    """The rows a camera frame gives go out before the plane is fitted on it (the detector
    reads the previous frame's plane); the frame's ground cloud still comes out."""
    rt = Runtime("lockstep", seed=1, strict=True)
    order: list[str] = []
    rt.add(GroundPlaneComponent(rgbd_topic="/fusion/sync/camera/rgbd", mount=CFG))
    rt.start()  # the plane subscribes first, as fusion's components do in a stack
    rt.bus.subscribe("/fusion/sync/camera/rgbd", lambda f: rt.bus.publish("/rows/camera", f))
    rt.bus.subscribe("/rows/camera", lambda f: order.append("rows"))
    rt.bus.subscribe(GROUND_CLOUD_TOPIC, lambda c: order.append("ground cloud"))
    image = depth_image(np.random.default_rng(0))
    rt.bus.publish("/fusion/sync/camera/rgbd", RgbdFrame(
        0, 0, "camera_optical_frame", np.zeros((400, 640, 3), np.uint8), image, INTR, CFG))
    rt.run_for(0.01)
    rt.stop()
    assert order == ["rows", "ground cloud"]
