"""Which class drives, and which class emulates, each kind of device — picked by config.

Like python-can's interface table: the vehicle file names a driver type (``hokuyo``,
``xsens`` ...), this table names the class, imported only when a vehicle uses it (so a robot
without a camera never imports depthai).

Constructor contract, the same for every device kind:

- driver:   ``Cls(name: str, device: agrihil.config.Device) -> runtime.Component``
- emulator: ``Cls(name: str, device: agrihil.config.Device, source: SampleSource) -> Component``

How a driver and its emulator find each other (in-memory pipe in lockstep, pseudo-terminal
or loopback TCP in real-time HIL, a python-can bus for CAN) is the transport's business:
``agrihil.drivers.transport`` and ``agrihil.drivers.canopen_motor``.
"""

from __future__ import annotations

import importlib
from typing import Any

from agrihil.config import Device, DriverType
from agrihil.drivers.sources import SampleSource
from agrihil.errors import UserError

DRIVERS: dict[DriverType, str] = {
    DriverType.HOKUYO: "agrihil.drivers.hokuyo.driver:HokuyoDriver",
    DriverType.XSENS: "agrihil.drivers.xsens.driver:XsensDriver",
    DriverType.GNSS: "agrihil.drivers.gnss.driver:GnssDriver",
    DriverType.DEPTHAI: "agrihil.drivers.camera.depthai_camera:DepthaiCamera",
    DriverType.REALSENSE: "agrihil.drivers.camera.realsense_camera:RealsenseCamera",
    DriverType.RECORDED_CAMERA: "agrihil.drivers.camera.recorded_camera:RecordedCamera",
    DriverType.SIM_CAMERA: "agrihil.drivers.camera.sim_camera:SimulatedCamera",
    DriverType.CIA402: "agrihil.drivers.canopen_motor.driver:Cia402Driver",
    DriverType.ROBOTEQ: "agrihil.drivers.canopen_motor.driver:RoboteqDriver",
}

# Cameras have no wire we can stand behind (USB3 to a Myriad X): their "emulator" is the
# simulated camera driver itself, fed by the same kind of source.
EMULATORS: dict[DriverType, str] = {
    DriverType.HOKUYO: "agrihil.drivers.hokuyo.emulator:HokuyoEmulator",
    DriverType.XSENS: "agrihil.drivers.xsens.emulator:XsensEmulator",
    DriverType.GNSS: "agrihil.drivers.gnss.emulator:GnssEmulator",
    DriverType.DEPTHAI: "agrihil.drivers.camera.sim_camera:SimulatedCamera",
    DriverType.REALSENSE: "agrihil.drivers.camera.sim_camera:SimulatedCamera",
    DriverType.RECORDED_CAMERA: "agrihil.drivers.camera.sim_camera:SimulatedCamera",
    DriverType.SIM_CAMERA: "agrihil.drivers.camera.sim_camera:SimulatedCamera",
    DriverType.CIA402: "agrihil.drivers.canopen_motor.emulator:Cia402Emulator",
    DriverType.ROBOTEQ: "agrihil.drivers.canopen_motor.emulator:RoboteqEmulator",
}


# Each driver's own options model (``devices.<name>.options``): ``config check`` validates
# every device with it, so a typo is refused before the run, not when the driver starts.
OPTIONS: dict[DriverType, str] = {
    DriverType.HOKUYO: "agrihil.drivers.hokuyo.driver:HokuyoOptions",
    DriverType.XSENS: "agrihil.drivers.xsens.driver:XsensOptions",
    DriverType.GNSS: "agrihil.drivers.gnss.driver:GnssOptions",
    DriverType.DEPTHAI: "agrihil.drivers.camera.depthai_camera:DepthaiOptions",
    DriverType.REALSENSE: "agrihil.drivers.camera.realsense_camera:RealsenseOptions",
    DriverType.RECORDED_CAMERA: "agrihil.drivers.camera.recorded_camera:RecordedCameraOptions",
    DriverType.SIM_CAMERA: "agrihil.drivers.camera.sim_camera:SimCameraOptions",
    DriverType.CIA402: "agrihil.drivers.canopen_motor.options:MotorOptions",
    DriverType.ROBOTEQ: "agrihil.drivers.canopen_motor.options:MotorOptions",
}


def _load(path: str, what: str) -> Any:
    module, _, attr = path.partition(":")
    try:
        return getattr(importlib.import_module(module), attr)
    except (ImportError, AttributeError) as exc:
        raise UserError(f"{what} {path} is not available: {exc}") from exc


def driver_class(kind: DriverType) -> Any:
    return _load(DRIVERS[kind], f"driver for {kind.value}")


def emulator_class(kind: DriverType) -> Any:
    return _load(EMULATORS[kind], f"emulator for {kind.value}")


def options_model(kind: DriverType) -> Any:
    return _load(OPTIONS[kind], f"options of {kind.value}")


def build_driver(name: str, device: Device) -> Any:
    return driver_class(device.driver)(name, device)


def build_emulator(name: str, device: Device, source: SampleSource) -> Any:
    return emulator_class(device.driver)(name, device, source)
