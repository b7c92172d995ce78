"""The typed messages that travel on the bus.

Every sample the stack passes is a frozen, slotted dataclass. Conventions (DESIGN.md):

- time is integer nanoseconds: ``stamp_ns`` is the acquisition time on the stack's clock
  (after clock-sync correction), ``recv_ns`` when the bytes arrived, ``device_time`` the raw
  device counter where the device has a clock (Hokuyo 24-bit ms, Xsens SampleTimeFine, ...);
- frames are REP-103: x forward, y left, z up; ``frame_id`` names the frame of the data;
- units are SI, angles in radians;
- bulk data are numpy arrays. Arrays make ``==`` ambiguous, so dataclass equality is off for
  messages that carry them; compare with :func:`messages_equal` or :func:`message_digest`.

Quaternions are ``(x, y, z, w)`` tuples, as in ROS.
"""

from __future__ import annotations

import dataclasses
import enum
import hashlib
import math
import struct
from dataclasses import dataclass, field
from typing import Any

import numpy as np

Vec3 = tuple[float, float, float]
Quat = tuple[float, float, float, float]

IDENTITY_QUAT: Quat = (0.0, 0.0, 0.0, 1.0)


def _empty_f32() -> np.ndarray:
    return np.zeros(0, dtype=np.float32)


def _empty_points() -> np.ndarray:
    return np.zeros((0, 3), dtype=np.float32)


# --------------------------------------------------------------------------- geometry


@dataclass(frozen=True, slots=True)
class Pose:
    """A rigid transform: translation in metres, roll/pitch/yaw in radians (REP-103, XYZ-fixed)."""

    x: float = 0.0
    y: float = 0.0
    z: float = 0.0
    roll: float = 0.0
    pitch: float = 0.0
    yaw: float = 0.0

    def rotation(self) -> np.ndarray:
        """3x3 rotation R = Rz(yaw) @ Ry(pitch) @ Rx(roll)."""
        cr, sr = math.cos(self.roll), math.sin(self.roll)
        cp, sp = math.cos(self.pitch), math.sin(self.pitch)
        cy, sy = math.cos(self.yaw), math.sin(self.yaw)
        return np.array(
            [
                [cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr],
                [sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr],
                [-sp, cp * sr, cp * cr],
            ]
        )

    def matrix(self) -> np.ndarray:
        """4x4 homogeneous transform from the child frame into the parent frame."""
        m = np.eye(4)
        m[:3, :3] = self.rotation()
        m[:3, 3] = (self.x, self.y, self.z)
        return m

    def quaternion(self) -> Quat:
        return quat_from_rpy(self.roll, self.pitch, self.yaw)


def quat_from_rpy(roll: float, pitch: float, yaw: float) -> Quat:
    """(x, y, z, w) of R = Rz(yaw) Ry(pitch) Rx(roll)."""
    cr, sr = math.cos(roll / 2), math.sin(roll / 2)
    cp, sp = math.cos(pitch / 2), math.sin(pitch / 2)
    cy, sy = math.cos(yaw / 2), math.sin(yaw / 2)
    return (
        sr * cp * cy - cr * sp * sy,
        cr * sp * cy + sr * cp * sy,
        cr * cp * sy - sr * sp * cy,
        cr * cp * cy + sr * sp * sy,
    )


def rpy_from_quat(q: Quat) -> Vec3:
    """(roll, pitch, yaw) in radians of an (x, y, z, w) quaternion."""
    x, y, z, w = q
    roll = math.atan2(2 * (w * x + y * z), 1 - 2 * (x * x + y * y))
    pitch = math.asin(max(-1.0, min(1.0, 2 * (w * y - z * x))))
    yaw = math.atan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))
    return roll, pitch, yaw


# --------------------------------------------------------------------------- sensors


@dataclass(frozen=True, slots=True, eq=False)
class LaserScan:
    """One 2D LiDAR sweep in the sensor frame: counter-clockwise positive, 0 straight ahead.

    ``ranges`` in metres, NaN where the device reported no return or an error code.
    ``stamp_ns`` is the time of the first step; step ``i`` was measured at
    ``stamp_ns + i * time_increment_s * 1e9`` (per-step timing, needed for deskew).
    """

    stamp_ns: int
    recv_ns: int
    frame_id: str
    angle_min: float
    angle_increment: float
    time_increment_s: float
    scan_time_s: float
    range_min: float
    range_max: float
    ranges: np.ndarray = field(default_factory=_empty_f32)
    intensities: np.ndarray | None = None
    echoes: np.ndarray | None = None  # (N, k) multi-echo ranges in m, NaN-padded
    device_time: int | None = None

    @property
    def angles(self) -> np.ndarray:
        return self.angle_min + self.angle_increment * np.arange(len(self.ranges))

    def step_times_ns(self) -> np.ndarray:
        return self.stamp_ns + np.round(
            np.arange(len(self.ranges)) * self.time_increment_s * 1e9
        ).astype(np.int64)


@dataclass(frozen=True, slots=True)
class ImuSample:
    """AHRS output: orientation of the sensor frame in ENU, rates in rad/s, accelerations in m/s²."""

    stamp_ns: int
    recv_ns: int
    frame_id: str
    orientation: Quat | None = None
    angular_velocity: Vec3 | None = None
    linear_acceleration: Vec3 | None = None
    free_acceleration: Vec3 | None = None
    magnetic_field: Vec3 | None = None  # arbitrary units normalised to the earth field, as Xsens
    status_word: int | None = None
    packet_counter: int | None = None
    device_time: int | None = None  # Xsens SampleTimeFine, 10 kHz ticks


class FixQuality(enum.IntEnum):
    """NMEA GGA fix quality (0–8)."""

    NONE = 0
    SINGLE = 1
    DGPS = 2
    PPS = 3
    RTK_FIXED = 4
    RTK_FLOAT = 5
    DEAD_RECKONING = 6
    MANUAL = 7
    SIMULATION = 8


@dataclass(frozen=True, slots=True)
class GnssFix:
    """A position fix of one antenna. ``alt_m`` is height above the ellipsoid where known."""

    stamp_ns: int
    recv_ns: int
    frame_id: str
    lat_deg: float
    lon_deg: float
    alt_m: float
    quality: FixQuality = FixQuality.NONE
    num_sats: int = 0
    hdop: float = math.nan
    # ENU position covariance, row-major 3x3, m²; None when unknown
    position_covariance: tuple[float, ...] | None = None
    speed_mps: float | None = None
    track_rad: float | None = None  # course over ground, ENU: counter-clockwise from east
    age_of_corrections_s: float | None = None
    station_id: int | None = None
    utc_time_s: float | None = None  # seconds since midnight UTC
    device_time: int | None = None  # GNSS time of the fix in ns since the GPS epoch, where known


@dataclass(frozen=True, slots=True)
class GnssHeading:
    """Dual-antenna (or INS) attitude. ``yaw_rad`` is ENU: counter-clockwise from east."""

    stamp_ns: int
    recv_ns: int
    frame_id: str
    yaw_rad: float
    pitch_rad: float | None = None
    roll_rad: float | None = None
    yaw_sigma_rad: float | None = None
    baseline_m: float | None = None
    utc_time_s: float | None = None
    device_time: int | None = None

    @property
    def heading_deg(self) -> float:
        """True heading in degrees, clockwise from north, as a receiver reports it."""
        return math.degrees(math.pi / 2 - self.yaw_rad) % 360.0


@dataclass(frozen=True, slots=True)
class CameraIntrinsics:
    """Pinhole model of the RGB image that depth is aligned to."""

    width: int
    height: int
    fx: float
    fy: float
    cx: float
    cy: float
    distortion_model: str = "none"  # none | plumb_bob | rational_polynomial | equidistant
    # (and inverse_brown_conrady: RealSense coefficients that map pixel → ideal)
    distortion: tuple[float, ...] = ()

    def matrix(self) -> np.ndarray:
        return np.array([[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]])


@dataclass(frozen=True, slots=True, eq=False)
class RgbdFrame:
    """Colour + depth aligned to colour. Depth in metres (float32), NaN where invalid.

    ``frame_id`` is the camera's optical frame (z forward, x right, y down); ``mount`` is the
    camera body frame (REP-103) in ``base_link``.
    """

    stamp_ns: int
    recv_ns: int
    frame_id: str
    rgb: np.ndarray
    depth: np.ndarray
    intrinsics: CameraIntrinsics
    mount: Pose = Pose()
    confidence: np.ndarray | None = None
    imu: tuple[ImuSample, ...] = ()
    device_time: int | None = None
    sequence: int | None = None


@dataclass(frozen=True, slots=True, eq=False)
class LabelImage:
    """Per-pixel ground truth of a (simulated) camera frame, aligned with its colour image:
    ``labels`` (H, W) uint8 classes and ``instances`` (H, W) int32 object ids (0 = none).
    The simulator's class values are listed in ``agrihil.sim.segmentation``."""

    stamp_ns: int
    recv_ns: int
    frame_id: str
    labels: np.ndarray
    instances: np.ndarray
    intrinsics: CameraIntrinsics


@dataclass(frozen=True, slots=True)
class CanFrame:
    """One CAN frame as seen on a bus, in either direction."""

    stamp_ns: int
    recv_ns: int
    channel: str
    arbitration_id: int
    data: bytes
    is_extended_id: bool = False
    is_remote_frame: bool = False
    is_error_frame: bool = False
    is_rx: bool = True


@dataclass(frozen=True, slots=True)
class RawChunk:
    """Bytes on one device's wire (recorded as agrihil_msgs/RawChunk)."""

    stamp_ns: int  # arrival time
    device: str
    data: bytes
    from_device: bool = True


# --------------------------------------------------------------------------- actuators


class DriveState(enum.StrEnum):
    DISABLED = "disabled"
    READY = "ready"
    ENABLED = "enabled"
    QUICK_STOP = "quick_stop"
    FAULT = "fault"
    OFFLINE = "offline"


@dataclass(frozen=True, slots=True)
class MotorState:
    """Measured state of one motor channel, in SI at the joint (wheel or steering axis)."""

    stamp_ns: int
    recv_ns: int
    device: str
    channel: int
    state: DriveState
    velocity_rad_s: float = 0.0
    position_rad: float = 0.0
    current_a: float | None = None
    bus_voltage_v: float | None = None
    faults: tuple[str, ...] = ()


class MotorMode(enum.StrEnum):
    VELOCITY = "velocity"
    POSITION = "position"


@dataclass(frozen=True, slots=True)
class MotorCommand:
    """Set-point for one motor channel, in SI at the joint."""

    stamp_ns: int
    device: str
    channel: int
    mode: MotorMode
    value: float  # rad/s (velocity) or rad (position)


@dataclass(frozen=True, slots=True)
class SteeringCommand:
    """What control asks of the drive.

    ``normalized`` is seed 003's steering value in [-1, 1] (positive = left); drives use
    ``speed_mps`` with either ``yaw_rate_rad_s`` (differential) or ``steering_angle_rad``
    (Ackermann).
    """

    stamp_ns: int
    source: str
    speed_mps: float
    yaw_rate_rad_s: float = 0.0
    steering_angle_rad: float | None = None
    normalized: float = 0.0


# --------------------------------------------------------------------------- fusion


@dataclass(frozen=True, slots=True, eq=False)
class PointCloud:
    """Points (N, 3) float32 in ``frame_id``; optional per-point channels of length N."""

    stamp_ns: int
    frame_id: str
    points: np.ndarray = field(default_factory=_empty_points)
    intensities: np.ndarray | None = None
    colors: np.ndarray | None = None  # (N, 3) uint8
    labels: np.ndarray | None = None  # (N,) int32 class or cluster id
    times_ns: np.ndarray | None = None  # per-point acquisition time


@dataclass(frozen=True, slots=True)
class PoseEstimate:
    """Pose of ``child_frame_id`` (usually base_link) in ``frame_id`` (usually world, local ENU)."""

    stamp_ns: int
    frame_id: str
    child_frame_id: str
    position: Vec3
    orientation: Quat
    covariance: tuple[float, ...] | None = None  # 6x6 row-major (x y z roll pitch yaw)
    linear_velocity: Vec3 | None = None  # in child frame
    angular_velocity: Vec3 | None = None  # in child frame
    degraded: bool = False
    source: str = ""


@dataclass(frozen=True, slots=True)
class Odometry:
    """Wheel odometry of base_link: increments integrated in its own odom frame."""

    stamp_ns: int
    x: float
    y: float
    yaw: float
    linear_mps: float
    angular_rad_s: float
    steering_angle_rad: float | None = None


# --------------------------------------------------------------------------- perception


@dataclass(frozen=True, slots=True)
class RowLine:
    """One crop row as a line in the estimate's frame."""

    id: int  # stable while tracked, -1 when untracked
    point: Vec3  # a point on the row's centre line
    direction: Vec3  # unit vector along the row, pointing forward
    confidence: float = 1.0


@dataclass(frozen=True, slots=True)
class RowEstimate:
    """Output of every row detector, in base_link."""

    stamp_ns: int
    source: str  # lidar | gridmap | camera | fused
    rows: tuple[RowLine, ...]
    valid: bool
    lateral_offset_m: float = math.nan  # guidance row's signed offset, +y (left)
    heading_error_rad: float = math.nan  # angle from base_link x to the row, counter-clockwise
    steering_command: float = 0.0  # seed 003's value in [-1, 1]
    frame_id: str = "base_link"


@dataclass(frozen=True, slots=True)
class LeaderEstimate:
    stamp_ns: int
    detected: bool
    position: Vec3 = (math.nan, math.nan, math.nan)  # cab rear-window centre in base_link
    heading_rad: float = math.nan
    speed_mps: float = math.nan
    seconds_since_seen: float = math.inf
    frame_id: str = "base_link"


class SafetyLevel(enum.StrEnum):
    IDLE = "idle"
    ARMED = "armed"
    ACTIVE = "active"
    STOPPING = "stopping"
    STOPPED = "stopped"
    FAULT = "fault"


@dataclass(frozen=True, slots=True)
class SafetyState:
    stamp_ns: int
    state: SafetyLevel
    reason: str = ""


class SafetyAction(enum.StrEnum):
    ARM = "arm"
    RESUME = "resume"
    STOP = "stop"
    ESTOP = "estop"


@dataclass(frozen=True, slots=True)
class SafetyCommand:
    """An operator's (or an e-stop input's) request to the safety supervisor, on
    ``/safety/command``; ``source`` names who asked (``cli``, ``demo``, a device)."""

    stamp_ns: int
    action: str  # a SafetyAction value
    source: str = ""


class DiagnosticLevel(enum.IntEnum):
    """As diagnostic_msgs/DiagnosticStatus."""

    OK = 0
    WARN = 1
    ERROR = 2
    STALE = 3


@dataclass(frozen=True, slots=True)
class Diagnostic:
    """A status line about one device or component, with key/value figures."""

    stamp_ns: int
    name: str  # device or component name
    level: DiagnosticLevel
    message: str
    values: tuple[tuple[str, str], ...] = ()

    def value(self, key: str, default: str | None = None) -> str | None:
        return dict(self.values).get(key, default)


# --------------------------------------------------------------------------- comparison

Message = Any  # any dataclass of this module


def _feed(h: Any, value: Any) -> None:
    if isinstance(value, np.ndarray):
        h.update(f"nd{value.dtype.str}{value.shape}".encode())
        h.update(np.ascontiguousarray(value).tobytes())
    elif dataclasses.is_dataclass(value) and not isinstance(value, type):
        h.update(type(value).__name__.encode())
        for f in dataclasses.fields(value):
            h.update(f.name.encode())
            _feed(h, getattr(value, f.name))
    elif isinstance(value, (tuple, list)):
        h.update(f"seq{len(value)}".encode())
        for v in value:
            _feed(h, v)
    elif isinstance(value, float):
        h.update(b"f" + struct.pack("<d", value))
    elif isinstance(value, (bytes, bytearray)):
        h.update(b"b" + bytes(value))
    else:
        h.update(repr(value).encode())


def message_digest(msg: Message) -> str:
    """A stable hex digest of a message's type and every field, arrays included."""
    h = hashlib.blake2b(digest_size=16)
    _feed(h, msg)
    return h.hexdigest()


def messages_equal(a: Message, b: Message) -> bool:
    """Field-by-field equality that also compares numpy arrays (NaN equal to NaN)."""
    return message_digest(a) == message_digest(b)


# --------------------------------------------------------------------------- actuator requests


class MotorAction(enum.StrEnum):
    ENABLE = "enable"
    DISABLE = "disable"
    QUICK_STOP = "quick_stop"
    FAULT_RESET = "fault_reset"


@dataclass(frozen=True, slots=True)
class MotorControl:
    """An explicit request to a motor controller (``/<device>/control``): recovery from a
    fault is never automatic, someone asks for ``fault_reset`` and then ``enable``."""

    stamp_ns: int
    device: str
    action: MotorAction
    channel: int = 0  # 0 = every channel of the device


# --------------------------------------------------------------------------- camera frames
# The one definition of the camera frame convention (RgbdFrame.frame_id is the optical frame,
# RgbdFrame.mount places the REP-103 body frame in base_link). It sits here, at the bottom
# layer, because both the camera drivers and fusion need it; agrihil.drivers.camera.frames
# re-exports it with the helpers drivers use.
#   body x =  optical z (forward),  body y = -optical x (left),  body z = -optical y (up)
R_BODY_OPTICAL = np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])


def camera_optical_to_base(mount: Pose) -> np.ndarray:
    """4x4 transform taking points in a camera's optical frame (z forward, x right, y down)
    into base_link, given the mount pose of the camera's REP-103 body frame."""
    m = np.eye(4)
    m[:3, :3] = R_BODY_OPTICAL
    return mount.matrix() @ m
