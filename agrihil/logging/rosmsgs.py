"""Conversion between the stack's messages (agrihil.messages) and ROS 2 messages for recordings.

A recording holds standard ROS 2 types wherever one fits, so ros2 bag, Foxglove, Lichtblick and
rerun read it without our code, and custom ``agrihil_msgs`` types for the stack's own outputs.
The custom definitions live in :data:`AGRIHIL_MSGS` as ``.msg`` text and travel in every bag
(rosbags stores the definition with each connection), so any script with ``rosbags`` reads
them: ``typestore.register(get_types_from_msg(text, name))``.

Mapping (message → ROS type; what the standard type cannot hold is listed, it is lost on the
decoded topics — the raw wire traffic on ``/<device>/raw`` keeps everything):

=================  ===========================================  ===============================
LaserScan          sensor_msgs/LaserScan (float32 angles/times)  echoes, device_time
ImuSample          sensor_msgs/Imu (+ agrihil_msgs/ImuExtras)    — (extras keep the rest)
GnssFix            sensor_msgs/NavSatFix (+ agrihil_msgs/GnssFixExtras)
GnssHeading        agrihil_msgs/GnssHeading                      —
RgbdFrame          sensor_msgs/Image|CompressedImage (color),    confidence, imu, device_time
                   sensor_msgs/Image (depth), CameraInfo
LabelImage         sensor_msgs/Image mono8 (/labels), 32SC1      —
                   (/instances), CameraInfo
PointCloud         sensor_msgs/PointCloud2 (x y z [intensity rgb label t])
PoseEstimate       agrihil_msgs/PoseEstimate                     —
Odometry           nav_msgs/Odometry                             steering_angle_rad
SteeringCommand    geometry_msgs/TwistStamped                    steering_angle_rad, normalized,
                                                                 source (see below)
Diagnostic         diagnostic_msgs/DiagnosticArray               —
RawChunk, CanFrame, MotorState, MotorCommand, MotorControl, RowEstimate, LeaderEstimate,
SafetyState, SafetyCommand:
                   agrihil_msgs/<same name>                      —
                   (can_msgs/msg/Frame, as ros2_socketcan records, is read too)
mounts             tf2_msgs/TFMessage on /tf_static
=================  ===========================================  ===============================

``None`` of an optional float is stored as NaN, of an optional integer as -1, of an optional
vector as NaN components (ROS REP-145 marks an unknown covariance with -1 in element 0).

Where the time goes: ``header.stamp`` is ``stamp_ns`` (acquisition). The bag's log time is
when the recorder saw the message; decoders take ``recv_ns`` from it.
"""

from __future__ import annotations

import math
from collections.abc import Iterable
from functools import lru_cache
from typing import Any

import numpy as np

from agrihil.messages import (
    CameraIntrinsics,
    CanFrame,
    Diagnostic,
    DiagnosticLevel,
    DriveState,
    FixQuality,
    GnssFix,
    GnssHeading,
    ImuSample,
    LabelImage,
    LaserScan,
    LeaderEstimate,
    MotorAction,
    MotorCommand,
    MotorControl,
    MotorMode,
    MotorState,
    Odometry,
    PointCloud,
    Pose,
    PoseEstimate,
    RawChunk,
    RgbdFrame,
    RowEstimate,
    RowLine,
    SafetyLevel,
    SafetyCommand,
    SafetyState,
    SteeringCommand,
    quat_from_rpy,
    rpy_from_quat,
)

NAN = math.nan

# --------------------------------------------------------------------------- custom types

AGRIHIL_MSGS: dict[str, str] = {
    "agrihil_msgs/msg/RawChunk": """\
# bytes on one device's wire
std_msgs/Header header        # stamp = arrival time; frame_id = device name
uint8 direction               # 0 from device, 1 to device
uint8[] data
""",
    "agrihil_msgs/msg/RowLine": """\
# one crop row as a line in header.frame_id
int32 id                      # stable while tracked, -1 when untracked
geometry_msgs/Point point     # a point on the row's centre line
geometry_msgs/Vector3 direction   # unit vector along the row, pointing forward
float32 confidence
""",
    "agrihil_msgs/msg/RowEstimate": """\
# output of every row detector
std_msgs/Header header        # stamp = acquisition time of the data; frame_id = base_link
string source                 # lidar | gridmap | camera | fused
agrihil_msgs/RowLine[] rows
bool valid                    # false when the detector failed this frame
float32 lateral_offset_m      # guidance row's signed offset, +y (left) of base_link
float32 heading_error_rad     # angle from base_link x to the guidance row, counter-clockwise
float32 steering_command      # seed 003's value in [-1, 1]
""",
    "agrihil_msgs/msg/LeaderEstimate": """\
std_msgs/Header header        # frame_id = base_link
bool detected
geometry_msgs/Point position  # cab rear-window centre: x longitudinal, y lateral
float32 heading_rad
float32 speed_mps
float32 seconds_since_seen
""",
    "agrihil_msgs/msg/SafetyState": """\
std_msgs/Header header
string state                  # idle | armed | active | stopping | stopped | fault
string reason
""",
    "agrihil_msgs/msg/SafetyCommand": """\
std_msgs/Header header
string action                 # arm | resume | stop | estop
string source                 # who asked: cli, demo, a device
""",
    "agrihil_msgs/msg/CanFrame": """\
# one CAN frame on a bus, either direction
std_msgs/Header header        # stamp = stamp_ns; frame_id = channel (can0)
uint32 arbitration_id
bool is_extended_id
bool is_remote_frame
bool is_error_frame
bool is_rx                    # true: received from the bus; false: sent by the stack
uint8[] data
int64 recv_ns                 # when the frame arrived, stack clock
""",
    "agrihil_msgs/msg/MotorState": """\
# measured state of one motor channel, SI at the joint
std_msgs/Header header        # frame_id = device name
uint8 channel
string state                  # disabled | ready | enabled | quick_stop | fault | offline
float64 velocity_rad_s
float64 position_rad
float64 current_a             # NaN when unknown
float64 bus_voltage_v         # NaN when unknown
string[] faults
int64 recv_ns
""",
    "agrihil_msgs/msg/MotorCommand": """\
# set-point for one motor channel, SI at the joint
std_msgs/Header header        # frame_id = device name
uint8 channel
string mode                   # velocity | position
float64 value                 # rad/s (velocity) or rad (position)
""",
    "agrihil_msgs/msg/MotorControl": """\
# an explicit request to a motor controller (/<device>/control)
std_msgs/Header header        # frame_id = device name
string action                 # enable | disable | quick_stop | fault_reset
uint8 channel                 # 0 = every channel of the device
""",
    "agrihil_msgs/msg/GnssHeading": """\
# dual-antenna (or INS) attitude; yaw ENU, counter-clockwise from east
std_msgs/Header header        # frame_id = receiver
float64 yaw_rad
float64 pitch_rad             # NaN when unknown
float64 roll_rad              # NaN when unknown
float64 yaw_sigma_rad         # NaN when unknown
float64 baseline_m            # NaN when unknown
float64 utc_time_s            # NaN when unknown
int64 device_time             # -1 when unknown
int64 recv_ns
""",
    "agrihil_msgs/msg/PoseEstimate": """\
# pose of child_frame_id in header.frame_id (usually world, local ENU)
std_msgs/Header header
string child_frame_id
geometry_msgs/Pose pose
float64[] covariance          # 6x6 row-major (x y z roll pitch yaw); empty when unknown
geometry_msgs/Vector3 linear_velocity    # child frame; NaN when unknown
geometry_msgs/Vector3 angular_velocity   # child frame; NaN when unknown
bool degraded
string source
""",
    "agrihil_msgs/msg/ImuExtras": """\
# what sensor_msgs/Imu cannot carry, on /<device>/imu_extras
std_msgs/Header header
geometry_msgs/Vector3 free_acceleration  # NaN when unknown
geometry_msgs/Vector3 magnetic_field     # NaN when unknown (Xsens a.u.)
int64 status_word             # -1 when unknown
int64 packet_counter          # -1 when unknown
int64 device_time             # -1 when unknown
int64 recv_ns
bool has_orientation
bool has_angular_velocity
bool has_linear_acceleration
""",
    "agrihil_msgs/msg/GnssFixExtras": """\
# what sensor_msgs/NavSatFix cannot carry, on /<device>/fix_extras
std_msgs/Header header
uint8 quality                 # NMEA GGA quality 0-8
uint16 num_sats
float64 hdop                  # NaN when unknown
float64 speed_mps             # NaN when unknown
float64 track_rad             # NaN when unknown; ENU, counter-clockwise from east
float64 age_of_corrections_s  # NaN when unknown
int32 station_id              # -1 when unknown
float64 utc_time_s            # NaN when unknown
int64 device_time             # -1 when unknown
int64 recv_ns
""",
}


# ros2_socketcan's frame, which `agrihil can import` writes: read (not written) by us, so
# imported CAN logs and our recordings look alike to info/export/replay
CAN_MSGS_FRAME = """\
std_msgs/Header header
uint32 id
bool is_rtr
bool is_extended
bool is_error
uint8 dlc
uint8[8] data
"""


@lru_cache(maxsize=1)
def typestore() -> Any:
    """ROS 2 Humble's standard types plus agrihil_msgs (cached; the store is read-only here)."""
    from rosbags.typesys import Stores, get_types_from_msg, get_typestore

    store = get_typestore(Stores.ROS2_HUMBLE)
    types: dict[str, Any] = {}
    for name, text in AGRIHIL_MSGS.items():
        types.update(get_types_from_msg(text, name))
    types.update(get_types_from_msg(CAN_MSGS_FRAME, "can_msgs/msg/Frame"))
    store.register(types)
    return store


def register_agrihil_msgs(store: Any) -> Any:
    """Add the agrihil_msgs definitions to someone else's typestore (e.g. an AnyReader's)."""
    from rosbags.typesys import get_types_from_msg

    types: dict[str, Any] = {}
    for name, text in AGRIHIL_MSGS.items():
        types.update(get_types_from_msg(text, name))
    store.register(types)
    return store


def T(name: str) -> Any:  # noqa: N802 - reads like a type constructor at the call sites
    """The rosbags class of a ROS type, ``T("sensor_msgs/msg/Imu")``."""
    return typestore().types[name]


def serialize(msg: Any, msgtype: str) -> bytes:
    return bytes(typestore().serialize_cdr(msg, msgtype))


def deserialize(data: bytes | memoryview, msgtype: str) -> Any:
    return typestore().deserialize_cdr(data, msgtype)


# --------------------------------------------------------------------------- small helpers


def _header(stamp_ns: int, frame_id: str) -> Any:
    sec, nsec = divmod(int(stamp_ns), 1_000_000_000)
    return T("std_msgs/msg/Header")(
        stamp=T("builtin_interfaces/msg/Time")(sec=sec, nanosec=nsec), frame_id=frame_id)


def stamp_of(header: Any) -> int:
    return int(header.stamp.sec) * 1_000_000_000 + int(header.stamp.nanosec)


def _vec3(v: Iterable[float] | None) -> Any:
    x, y, z = (NAN, NAN, NAN) if v is None else v
    return T("geometry_msgs/msg/Vector3")(x=float(x), y=float(y), z=float(z))


def _point(v: Iterable[float]) -> Any:
    x, y, z = v
    return T("geometry_msgs/msg/Point")(x=float(x), y=float(y), z=float(z))


def _quat(q: Iterable[float] | None) -> Any:
    x, y, z, w = (0.0, 0.0, 0.0, 1.0) if q is None else q
    return T("geometry_msgs/msg/Quaternion")(x=float(x), y=float(y), z=float(z), w=float(w))


def _tuple3(v: Any) -> tuple[float, float, float] | None:
    t = (float(v.x), float(v.y), float(v.z))
    return None if all(math.isnan(c) for c in t) else t


def _opt_f(v: float | None) -> float:
    return NAN if v is None else float(v)


def _f_opt(v: float) -> float | None:
    return None if math.isnan(v) else float(v)


def _opt_i(v: int | None) -> int:
    return -1 if v is None else int(v)


def _i_opt(v: int) -> int | None:
    return None if v < 0 else int(v)


def _f32(v: float) -> float:
    """The value a float32 field gives back, so comparisons know what to expect."""
    return float(np.float32(v))


_UNKNOWN_COV = np.array([-1.0] + [0.0] * 8)


# --------------------------------------------------------------------------- encoders
# Each encoder returns [(topic suffix or "", msgtype, ros message)]: "" means the message's
# own topic; a suffix such as "/camera_info" makes a sibling topic (topic + suffix).

Encoded = list[tuple[str, str, Any]]


def _enc_scan(m: LaserScan) -> Encoded:
    inten = (np.asarray(m.intensities, dtype=np.float32) if m.intensities is not None
             else np.zeros(0, dtype=np.float32))
    msg = T("sensor_msgs/msg/LaserScan")(
        header=_header(m.stamp_ns, m.frame_id), angle_min=m.angle_min,
        angle_max=m.angle_min + m.angle_increment * max(0, len(m.ranges) - 1),
        angle_increment=m.angle_increment, time_increment=m.time_increment_s,
        scan_time=m.scan_time_s, range_min=m.range_min, range_max=m.range_max,
        ranges=np.asarray(m.ranges, dtype=np.float32), intensities=inten)
    return [("", "sensor_msgs/msg/LaserScan", msg)]


def _dec_scan(r: Any, log_ns: int) -> LaserScan:
    inten = np.asarray(r.intensities, dtype=np.float32)
    return LaserScan(
        stamp_ns=stamp_of(r.header), recv_ns=log_ns, frame_id=r.header.frame_id,
        angle_min=float(r.angle_min), angle_increment=float(r.angle_increment),
        time_increment_s=float(r.time_increment), scan_time_s=float(r.scan_time),
        range_min=float(r.range_min), range_max=float(r.range_max),
        ranges=np.asarray(r.ranges, dtype=np.float32).copy(),
        intensities=inten.copy() if len(inten) else None)


def _enc_imu(m: ImuSample) -> Encoded:
    cov0 = np.zeros(9)
    imu = T("sensor_msgs/msg/Imu")(
        header=_header(m.stamp_ns, m.frame_id),
        orientation=_quat(m.orientation),
        orientation_covariance=cov0.copy() if m.orientation is not None else _UNKNOWN_COV.copy(),
        angular_velocity=_vec3(m.angular_velocity or (0.0, 0.0, 0.0)),
        angular_velocity_covariance=(cov0.copy() if m.angular_velocity is not None
                                     else _UNKNOWN_COV.copy()),
        linear_acceleration=_vec3(m.linear_acceleration or (0.0, 0.0, 0.0)),
        linear_acceleration_covariance=(cov0.copy() if m.linear_acceleration is not None
                                        else _UNKNOWN_COV.copy()))
    extras = T("agrihil_msgs/msg/ImuExtras")(
        header=_header(m.stamp_ns, m.frame_id), free_acceleration=_vec3(m.free_acceleration),
        magnetic_field=_vec3(m.magnetic_field), status_word=_opt_i(m.status_word),
        packet_counter=_opt_i(m.packet_counter), device_time=_opt_i(m.device_time),
        recv_ns=m.recv_ns, has_orientation=m.orientation is not None,
        has_angular_velocity=m.angular_velocity is not None,
        has_linear_acceleration=m.linear_acceleration is not None)
    return [("", "sensor_msgs/msg/Imu", imu), ("_extras", "agrihil_msgs/msg/ImuExtras", extras)]


def _dec_imu(r: Any, log_ns: int, extras: Any | None = None) -> ImuSample:
    """Imu alone (a foreign bag) uses REP-145's -1 marks; with extras, the flags decide."""
    if extras is not None:
        has = (extras.has_orientation, extras.has_angular_velocity, extras.has_linear_acceleration)
    else:
        has = tuple(float(c[0]) != -1.0 for c in (
            r.orientation_covariance, r.angular_velocity_covariance,
            r.linear_acceleration_covariance))
    o = r.orientation
    kw: dict[str, Any] = dict(
        stamp_ns=stamp_of(r.header), recv_ns=log_ns, frame_id=r.header.frame_id,
        orientation=(float(o.x), float(o.y), float(o.z), float(o.w)) if has[0] else None,
        angular_velocity=_tuple3(r.angular_velocity) if has[1] else None,
        linear_acceleration=_tuple3(r.linear_acceleration) if has[2] else None)
    if extras is not None:
        kw.update(recv_ns=int(extras.recv_ns), free_acceleration=_tuple3(extras.free_acceleration),
                  magnetic_field=_tuple3(extras.magnetic_field),
                  status_word=_i_opt(extras.status_word),
                  packet_counter=_i_opt(extras.packet_counter),
                  device_time=_i_opt(extras.device_time))
    return ImuSample(**kw)


_QUALITY_TO_STATUS = {  # sensor_msgs/NavSatStatus: -1 no fix, 0 fix, 1 SBAS, 2 GBAS (RTK)
    FixQuality.NONE: -1, FixQuality.SINGLE: 0, FixQuality.DGPS: 1, FixQuality.PPS: 0,
    FixQuality.RTK_FIXED: 2, FixQuality.RTK_FLOAT: 2, FixQuality.DEAD_RECKONING: 0,
    FixQuality.MANUAL: 0, FixQuality.SIMULATION: 0,
}
_STATUS_TO_QUALITY = {-1: FixQuality.NONE, 0: FixQuality.SINGLE, 1: FixQuality.DGPS,
                      2: FixQuality.RTK_FIXED}


def _enc_fix(m: GnssFix) -> Encoded:
    if m.position_covariance is not None:
        cov, ctype = np.asarray(m.position_covariance, dtype=np.float64), 3  # KNOWN
    elif math.isfinite(m.hdop):  # approximate from HDOP, as nmea_navsat_driver does
        h2 = m.hdop * m.hdop
        cov, ctype = np.array([h2, 0, 0, 0, h2, 0, 0, 0, 4 * h2], dtype=np.float64), 1
    else:
        cov, ctype = np.zeros(9), 0
    fix = T("sensor_msgs/msg/NavSatFix")(
        header=_header(m.stamp_ns, m.frame_id),
        status=T("sensor_msgs/msg/NavSatStatus")(status=_QUALITY_TO_STATUS[FixQuality(m.quality)],
                                                 service=1),
        latitude=m.lat_deg, longitude=m.lon_deg, altitude=m.alt_m,
        position_covariance=cov, position_covariance_type=ctype)
    extras = T("agrihil_msgs/msg/GnssFixExtras")(
        header=_header(m.stamp_ns, m.frame_id), quality=int(m.quality), num_sats=m.num_sats,
        hdop=float(m.hdop), speed_mps=_opt_f(m.speed_mps), track_rad=_opt_f(m.track_rad),
        age_of_corrections_s=_opt_f(m.age_of_corrections_s), station_id=_opt_i(m.station_id),
        utc_time_s=_opt_f(m.utc_time_s), device_time=_opt_i(m.device_time), recv_ns=m.recv_ns)
    return [("", "sensor_msgs/msg/NavSatFix", fix),
            ("_extras", "agrihil_msgs/msg/GnssFixExtras", extras)]


def _dec_fix(r: Any, log_ns: int, extras: Any | None = None) -> GnssFix:
    cov = (tuple(float(c) for c in r.position_covariance)
           if r.position_covariance_type == 3 else None)
    kw: dict[str, Any] = dict(
        stamp_ns=stamp_of(r.header), recv_ns=log_ns, frame_id=r.header.frame_id,
        lat_deg=float(r.latitude), lon_deg=float(r.longitude), alt_m=float(r.altitude),
        quality=_STATUS_TO_QUALITY.get(int(r.status.status), FixQuality.SINGLE),
        position_covariance=cov)
    if r.position_covariance_type == 1 and r.position_covariance[0] > 0:
        kw["hdop"] = math.sqrt(float(r.position_covariance[0]))
    if extras is not None:
        kw.update(recv_ns=int(extras.recv_ns), quality=FixQuality(int(extras.quality)),
                  num_sats=int(extras.num_sats), hdop=float(extras.hdop),
                  speed_mps=_f_opt(extras.speed_mps), track_rad=_f_opt(extras.track_rad),
                  age_of_corrections_s=_f_opt(extras.age_of_corrections_s),
                  station_id=_i_opt(extras.station_id), utc_time_s=_f_opt(extras.utc_time_s),
                  device_time=_i_opt(extras.device_time))
    return GnssFix(**kw)


def _enc_heading(m: GnssHeading) -> Encoded:
    msg = T("agrihil_msgs/msg/GnssHeading")(
        header=_header(m.stamp_ns, m.frame_id), yaw_rad=m.yaw_rad, pitch_rad=_opt_f(m.pitch_rad),
        roll_rad=_opt_f(m.roll_rad), yaw_sigma_rad=_opt_f(m.yaw_sigma_rad),
        baseline_m=_opt_f(m.baseline_m), utc_time_s=_opt_f(m.utc_time_s),
        device_time=_opt_i(m.device_time), recv_ns=m.recv_ns)
    return [("", "agrihil_msgs/msg/GnssHeading", msg)]


def _dec_heading(r: Any, log_ns: int) -> GnssHeading:
    return GnssHeading(
        stamp_ns=stamp_of(r.header), recv_ns=int(r.recv_ns), frame_id=r.header.frame_id,
        yaw_rad=float(r.yaw_rad), pitch_rad=_f_opt(r.pitch_rad), roll_rad=_f_opt(r.roll_rad),
        yaw_sigma_rad=_f_opt(r.yaw_sigma_rad), baseline_m=_f_opt(r.baseline_m),
        utc_time_s=_f_opt(r.utc_time_s), device_time=_i_opt(r.device_time))


# -- camera


def camera_info(stamp_ns: int, frame_id: str, k: CameraIntrinsics) -> Any:
    model = "" if k.distortion_model == "none" else k.distortion_model
    kmat = np.array([k.fx, 0, k.cx, 0, k.fy, k.cy, 0, 0, 1], dtype=np.float64)
    pmat = np.array([k.fx, 0, k.cx, 0, 0, k.fy, k.cy, 0, 0, 0, 1, 0], dtype=np.float64)
    return T("sensor_msgs/msg/CameraInfo")(
        header=_header(stamp_ns, frame_id), height=k.height, width=k.width,
        distortion_model=model, d=np.asarray(k.distortion, dtype=np.float64), k=kmat,
        r=np.eye(3).reshape(-1), p=pmat, binning_x=0, binning_y=0,
        roi=T("sensor_msgs/msg/RegionOfInterest")(x_offset=0, y_offset=0, height=0, width=0,
                                                  do_rectify=False))


def intrinsics_of(info: Any) -> CameraIntrinsics:
    k = info.k
    return CameraIntrinsics(
        width=int(info.width), height=int(info.height), fx=float(k[0]), fy=float(k[4]),
        cx=float(k[2]), cy=float(k[5]), distortion_model=info.distortion_model or "none",
        distortion=tuple(float(d) for d in info.d))


def image_msg(stamp_ns: int, frame_id: str, array: np.ndarray, encoding: str) -> Any:
    a = np.ascontiguousarray(array)
    h, w = a.shape[:2]
    return T("sensor_msgs/msg/Image")(
        header=_header(stamp_ns, frame_id), height=h, width=w, encoding=encoding,
        is_bigendian=0, step=a.strides[0], data=a.reshape(-1).view(np.uint8))


_ENCODINGS = {"rgb8": (np.uint8, 3), "bgr8": (np.uint8, 3), "mono8": (np.uint8, 1),
              "rgba8": (np.uint8, 4), "bgra8": (np.uint8, 4), "mono16": (np.uint16, 1),
              "16UC1": (np.uint16, 1), "32FC1": (np.float32, 1), "8UC1": (np.uint8, 1),
              "8UC3": (np.uint8, 3), "32SC1": (np.int32, 1)}


def image_array(img: Any) -> np.ndarray:
    """An Image's pixels as (H, W[, C]) numpy, channel order as its encoding says."""
    dtype, ch = _ENCODINGS.get(img.encoding, (np.uint8, 0))
    if ch == 0:
        raise ValueError(f"image encoding {img.encoding!r} is not supported")
    raw = np.asarray(img.data, dtype=np.uint8)
    dt = np.dtype(dtype).newbyteorder(">" if img.is_bigendian else "<")
    row = raw.reshape(int(img.height), int(img.step))[:, : int(img.width) * ch * dt.itemsize]
    a = np.ascontiguousarray(row).view(dt).astype(dtype, copy=False)
    return a.reshape(int(img.height), int(img.width), ch) if ch > 1 else a.reshape(
        int(img.height), int(img.width))


def compressed_array(msg: Any) -> np.ndarray:
    """Decode a CompressedImage (jpeg/png) to RGB (colour) or its native depth (16UC1 png)."""
    import cv2

    a = cv2.imdecode(np.asarray(msg.data, dtype=np.uint8), cv2.IMREAD_UNCHANGED)
    if a is None:
        raise ValueError(f"CompressedImage format {msg.format!r} could not be decoded")
    if a.ndim == 3:
        a = cv2.cvtColor(a, cv2.COLOR_BGR2RGB)
    return a


def color_to_ros(stamp_ns: int, frame_id: str, rgb: np.ndarray, fmt: str = "raw",
                 jpeg_quality: int = 90) -> tuple[str, Any]:
    if fmt == "raw":
        return "sensor_msgs/msg/Image", image_msg(stamp_ns, frame_id, rgb, "rgb8")
    import cv2

    bgr = cv2.cvtColor(np.ascontiguousarray(rgb), cv2.COLOR_RGB2BGR)
    params = [cv2.IMWRITE_JPEG_QUALITY, jpeg_quality] if fmt == "jpeg" else [
        cv2.IMWRITE_PNG_COMPRESSION, 1]
    ok, buf = cv2.imencode(".jpg" if fmt == "jpeg" else ".png", bgr, params)
    if not ok:
        raise ValueError(f"{frame_id}: colour image could not be encoded as {fmt}")
    return "sensor_msgs/msg/CompressedImage", T("sensor_msgs/msg/CompressedImage")(
        header=_header(stamp_ns, frame_id), format="rgb8; " + fmt + " compressed bgr8",
        data=buf.reshape(-1))


def depth_to_ros(stamp_ns: int, frame_id: str, depth_m: np.ndarray, encoding: str) -> Any:
    if encoding == "32FC1":
        return image_msg(stamp_ns, frame_id, depth_m.astype(np.float32, copy=False), "32FC1")
    # 16UC1 millimetres, 0 = invalid (REP-118)
    mm = np.nan_to_num(depth_m * 1000.0, nan=0.0, posinf=0.0, neginf=0.0)
    return image_msg(stamp_ns, frame_id, np.clip(np.rint(mm), 0, 65535).astype(np.uint16),
                     "16UC1")


def depth_from_ros(img: Any) -> np.ndarray:
    a = image_array(img)
    if a.dtype == np.uint16:
        d = a.astype(np.float32) / 1000.0
        d[a == 0] = np.nan
        return d
    return a.astype(np.float32, copy=True)


def _enc_rgbd(m: RgbdFrame, color_format: str = "raw", depth_encoding: str = "32FC1") -> Encoded:
    ctype, color = color_to_ros(m.stamp_ns, m.frame_id, m.rgb, color_format)
    return [("/color", ctype, color),
            ("/depth", "sensor_msgs/msg/Image", depth_to_ros(m.stamp_ns, m.frame_id, m.depth,
                                                              depth_encoding)),
            ("/camera_info", "sensor_msgs/msg/CameraInfo",
             camera_info(m.stamp_ns, m.frame_id, m.intrinsics))]


def rgbd_from_ros(color: Any, depth: Any, info: Any, log_ns: int, mount: Pose = Pose()) -> RgbdFrame:
    """Join the three topics of one camera frame back into an RgbdFrame."""
    if hasattr(color, "format"):
        rgb = compressed_array(color)
    else:
        rgb = image_array(color)
        if color.encoding in ("bgr8", "bgra8"):
            rgb = rgb[..., 2::-1]
        elif color.encoding == "rgba8":
            rgb = rgb[..., :3]
        rgb = np.ascontiguousarray(rgb)
    return RgbdFrame(stamp_ns=stamp_of(color.header), recv_ns=log_ns,
                     frame_id=color.header.frame_id, rgb=rgb, depth=depth_from_ros(depth),
                     intrinsics=intrinsics_of(info), mount=mount)


def _enc_labels(m: LabelImage) -> Encoded:
    return [("/labels", "sensor_msgs/msg/Image", image_msg(m.stamp_ns, m.frame_id, m.labels, "mono8")),
            ("/instances", "sensor_msgs/msg/Image",
             image_msg(m.stamp_ns, m.frame_id, m.instances.astype(np.int32, copy=False), "32SC1")),
            ("/camera_info", "sensor_msgs/msg/CameraInfo",
             camera_info(m.stamp_ns, m.frame_id, m.intrinsics))]


# -- clouds

_PF = {"INT8": 1, "UINT8": 2, "INT16": 3, "UINT16": 4, "INT32": 5, "UINT32": 6, "FLOAT32": 7,
       "FLOAT64": 8}
_PF_DTYPE = {1: "i1", 2: "u1", 3: "<i2", 4: "<u2", 5: "<i4", 6: "<u4", 7: "<f4", 8: "<f8"}


def _enc_cloud(m: PointCloud) -> Encoded:
    n = len(m.points)
    cols: list[tuple[str, str, np.ndarray]] = [
        ("x", "<f4", m.points[:, 0]), ("y", "<f4", m.points[:, 1]), ("z", "<f4", m.points[:, 2])]
    if m.intensities is not None:
        cols.append(("intensity", "<f4", np.asarray(m.intensities)))
    if m.colors is not None:  # PCL's packed rgb: 0x00RRGGBB in a float32's bits
        c = np.asarray(m.colors, dtype=np.uint32)
        cols.append(("rgb", "<f4", ((c[:, 0] << 16) | (c[:, 1] << 8) | c[:, 2]).view(np.float32)))
    if m.labels is not None:
        cols.append(("label", "<i4", np.asarray(m.labels)))
    if m.times_ns is not None:  # offsets from header.stamp; float64 keeps ns exact for ±104 days
        cols.append(("t", "<f8", (np.asarray(m.times_ns, dtype=np.int64) - m.stamp_ns)
                     .astype(np.float64)))
    dtype = np.dtype([(name, dt) for name, dt, _ in cols])
    arr = np.zeros(n, dtype=dtype)
    for name, _, v in cols:
        arr[name] = v
    fields = [T("sensor_msgs/msg/PointField")(
        name=name, offset=dtype.fields[name][1],
        datatype={"<f4": 7, "<i4": 5, "<f8": 8}[dt], count=1) for name, dt, _ in cols]
    msg = T("sensor_msgs/msg/PointCloud2")(
        header=_header(m.stamp_ns, m.frame_id), height=1, width=n, fields=fields,
        is_bigendian=False, point_step=dtype.itemsize, row_step=dtype.itemsize * n,
        data=arr.view(np.uint8).reshape(-1), is_dense=True)
    return [("", "sensor_msgs/msg/PointCloud2", msg)]


def cloud_array(r: Any) -> np.ndarray:
    """A PointCloud2 as a numpy structured array (any field layout)."""
    names, formats, offsets = [], [], []
    for f in r.fields:
        names.append(f.name)
        base = np.dtype(_PF_DTYPE[int(f.datatype)])
        formats.append(base if f.count <= 1 else (base, int(f.count)))
        offsets.append(int(f.offset))
    dt = np.dtype({"names": names, "formats": formats, "offsets": offsets,
                   "itemsize": int(r.point_step)})
    if r.is_bigendian:
        dt = dt.newbyteorder(">")
    n = int(r.width) * int(r.height)
    return np.frombuffer(np.asarray(r.data, dtype=np.uint8).tobytes(), dtype=dt, count=n)


def _dec_cloud(r: Any, log_ns: int) -> PointCloud:
    a = cloud_array(r)
    names = a.dtype.names or ()
    stamp = stamp_of(r.header)
    pts = np.stack([a["x"], a["y"], a["z"]], axis=1).astype(np.float32)
    colors = None
    if "rgb" in names:
        c = np.ascontiguousarray(a["rgb"]).astype(np.float32).view(np.uint32)
        colors = np.stack([(c >> 16) & 255, (c >> 8) & 255, c & 255], axis=1).astype(np.uint8)
    return PointCloud(
        stamp_ns=stamp, frame_id=r.header.frame_id, points=pts,
        intensities=a["intensity"].astype(np.float32) if "intensity" in names else None,
        colors=colors, labels=a["label"].astype(np.int32) if "label" in names else None,
        times_ns=(np.rint(a["t"]).astype(np.int64) + stamp) if "t" in names else None)


# -- poses, odometry, commands


def _enc_pose(m: PoseEstimate) -> Encoded:
    msg = T("agrihil_msgs/msg/PoseEstimate")(
        header=_header(m.stamp_ns, m.frame_id), child_frame_id=m.child_frame_id,
        pose=T("geometry_msgs/msg/Pose")(position=_point(m.position),
                                         orientation=_quat(m.orientation)),
        covariance=np.asarray(m.covariance or (), dtype=np.float64),
        linear_velocity=_vec3(m.linear_velocity), angular_velocity=_vec3(m.angular_velocity),
        degraded=m.degraded, source=m.source)
    return [("", "agrihil_msgs/msg/PoseEstimate", msg)]


def _dec_pose(r: Any, log_ns: int) -> PoseEstimate:
    p, q = r.pose.position, r.pose.orientation
    return PoseEstimate(
        stamp_ns=stamp_of(r.header), frame_id=r.header.frame_id, child_frame_id=r.child_frame_id,
        position=(float(p.x), float(p.y), float(p.z)),
        orientation=(float(q.x), float(q.y), float(q.z), float(q.w)),
        covariance=tuple(float(c) for c in r.covariance) or None,
        linear_velocity=_tuple3(r.linear_velocity), angular_velocity=_tuple3(r.angular_velocity),
        degraded=bool(r.degraded), source=r.source)


def _enc_odom(m: Odometry) -> Encoded:
    cov = np.zeros(36)
    msg = T("nav_msgs/msg/Odometry")(
        header=_header(m.stamp_ns, "odom"), child_frame_id="base_link",
        pose=T("geometry_msgs/msg/PoseWithCovariance")(
            pose=T("geometry_msgs/msg/Pose")(position=_point((m.x, m.y, 0.0)),
                                             orientation=_quat(quat_from_rpy(0, 0, m.yaw))),
            covariance=cov.copy()),
        twist=T("geometry_msgs/msg/TwistWithCovariance")(
            twist=T("geometry_msgs/msg/Twist")(linear=_vec3((m.linear_mps, 0, 0)),
                                               angular=_vec3((0, 0, m.angular_rad_s))),
            covariance=cov.copy()))
    return [("", "nav_msgs/msg/Odometry", msg)]


def _dec_odom(r: Any, log_ns: int) -> Odometry:
    p, q = r.pose.pose.position, r.pose.pose.orientation
    yaw = rpy_from_quat((q.x, q.y, q.z, q.w))[2]
    return Odometry(stamp_ns=stamp_of(r.header), x=float(p.x), y=float(p.y), yaw=yaw,
                    linear_mps=float(r.twist.twist.linear.x),
                    angular_rad_s=float(r.twist.twist.angular.z))


def _enc_steer(m: SteeringCommand) -> Encoded:
    # TwistStamped as the issue asks: linear.x speed, angular.z yaw rate. It has no place for
    # seed 003's normalized value or an Ackermann angle; those two ride in the unused
    # linear.y / angular.x (documented here, NaN when absent) so nothing is lost.
    msg = T("geometry_msgs/msg/TwistStamped")(
        header=_header(m.stamp_ns, m.source or "base_link"),
        twist=T("geometry_msgs/msg/Twist")(
            linear=_vec3((m.speed_mps, m.normalized, 0.0)),
            angular=_vec3((_opt_f(m.steering_angle_rad), 0.0, m.yaw_rate_rad_s))))
    return [("", "geometry_msgs/msg/TwistStamped", msg)]


def _dec_steer(r: Any, log_ns: int) -> SteeringCommand:
    tw = r.twist
    return SteeringCommand(
        stamp_ns=stamp_of(r.header), source=r.header.frame_id, speed_mps=float(tw.linear.x),
        yaw_rate_rad_s=float(tw.angular.z), steering_angle_rad=_f_opt(float(tw.angular.x)),
        normalized=0.0 if math.isnan(tw.linear.y) else float(tw.linear.y))


def _enc_motor_state(m: MotorState) -> Encoded:
    msg = T("agrihil_msgs/msg/MotorState")(
        header=_header(m.stamp_ns, m.device), channel=m.channel, state=str(m.state),
        velocity_rad_s=m.velocity_rad_s, position_rad=m.position_rad,
        current_a=_opt_f(m.current_a), bus_voltage_v=_opt_f(m.bus_voltage_v),
        faults=list(m.faults), recv_ns=m.recv_ns)
    return [("", "agrihil_msgs/msg/MotorState", msg)]


def _dec_motor_state(r: Any, log_ns: int) -> MotorState:
    return MotorState(
        stamp_ns=stamp_of(r.header), recv_ns=int(r.recv_ns), device=r.header.frame_id,
        channel=int(r.channel), state=DriveState(r.state), velocity_rad_s=float(r.velocity_rad_s),
        position_rad=float(r.position_rad), current_a=_f_opt(r.current_a),
        bus_voltage_v=_f_opt(r.bus_voltage_v), faults=tuple(r.faults))


def _enc_motor_cmd(m: MotorCommand) -> Encoded:
    msg = T("agrihil_msgs/msg/MotorCommand")(header=_header(m.stamp_ns, m.device),
                                             channel=m.channel, mode=str(m.mode), value=m.value)
    return [("", "agrihil_msgs/msg/MotorCommand", msg)]


def _dec_motor_cmd(r: Any, log_ns: int) -> MotorCommand:
    return MotorCommand(stamp_ns=stamp_of(r.header), device=r.header.frame_id,
                        channel=int(r.channel), mode=MotorMode(r.mode), value=float(r.value))


def _enc_motor_control(m: MotorControl) -> Encoded:
    msg = T("agrihil_msgs/msg/MotorControl")(header=_header(m.stamp_ns, m.device),
                                             action=str(m.action), channel=m.channel)
    return [("", "agrihil_msgs/msg/MotorControl", msg)]


def _dec_motor_control(r: Any, log_ns: int) -> MotorControl:
    return MotorControl(stamp_ns=stamp_of(r.header), device=r.header.frame_id,
                        action=MotorAction(r.action), channel=int(r.channel))


# -- bytes


def _enc_raw(m: RawChunk) -> Encoded:
    msg = T("agrihil_msgs/msg/RawChunk")(header=_header(m.stamp_ns, m.device),
                                         direction=0 if m.from_device else 1,
                                         data=np.frombuffer(m.data, dtype=np.uint8))
    return [("", "agrihil_msgs/msg/RawChunk", msg)]


def _dec_raw(r: Any, log_ns: int) -> RawChunk:
    return RawChunk(stamp_ns=stamp_of(r.header), device=r.header.frame_id,
                    data=np.asarray(r.data, dtype=np.uint8).tobytes(),
                    from_device=int(r.direction) == 0)


def _dec_can_msgs(r: Any, log_ns: int) -> CanFrame:
    return CanFrame(stamp_ns=stamp_of(r.header), recv_ns=log_ns, channel=r.header.frame_id,
                    arbitration_id=int(r.id),
                    data=np.asarray(r.data, dtype=np.uint8)[: int(r.dlc)].tobytes(),
                    is_extended_id=bool(r.is_extended), is_remote_frame=bool(r.is_rtr),
                    is_error_frame=bool(r.is_error))


def _enc_can(m: CanFrame) -> Encoded:
    msg = T("agrihil_msgs/msg/CanFrame")(
        header=_header(m.stamp_ns, m.channel), arbitration_id=m.arbitration_id,
        is_extended_id=m.is_extended_id, is_remote_frame=m.is_remote_frame,
        is_error_frame=m.is_error_frame, is_rx=m.is_rx,
        data=np.frombuffer(bytes(m.data), dtype=np.uint8), recv_ns=m.recv_ns)
    return [("", "agrihil_msgs/msg/CanFrame", msg)]


def _dec_can(r: Any, log_ns: int) -> CanFrame:
    return CanFrame(stamp_ns=stamp_of(r.header), recv_ns=int(r.recv_ns), channel=r.header.frame_id,
                    arbitration_id=int(r.arbitration_id),
                    data=np.asarray(r.data, dtype=np.uint8).tobytes(),
                    is_extended_id=bool(r.is_extended_id), is_remote_frame=bool(r.is_remote_frame),
                    is_error_frame=bool(r.is_error_frame), is_rx=bool(r.is_rx))


# -- perception, safety, diagnostics


def _enc_rows(m: RowEstimate) -> Encoded:
    rows = [T("agrihil_msgs/msg/RowLine")(id=r.id, point=_point(r.point),
                                          direction=_vec3(r.direction), confidence=r.confidence)
            for r in m.rows]
    msg = T("agrihil_msgs/msg/RowEstimate")(
        header=_header(m.stamp_ns, m.frame_id), source=m.source, rows=rows, valid=m.valid,
        lateral_offset_m=m.lateral_offset_m, heading_error_rad=m.heading_error_rad,
        steering_command=m.steering_command)
    return [("", "agrihil_msgs/msg/RowEstimate", msg)]


def _dec_rows(r: Any, log_ns: int) -> RowEstimate:
    rows = tuple(RowLine(id=int(x.id), point=(float(x.point.x), float(x.point.y), float(x.point.z)),
                         direction=(float(x.direction.x), float(x.direction.y),
                                    float(x.direction.z)), confidence=float(x.confidence))
                 for x in r.rows)
    return RowEstimate(stamp_ns=stamp_of(r.header), source=r.source, rows=rows, valid=bool(r.valid),
                       lateral_offset_m=float(r.lateral_offset_m),
                       heading_error_rad=float(r.heading_error_rad),
                       steering_command=float(r.steering_command), frame_id=r.header.frame_id)


def _enc_leader(m: LeaderEstimate) -> Encoded:
    msg = T("agrihil_msgs/msg/LeaderEstimate")(
        header=_header(m.stamp_ns, m.frame_id), detected=m.detected, position=_point(m.position),
        heading_rad=m.heading_rad, speed_mps=m.speed_mps, seconds_since_seen=m.seconds_since_seen)
    return [("", "agrihil_msgs/msg/LeaderEstimate", msg)]


def _dec_leader(r: Any, log_ns: int) -> LeaderEstimate:
    p = r.position
    return LeaderEstimate(stamp_ns=stamp_of(r.header), detected=bool(r.detected),
                          position=(float(p.x), float(p.y), float(p.z)),
                          heading_rad=float(r.heading_rad), speed_mps=float(r.speed_mps),
                          seconds_since_seen=float(r.seconds_since_seen),
                          frame_id=r.header.frame_id)


def _enc_safety(m: SafetyState) -> Encoded:
    msg = T("agrihil_msgs/msg/SafetyState")(header=_header(m.stamp_ns, "base_link"),
                                            state=str(m.state), reason=m.reason)
    return [("", "agrihil_msgs/msg/SafetyState", msg)]


def _dec_safety(r: Any, log_ns: int) -> SafetyState:
    return SafetyState(stamp_ns=stamp_of(r.header), state=SafetyLevel(r.state), reason=r.reason)


def _enc_safety_cmd(m: SafetyCommand) -> Encoded:
    msg = T("agrihil_msgs/msg/SafetyCommand")(header=_header(m.stamp_ns, ""), action=m.action,
                                              source=m.source)
    return [("", "agrihil_msgs/msg/SafetyCommand", msg)]


def _dec_safety_cmd(r: Any, log_ns: int) -> SafetyCommand:
    return SafetyCommand(stamp_ns=stamp_of(r.header), action=r.action, source=r.source)


def _enc_diag(m: Diagnostic) -> Encoded:
    status = T("diagnostic_msgs/msg/DiagnosticStatus")(
        level=int(m.level), name=m.name, message=m.message, hardware_id=m.name,
        values=[T("diagnostic_msgs/msg/KeyValue")(key=k, value=v) for k, v in m.values])
    msg = T("diagnostic_msgs/msg/DiagnosticArray")(header=_header(m.stamp_ns, ""),
                                                   status=[status])
    return [("", "diagnostic_msgs/msg/DiagnosticArray", msg)]


def _dec_diags(r: Any, log_ns: int) -> list[Diagnostic]:
    stamp = stamp_of(r.header)
    out = []
    for s in r.status:
        level = int(s.level) if isinstance(s.level, int) else int.from_bytes(bytes(s.level), "little")
        out.append(Diagnostic(stamp, s.name, DiagnosticLevel(min(level, 3)), s.message,
                              tuple((kv.key, kv.value) for kv in s.values)))
    return out


# --------------------------------------------------------------------------- tables

ENCODERS: dict[type, Any] = {
    LaserScan: _enc_scan, ImuSample: _enc_imu, GnssFix: _enc_fix, GnssHeading: _enc_heading,
    RgbdFrame: _enc_rgbd, LabelImage: _enc_labels, PointCloud: _enc_cloud, PoseEstimate: _enc_pose, Odometry: _enc_odom,
    SteeringCommand: _enc_steer, MotorState: _enc_motor_state, MotorCommand: _enc_motor_cmd,
    MotorControl: _enc_motor_control,
    RawChunk: _enc_raw, CanFrame: _enc_can, RowEstimate: _enc_rows, LeaderEstimate: _enc_leader,
    SafetyState: _enc_safety, Diagnostic: _enc_diag, SafetyCommand: _enc_safety_cmd,
}

# ROS type → decoder of one message (types that need a partner topic are joined elsewhere)
DECODERS: dict[str, Any] = {
    "sensor_msgs/msg/LaserScan": _dec_scan, "sensor_msgs/msg/Imu": _dec_imu,
    "sensor_msgs/msg/NavSatFix": _dec_fix, "agrihil_msgs/msg/GnssHeading": _dec_heading,
    "sensor_msgs/msg/PointCloud2": _dec_cloud, "agrihil_msgs/msg/PoseEstimate": _dec_pose,
    "nav_msgs/msg/Odometry": _dec_odom, "geometry_msgs/msg/TwistStamped": _dec_steer,
    "agrihil_msgs/msg/MotorState": _dec_motor_state,
    "agrihil_msgs/msg/MotorCommand": _dec_motor_cmd, "agrihil_msgs/msg/RawChunk": _dec_raw,
    "agrihil_msgs/msg/MotorControl": _dec_motor_control,
    "agrihil_msgs/msg/CanFrame": _dec_can, "can_msgs/msg/Frame": _dec_can_msgs,
    "agrihil_msgs/msg/RowEstimate": _dec_rows,
    "agrihil_msgs/msg/LeaderEstimate": _dec_leader, "agrihil_msgs/msg/SafetyState": _dec_safety,
    "agrihil_msgs/msg/SafetyCommand": _dec_safety_cmd,
}


def encode(msg: Any, **options: Any) -> Encoded:
    """ROS messages for one stack message: [(topic suffix, ROS type, message)].

    ``options`` go to the camera encoder (``color_format`` raw|jpeg|png, ``depth_encoding``
    32FC1|16UC1). Raises KeyError for a type with no mapping (the recorder counts those).
    """
    enc = ENCODERS[type(msg)]
    return enc(msg, **options) if options and enc is _enc_rgbd else enc(msg)


def decode(msgtype: str, ros: Any, log_ns: int, extras: Any | None = None) -> Any:
    """The stack message of one ROS message (DiagnosticArray gives a list of Diagnostics)."""
    if msgtype == "diagnostic_msgs/msg/DiagnosticArray":
        return _dec_diags(ros, log_ns)
    if msgtype in ("sensor_msgs/msg/Imu", "sensor_msgs/msg/NavSatFix"):
        return DECODERS[msgtype](ros, log_ns, extras)
    return DECODERS[msgtype](ros, log_ns)


def mounts_tf(vehicle: Any, stamp_ns: int = 0) -> Any:
    """tf2_msgs/TFMessage of every device mount in a vehicle config (for /tf_static)."""
    transforms = []
    for name, dev in vehicle.devices.items():
        p = dev.mount.pose()
        transforms.append(T("geometry_msgs/msg/TransformStamped")(
            header=_header(stamp_ns, dev.mount.parent), child_frame_id=name,
            transform=T("geometry_msgs/msg/Transform")(
                translation=_vec3((p.x, p.y, p.z)), rotation=_quat(p.quaternion()))))
    return T("tf2_msgs/msg/TFMessage")(transforms=transforms)


def mounts_from_tf(tf: Any) -> dict[str, Pose]:
    out = {}
    for t in tf.transforms:
        tr, q = t.transform.translation, t.transform.rotation
        r, p, y = rpy_from_quat((q.x, q.y, q.z, q.w))
        out[t.child_frame_id] = Pose(float(tr.x), float(tr.y), float(tr.z), r, p, y)
    return out


def string_msg(text: str) -> Any:
    return T("std_msgs/msg/String")(data=text)
