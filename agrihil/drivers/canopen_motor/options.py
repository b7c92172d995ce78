"""Device options of a CANopen motor controller (``cia402`` and ``roboteq`` devices), and where
an EDS file named in a vehicle file is found.

One model serves the driver and its emulator: both read the same device entry, so the
emulator's own knobs (time constant, acceleration limit) live here too, with defaults.

A bare EDS name is looked up in the ``eds_path`` option, then ``$AGRIHIL_EDS_PATH``
(``:``-separated), then the working directory, then the files shipped in the package
(:data:`SHIPPED_EDS_DIR`: the object dictionaries of agrihil's own emulated drives, a CiA 402
servo and a Roboteq-style dual-channel controller, which the example vehicles use). A vendor's
EDS (e35.eds, Roboteq's) is never copied into the package: point ``eds_path`` at it.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Annotated, Literal

from pydantic import Field

from agrihil.config import Device, Strict, validate_options
from agrihil.errors import UserError

SHIPPED_EDS_DIR = Path(__file__).resolve().parent / "eds"
SERVO_EDS = "agrihil_cia402_servo.eds"  # CiA 301 + the CiA 402 objects driver and emulator use
ROBOTEQ_EDS = "agrihil_roboteq_dual.eds"  # CiA 301 + Roboteq-style runtime objects, 2 channels


class MotorOptions(Strict):
    """``devices.<name>.options`` of a cia402 or roboteq device."""

    node_id: Annotated[int, Field(ge=1, le=127)]
    eds: str = Field(description="EDS or DCF file name or path")
    eds_path: list[str] = Field(default_factory=list, description="folders to look for the EDS")
    mode: Literal["profile_velocity", "velocity", "cyclic_sync_velocity", "profile_position",
                  "cyclic_sync_position"] = "profile_velocity"
    gear_ratio: Annotated[float, Field(gt=0)] = 1.0  # motor turns per joint turn
    encoder_cpr: Annotated[int, Field(gt=0)] = 4096  # increments per motor turn
    wheel_radius_m: Annotated[float, Field(gt=0)] | None = None
    velocity_unit: Literal["counts_per_s", "rpm"] = "counts_per_s"
    channels: Annotated[int, Field(ge=1, le=3)] | None = None  # roboteq: 2 by default
    max_rpm: Annotated[float, Field(gt=0)] = 3000.0  # roboteq MXRPM: command ±1000 ↔ ±max_rpm
    control_rate_hz: Annotated[float, Field(gt=0, le=1000)] = 100.0  # SYNC and RPDO rate
    # a changed velocity set-point also goes out at once, not at the next cycle (driver.py)
    rpdo_on_command: bool = True
    tpdo_trigger: Literal["sync", "timer"] | None = None  # cia402: sync, roboteq: timer
    # "driver": the layout in cia402.py/roboteq.py docs; "eds": the EDS/DCF's own mapping
    pdo_mapping: Literal["driver", "eds"] = "driver"
    heartbeat_ms: Annotated[int, Field(ge=10, le=10000)] = 100
    heartbeat_timeout_factor: Annotated[float, Field(gt=1.0, le=2.0)] = 1.5
    command_timeout_s: Annotated[float, Field(gt=0)] = 0.5  # stale command → zero velocity
    auto_enable: bool = True
    boot_retry_s: Annotated[float, Field(gt=0)] = 1.0
    # supervision: no TPDO for this many control periods (with the heartbeat still there) is
    # a fault; more than the heartbeat timeout, so a silent node is reported as heartbeat loss
    tpdo_timeout_periods: Annotated[int, Field(ge=2, le=10000)] = 20
    # after a node left OPERATIONAL, rebooted, lost its TPDOs or its bus: "none" reports only;
    # "restart" brings the node back (NMT start, or configure again after a reboot) and keeps
    # the fault latched until a fault_reset; "re_enable" also clears that communication fault
    # and re-enables once the node is OPERATIONAL with TPDOs flowing (device faults, EMCY or
    # statusword, always wait for a fault_reset)
    recovery: Literal["none", "restart", "re_enable"] = "restart"
    profile_accel_rad_s2: Annotated[float, Field(gt=0)] = 20.0  # at the joint
    profile_velocity_rad_s: Annotated[float, Field(gt=0)] = 2.0  # position mode cruise speed
    # emulator's motor model (first-order velocity response with an acceleration limit)
    tau_s: Annotated[float, Field(gt=0)] = 0.05
    max_accel_rad_s2: Annotated[float, Field(gt=0)] = 50.0  # at the joint
    max_velocity_rad_s: Annotated[float, Field(gt=0)] = 50.0  # at the joint
    load_inertia_kgm2: Annotated[float, Field(gt=0)] = 0.5  # at the joint, for source torque


def motor_options(name: str, device: Device) -> MotorOptions:
    return validate_options(MotorOptions, name, device.options)


def find_eds(name: str, device: str, extra: list[str] | tuple[str, ...] = ()) -> Path:
    """The EDS/DCF file ``name`` for ``device``; UserError listing where it looked."""
    p = Path(name).expanduser()
    if p.is_absolute():
        if p.is_file():
            return p
        raise UserError(f"device {device}: EDS file {name} not found")
    dirs: list[Path] = [Path(d).expanduser() for d in extra]
    env = os.environ.get("AGRIHIL_EDS_PATH", "")
    dirs += [Path(d) for d in env.split(os.pathsep) if d]
    dirs += [Path.cwd(), SHIPPED_EDS_DIR]
    for d in dirs:
        if (d / p).is_file():
            return d / p
    raise UserError(f"device {device}: EDS file {name!r} not found in "
                    f"{', '.join(str(d) for d in dirs)} (set options.eds_path)")
