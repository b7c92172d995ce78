"""Calibration files: what ``agrihil calibrate`` measured, versioned, in one YAML per vehicle.

A file holds, per device, the mount values a calibration found (only the fields the method
observes: a flat-ground LiDAR fit gives height, pitch and roll, never x, y or yaw), the
device's time offset, and how it was found — serial, date, technician, method, residuals and
the thresholds its verdict used — so a later reader can tell what to trust::

    format: agrihil-calibration
    version: 1
    vehicle: rice-weeding-robot
    devices:
      front_lidar:
        serial: H1234567
        date: 2026-12-16T09:12:00Z
        technician: J. Doe
        method: lidar-mount
        mount: {z_m: 1.2231, pitch_deg: 54.62, roll_deg: 1.70}
        residuals: {line_rms_mm: 11.8}
        thresholds: {line_rms_mm: 25.0}
        passed: true

A vehicle config names its file (``calibration: cal/2026-12-16.yaml``, relative to the
config); ``agrihil.config.load_vehicle`` reads it (``load_calibration``) and
:func:`apply` lays the file's values over the config's: mounts, a camera's intrinsics
(``Device.intrinsics``, which the camera drivers publish instead of the device's own) and
time offsets (``Device.time_offset_ms``, which clock sync takes off the device's stamps).
This module sits at the bottom, under ``config``: loading a vehicle applies its file.
"""

from __future__ import annotations

import datetime as dt
from pathlib import Path
from typing import Annotated, Any, Literal

import yaml
from pydantic import BaseModel, ConfigDict, Field

FORMAT = "agrihil-calibration"
VERSION = 1
MOUNT_FIELDS = ("x_m", "y_m", "z_m", "roll_deg", "pitch_deg", "yaw_deg")


class Strict(BaseModel):
    """Unknown keys are mistakes (as in ``agrihil.config``, which imports this module)."""

    model_config = ConfigDict(extra="forbid", frozen=True)


class MountValues(Strict):
    """The mount fields a calibration determined (None: not observed, config value stays)."""

    x_m: float | None = None
    y_m: float | None = None
    z_m: float | None = None
    roll_deg: float | None = None
    pitch_deg: float | None = None
    yaw_deg: float | None = None

    def given(self) -> dict[str, float]:
        return {k: v for k, v in self.model_dump().items() if v is not None}


class Intrinsics(Strict):
    """A camera's pinhole intrinsics and distortion at one image size (the shape of
    :class:`agrihil.messages.CameraIntrinsics`), as ``calibrate camera-intrinsics`` fits them."""

    width: Annotated[int, Field(gt=0)]
    height: Annotated[int, Field(gt=0)]
    fx: Annotated[float, Field(gt=0)]
    fy: Annotated[float, Field(gt=0)]
    cx: float
    cy: float
    distortion_model: str = "none"
    distortion: tuple[float, ...] = ()


class DeviceCalibration(Strict):
    serial: str | None = None
    date: Annotated[str, Field(description="ISO 8601 UTC time of the calibration")]
    technician: str = ""
    method: str
    mount: MountValues = MountValues()
    time_offset_ms: float | None = None
    extra: dict[str, Any] = Field(default_factory=dict)  # intrinsics, heading offset ...
    residuals: dict[str, float] = Field(default_factory=dict)
    thresholds: dict[str, float] = Field(default_factory=dict)
    passed: bool

    def when(self) -> dt.datetime:
        return dt.datetime.fromisoformat(self.date.replace("Z", "+00:00"))


class CalibrationFile(Strict):
    format: Literal["agrihil-calibration"] = FORMAT
    version: Annotated[int, Field(ge=1, le=VERSION)] = VERSION
    vehicle: str = ""
    devices: dict[str, DeviceCalibration] = Field(default_factory=dict)

    def with_device(self, name: str, cal: DeviceCalibration) -> CalibrationFile:
        """A copy with one device's entry replaced (a second command keeps the first's)."""
        return self.model_copy(update={"devices": {**self.devices, name: cal}})


def save(cal: CalibrationFile, path: Path) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(yaml.safe_dump(cal.model_dump(exclude_none=True), sort_keys=False))


def apply(vehicle: Any, cal: CalibrationFile) -> Any:
    """The vehicle with every calibrated mount field laid over the config's value, a
    calibrated camera's intrinsics and a device's time offset over the config's, and a
    calibrated ``secondary_antenna`` over the option (it carries the heading offset)."""
    devices = dict(vehicle.devices)
    for name, c in cal.devices.items():
        if name in devices and c.mount.given():
            d = devices[name]
            devices[name] = d.model_copy(update={"mount": d.mount.model_copy(update=c.mount.given())})
        if name in devices and "intrinsics" in c.extra:
            intr = Intrinsics.model_validate(c.extra["intrinsics"])
            devices[name] = devices[name].model_copy(update={"intrinsics": intr})
        if name in devices and c.time_offset_ms is not None:
            devices[name] = devices[name].model_copy(update={"time_offset_ms": c.time_offset_ms})
        if name in devices and "secondary_antenna" in c.extra:
            d = devices[name]
            options = {**d.options, "secondary_antenna": list(c.extra["secondary_antenna"])}
            devices[name] = d.model_copy(update={"options": options})
    return vehicle.model_copy(update={"devices": devices})


def resolve(vehicle_path: str | Path, ref: str) -> Path:
    """A config's ``calibration:`` path, relative to the config file."""
    p = Path(ref)
    return p if p.is_absolute() else Path(vehicle_path).parent / p


def metadata(vehicle_path: str | Path, calibration: str | None) -> dict[str, str]:
    """Recording metadata for the calibration in force: its path and its text, verbatim."""
    if calibration is None:
        return {}
    p = resolve(vehicle_path, calibration)
    return {"agrihil.calibration_in_force": str(p), f"agrihil.calibration.{p.name}": p.read_text()}


def staleness(vehicle: Any, cal: CalibrationFile, now: dt.datetime | None = None) -> list[str]:
    """One line per calibration entry that is older than the vehicle's
    ``calibration_max_age_days``, whose serial differs from the device's configured one, or
    that names a device the vehicle does not have."""
    now = now or dt.datetime.now(dt.timezone.utc)
    out = []
    for name, c in cal.devices.items():
        dev = vehicle.devices.get(name)
        if dev is None:
            out.append(f"calibration entry {name}: no such device in the vehicle")
            continue
        age = (now - c.when()).total_seconds() / 86400
        if age > vehicle.calibration_max_age_days:
            out.append(f"calibration of {name} ({c.method}) is {age:.0f} days old, more than "
                       f"calibration_max_age_days {vehicle.calibration_max_age_days:g}; recalibrate")
        if dev.serial is not None and c.serial is not None and dev.serial != c.serial:
            out.append(f"calibration of {name} was made on serial {c.serial}, the device is "
                       f"serial {dev.serial}; recalibrate")
        if not c.passed:
            out.append(f"calibration of {name} ({c.method}) failed its verdict")
    return out
