"""Composes a vehicle's graph from its config: the pipeline registry.

A pipeline is a named list of components built for one vehicle. Perception pipelines pull in
the fusion components they need; :func:`build_pipelines` builds several at once with those
shared components only once (``rows_lidar`` and ``rows_gridmap`` both need fusion). The
registry lives here, above fusion and perception (DESIGN.md "Layout": ``stack`` composes the
graph, pipeline registry included), so no lower layer imports a higher one. ``agrihil sim``,
``agrihil demo`` and ``agrihil replay --pipeline NAME`` build their pipelines here.
"""

from __future__ import annotations

from collections.abc import Callable

from agrihil.config import DriverType, Vehicle
from agrihil.errors import UserError
from agrihil.fusion.components import fusion_components
from agrihil.perception.monitoring.component import MonitoringComponent
from agrihil.perception.rows_gridmap import GridMapRowsComponent
from agrihil.perception.rows_lidar import LidarRowsComponent
from agrihil.runtime import Component

Factory = Callable[[Vehicle], list[Component]]


def _rows_lidar(vehicle: Vehicle) -> list[Component]:
    """One seed 001 detector on the first Hokuyo (fusion publishes one cloud per scanner)."""
    lidar = next((d for d in vehicle.devices.values() if d.driver == DriverType.HOKUYO), None)
    if lidar is None:
        raise UserError(f"pipeline rows_lidar: vehicle {vehicle.name!r} has no hokuyo device")
    return [LidarRowsComponent(lidar.mount.pose())]


def _rows_gridmap(vehicle: Vehicle) -> list[Component]:
    return [GridMapRowsComponent()]


CAMERAS = (DriverType.DEPTHAI, DriverType.REALSENSE, DriverType.RECORDED_CAMERA,
           DriverType.SIM_CAMERA)


def _monitoring(vehicle: Vehicle) -> list[Component]:
    """Seed 002 crop monitoring on the first RGB-D camera, with fusion's pose."""
    camera = next((n for n, d in vehicle.devices.items() if d.driver in CAMERAS), None)
    if camera is None:
        raise UserError(f"pipeline monitoring: vehicle {vehicle.name!r} has no RGB-D camera")
    return [MonitoringComponent(camera)]


# name → (one-line description, fusion needed, its own components)
PIPELINES: dict[str, tuple[str, bool, Factory]] = {
    "fusion": ("clock sync, vehicle pose, LiDAR/AHRS/GNSS cloud, stereo ground plane, "
               "sensor time offsets (/fusion/...)", True, lambda v: []),
    "rows_lidar": ("seed 001 rice rows from the LiDAR cloud (/rows/lidar)", True, _rows_lidar),
    "rows_gridmap": ("seed 003 crop rows on a stereo grid map (/rows/gridmap)", True,
                     _rows_gridmap),
    "monitoring": ("seed 002 plant counts and areas by tracking-via-segmentation "
                   "(/monitoring/plants)", True, _monitoring),
}


# Names the example vehicles already list whose pipelines have not landed: `config check`
# says "not available in this build" for them (a warning) and refuses any other unknown name.
# A name registered in PIPELINES above is available, whether or not it is also listed here.
PLANNED = ("lidar_cloud", "stereo_cloud", "rows_lidar", "rows_gridmap", "rows_camera", "leader")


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
