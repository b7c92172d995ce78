"""Injected mount errors: the device the simulator measures through, against the one the
stack is told about.

A scenario's ``mount_errors.<device>`` (:class:`agrihil.sim.scenario.MountError`) is added to
the vehicle config's mount — translation in metres, roll/pitch/yaw in degrees, field by
field — to give the *true* mount the sensor models ray-cast, render and integrate through.
The stack (drivers, fusion, every message that carries a mount) keeps the config's values,
so the difference is exactly what ``agrihil calibrate`` has to find.

A time offset makes a device's data lag its stamps: :class:`LaggedVehicle` answers pose
queries at ``t − offset``, so a sample stamped ``t`` shows the vehicle where it was then.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from agrihil.config import Device, DriverType, Vehicle
from agrihil.errors import UserError
from agrihil.sim.scenario import MountError, Scenario
from agrihil.sim.vehicle import SimVehicle


class LaggedVehicle:
    """A vehicle whose poses are those of ``inner`` ``lag_s`` earlier (everything else the
    inner vehicle's own)."""

    def __init__(self, inner: SimVehicle, lag_s: float) -> None:
        self.inner = inner
        self.lag_s = lag_s

    def poses(self, t_s: np.ndarray | float) -> Any:
        return self.inner.poses(np.asarray(t_s, float) - self.lag_s)

    def pose(self, t_s: float) -> Any:
        return self.inner.poses(np.array([t_s - self.lag_s]))

    def __getattr__(self, name: str) -> Any:
        return getattr(self.inner, name)


def true_device(device: Device, err: MountError | None) -> Device:
    """``device`` with its mount as it really is (config + error). A dual-antenna receiver's
    secondary antenna moves with the main one and turns by the yaw error about it."""
    if err is None:
        return device
    m = device.mount
    mount = m.model_copy(update={
        "x_m": m.x_m + err.x_m, "y_m": m.y_m + err.y_m, "z_m": m.z_m + err.z_m,
        "roll_deg": m.roll_deg + err.roll_deg, "pitch_deg": m.pitch_deg + err.pitch_deg,
        "yaw_deg": m.yaw_deg + err.yaw_deg})
    options = dict(device.options)
    if device.driver == DriverType.GNSS:
        main = np.array([m.x_m, m.y_m, m.z_m])
        # the fusion default when none is configured: 1 m along +x (agrihil.sim.sensors)
        sec = np.asarray(options.get("secondary_antenna", main + [1.0, 0.0, 0.0]), float)
        c, s = math.cos(math.radians(err.yaw_deg)), math.sin(math.radians(err.yaw_deg))
        d = sec - main
        turned = np.array([c * d[0] - s * d[1], s * d[0] + c * d[1], d[2]])
        moved = main + turned + [err.x_m, err.y_m, err.z_m]
        options["secondary_antenna"] = [float(v) for v in moved]
        mount = mount.model_copy(update={"yaw_deg": m.yaw_deg})  # a lever arm has no attitude
    return device.model_copy(update={"mount": mount, "options": options})


def check_names(scenario: Scenario, cfg: Vehicle) -> None:
    """Refuse a mount error for a device the vehicle does not have (a typo would otherwise
    inject nothing, silently)."""
    unknown = sorted(set(scenario.mount_errors) - set(cfg.devices))
    if unknown:
        raise UserError(f"scenario {scenario.name}: mount_errors names {', '.join(unknown)}, not a "
                        f"device of vehicle {cfg.name} ({', '.join(cfg.devices)})")


def vehicle_for(vehicle: SimVehicle, err: MountError | None) -> Any:
    """The vehicle as the device's (possibly late) data sees it."""
    if err is None or err.time_offset_ms == 0:
        return vehicle
    return LaggedVehicle(vehicle, err.time_offset_ms / 1000.0)
