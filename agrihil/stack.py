"""Composes a vehicle's graph from its config: the pipeline registry.

A pipeline is a named list of components built for one vehicle. Perception pipelines pull in
the fusion components they need; :func:`build_pipelines` builds several at once with those
shared components only once (``rows_lidar`` and ``rows_gridmap`` both need fusion). The
registry lives here, above fusion and perception (DESIGN.md "Layout": ``stack`` composes the
graph, pipeline registry included), so no lower layer imports a higher one. ``agrihil sim``,
``agrihil demo`` and ``agrihil replay --pipeline NAME`` build their pipelines here.

The vehicle graph (:func:`build_stack`): the configured pipelines, the controller of
``control.mode`` (registry :data:`CONTROLLERS`), the safety supervisor every motion request
passes through (``/control/request`` → ``/control/steering``) and ``Drive`` (steering →
motor commands); :func:`add_devices` adds the live drivers (real, or the emulator of a device
marked ``emulate: true``). ``agrihil run``, ``demo``, ``sim`` and ``record`` build here.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

from agrihil.config import CAMERA_DRIVERS, ControlMode, DriverType, Vehicle
from agrihil.control.drive import Drive
from agrihil.control.leader_follow import LeaderFollowComponent
from agrihil.control.rows_follow import RowFollower
from agrihil.control.safety import SafetySupervisor
from agrihil.errors import UserError
from agrihil.fusion.components import fusion_components, synced
from agrihil.perception.rows_gridmap import GridMapRowsComponent
from agrihil.perception.rows_lidar import LidarRowsComponent
from agrihil.runtime import Component

Factory = Callable[[Vehicle], list[Component]]

# The camera-rows, leader and monitoring pipelines are imported in their factories: they pull
# in scipy.signal/stats and their models (seconds of CPU), which a vehicle without them (the
# demo's strawberry robot) never needs.


def _rows_lidar(vehicle: Vehicle) -> list[Component]:
    """One seed 001 detector on the first Hokuyo (fusion publishes one cloud per scanner)."""
    lidar = next((d for d in vehicle.devices.values() if d.driver == DriverType.HOKUYO), None)
    if lidar is None:
        raise UserError(f"pipeline rows_lidar: vehicle {vehicle.name!r} has no hokuyo device")
    return [LidarRowsComponent(lidar.mount.pose())]


def _rows_gridmap(vehicle: Vehicle) -> list[Component]:
    return [GridMapRowsComponent()]


def _first_camera(vehicle: Vehicle) -> str | None:
    return next((n for n, d in vehicle.devices.items() if d.driver in CAMERA_DRIVERS), None)


def _rows_camera(vehicle: Vehicle) -> list[Component]:
    """Seed 000 on the first camera's frames as fusion syncs them (the camera fusion uses)."""
    cam = _first_camera(vehicle)
    if cam is None:
        raise UserError(f"pipeline rows_camera: vehicle {vehicle.name!r} has no camera device")
    from agrihil.perception.rows_camera.component import CameraRowsComponent
    from agrihil.perception.rows_camera.detector import CameraRowsConfig

    rc = vehicle.rows_camera
    cfg = CameraRowsConfig.for_control(rc.method, rc.roi_far_m, rc.roi_half_width_m)
    return [CameraRowsComponent(synced(f"/{cam}/rgbd"), cfg)]


def _leader(vehicle: Vehicle) -> list[Component]:
    """Seed 004's leader tractor from the configured camera's clock-synced frames."""
    name = vehicle.leader.camera or _first_camera(vehicle)
    if name is None or name not in vehicle.devices:
        raise UserError(f"pipeline leader: vehicle {vehicle.name!r} has no camera "
                        f"{'named ' + repr(name) if name else 'device'}")
    from agrihil.perception.leader.component import LeaderComponent

    try:
        return [LeaderComponent(synced(f"/{name}/rgbd"), vehicle.devices[name].mount.pose(),
                                vehicle.leader)]
    except ValueError as exc:
        raise UserError(f"pipeline leader: {exc}") from exc


def _monitoring(vehicle: Vehicle) -> list[Component]:
    """Seed 002 crop monitoring on the first RGB-D camera, with fusion's pose."""
    camera = _first_camera(vehicle)
    if camera is None:
        raise UserError(f"pipeline monitoring: vehicle {vehicle.name!r} has no RGB-D camera")
    from agrihil.perception.monitoring.component import MonitoringComponent
    from agrihil.perception.monitoring.registry import make_segmenter

    return [MonitoringComponent(camera, make_segmenter(vehicle.monitoring.segmenter))]


# name → (one-line description, fusion needed, its own components)
PIPELINES: dict[str, tuple[str, bool, Factory]] = {
    "fusion": ("clock sync, vehicle pose, LiDAR/AHRS/GNSS cloud, stereo ground plane, "
               "sensor time offsets (/fusion/...)", True, lambda v: []),
    "rows_lidar": ("seed 001 rice rows from the LiDAR cloud (/rows/lidar)", True, _rows_lidar),
    "rows_gridmap": ("seed 003 crop rows on a stereo grid map (/rows/gridmap)", True,
                     _rows_gridmap),
    "rows_camera": ("seed 000 crop rows from the camera image, tracked (/rows/camera)", True,
                    _rows_camera),
    "leader": ("seed 004 leader tractor from the stereo camera (/leader, /leader/path)", True,
               _leader),
    "monitoring": ("seed 002 plant counts and areas by tracking-via-segmentation "
                   "(/monitoring/plants)", True, _monitoring),
}


# Names the example vehicles already list whose pipelines have not landed: `config check`
# says "not available in this build" for them (a warning) and refuses any other unknown name.
# A name registered in PIPELINES above is available, whether or not it is also listed here.
PLANNED = ("lidar_cloud", "stereo_cloud", "rows_lidar", "rows_gridmap")


def check_names(names: list[str]) -> None:
    unknown = [n for n in names if n not in PIPELINES]
    if unknown:
        known = ", ".join(f"{n} ({d})" for n, (d, _, _) in PIPELINES.items())
        raise UserError(f"--pipeline {', '.join(unknown)}: no such pipeline in this build; "
                        f"available: {known}")


def build_pipelines(names: list[str], vehicle: Vehicle,
                    fusion: Factory = fusion_components) -> list[Component]:
    """The components of pipelines ``names`` for ``vehicle``, fusion's only once."""
    check_names(names)
    comps: list[Component] = []
    if any(PIPELINES[n][1] for n in names):
        comps += fusion(vehicle)
    for n in dict.fromkeys(names):
        comps += PIPELINES[n][2](vehicle)
    return comps


def build_pipeline(name: str, vehicle: Vehicle) -> list[Component]:
    """The components of pipeline ``name`` for ``vehicle``; a clear error for unknown names."""
    return build_pipelines([name], vehicle)


def pipeline_factory(name: str) -> Factory:
    """``name`` checked now, built later (replay knows its vehicle only after planning)."""
    check_names([name])
    return lambda vehicle: build_pipeline(name, vehicle)


def configured(vehicle: Vehicle) -> tuple[list[str], list[str]]:
    """(the vehicle's pipelines this build provides, the ones it does not)."""
    return ([n for n in vehicle.pipelines if n in PIPELINES],
            [n for n in vehicle.pipelines if n not in PIPELINES])


# --------------------------------------------------------------------------- control

# control.mode → the controller's components (each publishes SteeringCommand on
# /control/request with its own source); "none" has no controller and no supervisor
CONTROLLERS: dict[str, Factory] = {
    ControlMode.ROW_FOLLOWING.value: lambda v: [RowFollower(v)],
    ControlMode.LEADER_FOLLOWING.value: lambda v: [LeaderFollowComponent(v)],
}


def control_components(vehicle: Vehicle, *, drive: bool = True) -> list[Component]:
    """The controller of ``control.mode``, the safety supervisor and (``drive``) ``Drive``.

    A simulation adds its own ``Drive`` beside the emulated motors (``drive=False`` here)."""
    mode = vehicle.control.mode.value
    comps: list[Component] = []
    if mode != ControlMode.NONE.value:
        factory = CONTROLLERS.get(mode)
        if factory is None:
            raise UserError(f"control.mode {mode}: no controller in this build; available: "
                            f"{', '.join(CONTROLLERS)}")
        comps += factory(vehicle)
        comps.append(SafetySupervisor(vehicle))
    if drive and vehicle.drive is not None:
        comps.append(Drive(vehicle))
    return comps


def build_stack(vehicle: Vehicle, *, fusion: Factory = fusion_components,
                drive: bool = True) -> list[Component]:
    """Everything above the drivers for ``vehicle``: configured pipelines (with fusion when
    they need it), the controller of its mode, the supervisor, ``Drive``."""
    names = configured(vehicle)[0]
    comps = build_pipelines(names, vehicle, fusion=fusion) if names else []
    return comps + control_components(vehicle, drive=drive)


def add_devices(rt: Any, vehicle: Vehicle) -> None:
    """The vehicle's drivers on the live runtime ``rt``; a device with ``emulate: true`` gets
    its emulator behind a pty / loopback TCP (CAN: python-can's virtual bus). Shared by
    ``agrihil record``, ``run`` and ``doctor``."""
    from urllib.parse import urlsplit

    from agrihil.drivers.pairs import build_pair
    from agrihil.drivers.registry import build_driver, build_emulator

    for name, dev in vehicle.devices.items():
        if dev.emulate and dev.driver in (DriverType.CIA402, DriverType.ROBOTEQ):
            # a CAN node's twin is another controller on the same wire: python-can's
            # in-process virtual bus on the device's channel
            channel = urlsplit(dev.url).path.strip("/").split("/")[-1] or "can0"
            vdev = dev.model_copy(update={"url": f"can://virtual/{channel}"})
            rt.add(build_emulator(f"{name}_emulator", vdev, None))
            rt.add(build_driver(name, vdev))
        elif dev.emulate:
            wire = "tcp" if dev.url.startswith("tcp") else "pty"
            # a pty link where the config puts it (pty:///path/ahrs), else in a temp dir
            link = dev.url if wire == "pty" and urlsplit(dev.url).scheme == "pty" \
                and urlsplit(dev.url).path.strip("/") else None
            drv, emu = build_pair(name, dev, None, wire, url=link,
                                  rt=rt if wire == "tcp" else None)
            if wire != "tcp":
                rt.add(emu)
            rt.add(drv)
        else:
            rt.add(build_driver(name, dev))
