"""Named pipelines that `agrihil replay --pipeline NAME` (and later the vehicle graph) can run
on top of the drivers. Fusion's own graph is the first; perception pipelines (rows, leader)
register here as they land."""

from __future__ import annotations

from collections.abc import Callable

from agrihil.config import Vehicle
from agrihil.errors import UserError
from agrihil.fusion.components import fusion_components
from agrihil.runtime import Component

PIPELINES: dict[str, tuple[str, Callable[[Vehicle], list[Component]]]] = {
    "fusion": ("clock sync, vehicle pose, LiDAR/AHRS/GNSS cloud, stereo ground plane, "
               "sensor time offsets (/fusion/...)", fusion_components),
}

# Names the example vehicles already list whose pipelines have not landed: `config check`
# says "not available in this build" for them (a warning) and refuses any other unknown name.
# A name registered in PIPELINES above is available, whether or not it is also listed here.
PLANNED = ("lidar_cloud", "stereo_cloud", "rows_lidar", "rows_gridmap", "rows_camera", "leader")


def build_pipeline(name: str, vehicle: Vehicle) -> list[Component]:
    """The components of pipeline ``name`` for ``vehicle``; a clear error for unknown names."""
    if name not in PIPELINES:
        known = ", ".join(f"{n} ({d})" for n, (d, _) in PIPELINES.items())
        raise UserError(f"--pipeline {name}: no such pipeline in this build; available: {known}")
    return PIPELINES[name][1](vehicle)
