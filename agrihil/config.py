"""Vehicle configuration: pydantic models of a vehicle, its devices, mounts, pipelines, control
and recording, loaded from YAML.

A bad file raises :class:`ConfigError` holding one :class:`ConfigProblem` per mistake, each
naming the YAML path of the field (``devices.front_lidar.mount.pitch_deg``), the line, the
value found and what was expected — so a field engineer fixes all of them in one go.

Angles are degrees in YAML (people write "54.5° from vertical"), radians everywhere after
:meth:`Mount.pose`. Device options are a free mapping here; each driver validates its own
options with :func:`validate_options`, so this bottom-layer module never imports a driver.

:func:`redact_secrets` is the one place URL passwords are masked before a config is stored
or printed.
"""

from __future__ import annotations

import math
import re
from enum import StrEnum
from pathlib import Path
from typing import Annotated, Any, Literal, TypeVar
from urllib.parse import urlsplit

import yaml
from pydantic import BaseModel, ConfigDict, Field, ValidationError, field_validator, model_validator

from agrihil.calibration_file import CalibrationFile, Intrinsics, apply as apply_calibration, resolve
from agrihil.messages import Pose


class Strict(BaseModel):
    """Base of every config model: unknown keys are mistakes, not silently ignored."""

    model_config = ConfigDict(extra="forbid", frozen=True)


class VehicleKind(StrEnum):
    DIFFERENTIAL = "differential"
    ACKERMANN = "ackermann"


class DriverType(StrEnum):
    HOKUYO = "hokuyo"
    XSENS = "xsens"
    GNSS = "gnss"
    DEPTHAI = "depthai"
    REALSENSE = "realsense"
    RECORDED_CAMERA = "recorded_camera"
    SIM_CAMERA = "sim_camera"
    CIA402 = "cia402"
    ROBOTEQ = "roboteq"


# the drivers that deliver RgbdFrame (pipelines, bag import and calibration pick cameras by it)
CAMERA_DRIVERS = (DriverType.DEPTHAI, DriverType.REALSENSE, DriverType.RECORDED_CAMERA,
                  DriverType.SIM_CAMERA)

URL_SCHEMES = {"serial", "tcp", "socket", "pty", "mem", "can", "file", "depthai", "realsense", "sim"}


class Mount(Strict):
    """Pose of a device's frame in base_link: metres and degrees (REP-103, roll-pitch-yaw)."""

    x_m: float = 0.0
    y_m: float = 0.0
    z_m: float = 0.0
    roll_deg: Annotated[float, Field(ge=-180, le=180)] = 0.0
    pitch_deg: Annotated[float, Field(ge=-90, le=90)] = 0.0
    yaw_deg: Annotated[float, Field(ge=-180, le=180)] = 0.0
    parent: str = "base_link"

    def pose(self) -> Pose:
        return Pose(self.x_m, self.y_m, self.z_m, math.radians(self.roll_deg),
                    math.radians(self.pitch_deg), math.radians(self.yaw_deg))


class Device(Strict):
    """One device: which driver speaks to it, where it is (a URL) and how it is mounted."""

    driver: DriverType
    url: str = Field(description="transport URL, e.g. serial:///dev/ttyACM0?baudrate=115200")
    mount: Mount = Mount()
    emulate: bool = Field(False, description="swap the device for its emulator")
    serial: str | None = Field(None, description="serial number the calibration file must match")
    time_offset_ms: float = Field(0.0, description=(
        "how late the device's data is against its stamps, relative to the AHRS (agrihil "
        "calibrate time-offsets); clock sync takes it off"))
    intrinsics: Intrinsics | None = Field(None, description=(
        "camera intrinsics (agrihil calibrate camera-intrinsics) published instead of the "
        "device's own"))
    options: dict[str, Any] = Field(default_factory=dict)

    @field_validator("url")
    @classmethod
    def _url_has_known_scheme(cls, v: str) -> str:
        scheme = urlsplit(v).scheme
        if scheme not in URL_SCHEMES:
            raise ValueError(
                f"URL scheme {scheme or '(none)'!r} is not one of {', '.join(sorted(URL_SCHEMES))}")
        return v


class Dimensions(Strict):
    """Vehicle geometry. base_link is on the ground under the rear (tractor) or drive axle."""

    length_m: Annotated[float, Field(gt=0)]
    width_m: Annotated[float, Field(gt=0)]
    height_m: Annotated[float, Field(gt=0)] = 1.0
    wheelbase_m: Annotated[float, Field(gt=0)] | None = None
    track_m: Annotated[float, Field(gt=0)]
    wheel_radius_m: Annotated[float, Field(gt=0)]
    max_steer_deg: Annotated[float, Field(gt=0, le=80)] | None = None


class DriveConfig(Strict):
    """Which motor-controller devices move the vehicle, and the command limits."""

    left: str | None = None  # differential: device names (or device:channel)
    right: str | None = None
    traction: str | None = None  # ackermann
    steering: str | None = None
    max_speed_mps: Annotated[float, Field(gt=0)] = 1.0
    max_accel_mps2: Annotated[float, Field(gt=0)] = 0.5
    max_yaw_rate_rad_s: Annotated[float, Field(gt=0)] = 1.0
    max_steer_rate_deg_s: Annotated[float, Field(gt=0)] = 30.0


class ControlMode(StrEnum):
    NONE = "none"
    ROW_FOLLOWING = "row_following"
    LEADER_FOLLOWING = "leader_following"


class ControlConfig(Strict):
    mode: ControlMode = ControlMode.NONE
    row_source: Literal["lidar", "gridmap", "camera", "fused"] = "camera"
    speed_mps: Annotated[float, Field(ge=0)] = 0.5
    lookahead_m: Annotated[float, Field(gt=0)] = 2.0  # pure pursuit look-ahead (seed 003: 2 m)
    follow_gap_m: Annotated[float, Field(gt=0)] = 8.0  # leader following: the gap kept
    stop_gap_m: Annotated[float, Field(gt=0)] = 4.0  # minimum gap: never closer, stop here
    max_gap_m: Annotated[float, Field(gt=0)] = 20.0  # farther: stop (beyond stereo range)
    leader_lost_s: Annotated[float, Field(gt=0)] = 1.0  # leader unseen this long: stop
    watchdog_s: Annotated[float, Field(gt=0)] = 0.5
    # safety supervisor (agrihil.control.safety): a stop decelerates at stop_decel_mps2
    # (estop_decel_mps2 for an e-stop); N consecutive failed perception frames stop (seed 003
    # §3.2.4); input_max_age_s adds topic → age limits to the ones the mode needs
    stop_decel_mps2: Annotated[float, Field(gt=0)] = 0.5
    estop_decel_mps2: Annotated[float, Field(gt=0)] = 1.5
    max_invalid_frames: Annotated[int, Field(ge=1)] = 10
    input_max_age_s: dict[str, Annotated[float, Field(gt=0)]] = Field(default_factory=dict)
    # row following (agrihil.control.rows_follow)
    steering: Literal["pure_pursuit", "seed003"] = "pure_pursuit"
    headland_frames: Annotated[int, Field(ge=1)] = 5
    # acquisition creep: armed, standing, max_invalid_frames estimates and none valid yet (a
    # scan line between the plants of both rows) → roll straight ahead at acquire_speed_mps
    # until the rows are seen; none after acquire_distance_m or acquire_time_s: stop.
    # acquire_distance_m 0: no creep, standing failures stop as after the rows were seen
    acquire_distance_m: Annotated[float, Field(ge=0)] = 0.5
    acquire_speed_mps: Annotated[float, Field(gt=0)] = 0.1
    acquire_time_s: Annotated[float, Field(gt=0)] = 10.0

    @model_validator(mode="after")
    def _gaps_in_order(self) -> ControlConfig:
        if not self.stop_gap_m < self.follow_gap_m < self.max_gap_m:
            raise ValueError(f"control: need stop_gap_m < follow_gap_m < max_gap_m, got "
                             f"{self.stop_gap_m} / {self.follow_gap_m} / {self.max_gap_m}")
        return self


class RowsCameraConfig(Strict):
    """The ``rows_camera`` pipeline (seed 000): which segmentation finds the row centre lines."""

    method: Literal["classical", "deeplab"] = Field("classical", description=(
        "classical: ExG + Otsu (no training); deeplab: the shipped DeepLabv3+ checkpoint"))
    roi_far_m: Annotated[float, Field(gt=0)] | None = Field(3.5, description=(
        "search only the image rows whose ground lies within this far ahead of base_link "
        "(the look-ahead and the row beyond it); null: the whole image"))
    roi_half_width_m: Annotated[float, Field(gt=0)] | None = Field(1.2, description=(
        "and only the ground within this far either side of the vehicle's axis; null: the "
        "image's whole width"))


class MonitoringConfig(Strict):
    """The ``monitoring`` pipeline (seed 002): which segmenter finds the plants."""

    segmenter: Literal["classical", "learned"] = Field("classical", description=(
        "classical: colour thresholds and a split at the stems (no training); learned: the "
        "shipped U-Net (agrihil train plant-seg)"))


class LeaderConfig(Strict):
    """The ``leader`` pipeline (seed 004): which detector finds the leader, in which camera."""

    detector: Literal["depth", "learned", "marker"] = Field("depth", description=(
        "depth: nearest large object in the driving corridor (no training); learned: a YOLO "
        "network in ONNX (model); marker: an ArUco board centred on the rear window"))
    camera: str | None = Field(None, description="camera device name (default: the first camera)")
    model: str | None = Field(None, description=(
        "learned: none for the shipped window network, a .pt checkpoint of it "
        "(agrihil train leader-detector), or a user's YOLOv5/v8 .onnx file of the cab window"))
    runtime: Literal["torch", "opencv"] = Field("opencv", description=(
        "learned, window network: opencv (cv2.dnn on its ONNX export, the faster here) or torch"))
    input_size: Annotated[int, Field(ge=32, le=2048)] = 640
    layout: Literal["auto", "v5", "v8"] = "auto"
    window_class: Annotated[int, Field(ge=0)] = 0
    tractor_class: Annotated[int, Field(ge=0)] | None = None
    score_threshold: Annotated[float, Field(gt=0, lt=1)] = 0.25
    marker_dictionary: str = "DICT_4X4_50"
    marker_grid: tuple[int, int] = (3, 2)  # columns, rows
    marker_size_m: Annotated[float, Field(gt=0)] = 0.30
    marker_gap_m: Annotated[float, Field(gt=0)] = 0.05


class RecordingConfig(Strict):
    out_dir: str = "runs"
    raw: bool = True
    compression: Literal["none", "zstd", "lz4"] = "zstd"
    split_size_mb: Annotated[float, Field(gt=0)] | None = 1024
    split_duration_s: Annotated[float, Field(gt=0)] | None = None
    disk_floor_mb: Annotated[float, Field(ge=0)] = 512
    queue_size: Annotated[int, Field(gt=0)] = 10_000


class Projection(Strict):
    """Local metric plane: UTM by default, or Gauss–Krüger with a central meridian (seed 001)."""

    kind: Literal["utm", "gauss_kruger"] = "utm"
    central_meridian_deg: float | None = None
    origin_lat_deg: float | None = None
    origin_lon_deg: float | None = None
    origin_alt_m: float | None = None  # ellipsoidal height that is z = 0 of the local plane

    @model_validator(mode="after")
    def _gk_needs_meridian(self) -> Projection:
        if self.kind == "gauss_kruger" and self.central_meridian_deg is None:
            raise ValueError("gauss_kruger needs central_meridian_deg")
        return self


class Vehicle(Strict):
    """A whole vehicle file."""

    name: str
    kind: VehicleKind
    description: str = ""
    dimensions: Dimensions
    devices: dict[str, Device]
    drive: DriveConfig | None = None
    pipelines: list[str] = Field(default_factory=list)
    control: ControlConfig = ControlConfig()
    leader: LeaderConfig = LeaderConfig()
    rows_camera: RowsCameraConfig = RowsCameraConfig()
    monitoring: MonitoringConfig = MonitoringConfig()
    recording: RecordingConfig = RecordingConfig()
    projection: Projection = Projection()
    calibration: str | None = Field(None, description=(
        "calibration file (agrihil calibrate), relative to this file; its mounts override "
        "the ones above"))
    calibration_max_age_days: Annotated[float, Field(gt=0)] = 365.0

    @field_validator("devices")
    @classmethod
    def _device_names_are_topic_safe(cls, v: dict[str, Device]) -> dict[str, Device]:
        for name in v:
            if not name.replace("_", "").isalnum() or not name[0].isalpha():
                raise ValueError(f"device name {name!r} must be letters, digits and _ "
                                 "(it becomes a topic /<device>/...)")
        return v

    @model_validator(mode="after")
    def _drive_names_exist(self) -> Vehicle:
        if self.drive is None:
            return self
        for role in ("left", "right", "traction", "steering"):
            ref = getattr(self.drive, role)
            if ref is not None and ref.split(":")[0] not in self.devices:
                raise ValueError(f"drive.{role} names device {ref!r}, which is not in devices")
        if self.kind == VehicleKind.ACKERMANN and self.dimensions.wheelbase_m is None:
            raise ValueError("an ackermann vehicle needs dimensions.wheelbase_m")
        return self


# --------------------------------------------------------------------------- errors


class ConfigProblem(BaseModel):
    path: str
    line: int | None
    value: Any
    expected: str

    missing: bool = False

    def __str__(self) -> str:
        where = f"{self.path} (line {self.line})" if self.line else self.path
        if self.missing:
            return redact_secrets(f"{where}: {self.expected}")
        return redact_secrets(f"{where}: got {self.value!r}; {self.expected}")


class ConfigError(Exception):
    """One or more problems in a config file; ``str()`` gives one line per problem."""

    def __init__(self, source: str, problems: list[ConfigProblem]) -> None:
        self.source = source
        self.problems = problems
        super().__init__(self.__str__())

    def __str__(self) -> str:
        head = f"{self.source}: {len(self.problems)} problem(s)"
        return "\n".join([head] + [f"  {p}" for p in self.problems])


def _yaml_lines(text: str) -> dict[tuple[str, ...], int]:
    """Map each YAML path to its 1-based line, so problems can point into the file."""
    lines: dict[tuple[str, ...], int] = {}

    def walk(node: yaml.Node, path: tuple[str, ...]) -> None:
        lines[path] = node.start_mark.line + 1
        if isinstance(node, yaml.MappingNode):
            for k, v in node.value:
                walk(v, path + (str(k.value),))
                lines[path + (str(k.value),)] = k.start_mark.line + 1
        elif isinstance(node, yaml.SequenceNode):
            for i, v in enumerate(node.value):
                walk(v, path + (str(i),))

    try:
        root = yaml.compose(text)
    except yaml.YAMLError:
        return lines
    if root is not None:
        walk(root, ())
    return lines


def problems_from(exc: ValidationError, lines: dict[tuple[str, ...], int],
                  prefix: tuple[str, ...] = ()) -> list[ConfigProblem]:
    out = []
    for err in exc.errors():
        loc = prefix + tuple(str(p) for p in err["loc"] if not str(p).startswith("function-"))
        # drop pydantic's union/tag markers so the path is the one in the file
        loc = tuple(p for p in loc if not p.startswith(("is-instance", "constrained-")))
        msg = err["msg"].removeprefix("Value error, ")
        if err["type"] == "extra_forbidden":
            msg = "unknown field (check the spelling; see the docs for the allowed fields)"
        elif err["type"] == "missing":
            msg = "required field is missing"
        value = err.get("input") if err["type"] != "missing" else None
        if isinstance(value, dict):
            value = "{...}"
        line = next((lines[loc[:n]] for n in range(len(loc), -1, -1) if loc[:n] in lines), None)
        out.append(ConfigProblem(path=".".join(loc) or "(top level)", line=line, value=value,
                                 expected=msg, missing=err["type"] == "missing"))
    return out


M = TypeVar("M", bound=BaseModel)


def load_model(model: type[M], path: str | Path) -> M:
    """Read a YAML file into ``model``; raise ConfigError with every problem found."""
    p = Path(path)
    text = read_config_text(p)
    try:
        data = yaml.safe_load(text)
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        raise ConfigError(str(p), [ConfigProblem(
            path="(syntax)", line=mark.line + 1 if mark else None, value=None,
            expected=f"valid YAML ({getattr(exc, 'problem', exc)})")])
    if not isinstance(data, dict):
        raise ConfigError(str(p), [ConfigProblem(path="(top level)", line=1, value=data,
                                                 expected="a mapping of fields")])
    try:
        return model.model_validate(data)
    except ValidationError as exc:
        raise ConfigError(str(p), problems_from(exc, _yaml_lines(text))) from None


def read_config_text(path: Path) -> str:
    """The file as text; a missing file or one that is not UTF-8 is one ConfigError line."""
    try:
        raw = path.read_bytes()
    except OSError as exc:
        raise ConfigError(str(path), [ConfigProblem(path="(file)", line=None, value=str(path),
                                                    expected=f"a readable file ({exc.strerror})")])
    try:
        return raw.decode("utf-8")
    except UnicodeDecodeError as exc:
        # refused rather than guessed: Latin-1 and CP-1252 both "decode" anything, wrongly
        line = raw.count(b"\n", 0, exc.start) + 1
        raise ConfigError(str(path), [ConfigProblem(
            path="(encoding)", line=line, value=None, missing=True,
            expected=f"byte 0x{raw[exc.start]:02x} is not UTF-8; save the file as UTF-8")]) from None


def locate(problems: list[ConfigProblem], text: str) -> list[ConfigProblem]:
    """The problems with the line of their YAML path in ``text`` filled in."""
    lines = _yaml_lines(text)
    out = []
    for p in problems:
        loc = tuple(p.path.split("."))
        line = next((lines[loc[:n]] for n in range(len(loc), 0, -1) if loc[:n] in lines), None)
        out.append(p.model_copy(update={"line": p.line or line}))
    return out


def load_vehicle(path: str | Path) -> Vehicle:
    """The vehicle with its calibration file's mounts laid over the hand-measured ones."""
    vehicle = load_model(Vehicle, path)
    if vehicle.calibration is None:
        return vehicle
    return apply_calibration(vehicle, load_calibration(resolve(path, vehicle.calibration)))


def load_calibration(path: str | Path) -> CalibrationFile:
    return load_model(CalibrationFile, path)


def validate_options(model: type[M], device: str, options: dict[str, Any]) -> M:
    """Validate one device's ``options`` with the driver's own model; paths name the device."""
    try:
        return model.model_validate(options)
    except ValidationError as exc:
        raise ConfigError(f"device {device}",
                          problems_from(exc, {}, ("devices", device, "options"))) from None


# --------------------------------------------------------------------------- secrets

SECRET_MASK = "***"
# scheme://user:password@ — the password stops at the first @, / or quote (a URL must
# percent-encode those inside a password)
_URL_PASSWORD = re.compile(r"(?P<head>\b[A-Za-z][A-Za-z0-9+.-]*://[^:/@\s\"'\\]*):[^@/\s\"'\\]+@")


def redact_secrets(text: str) -> str:
    """``text`` with every URL password masked (``ntrip://user:***@caster:2101/MOUNT``).

    The one redaction of the stack: everything that stores or prints a config (recording
    metadata, the ``/agrihil/metadata`` message, CSV export, log lines, error messages) passes
    its text through here. A password kept out of the file (``password_env``,
    ``password_file``) never needs it."""
    return _URL_PASSWORD.sub(lambda m: f"{m['head']}:{SECRET_MASK}@", text)
