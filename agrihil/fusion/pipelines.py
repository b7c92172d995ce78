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


def build_pipeline(name: str, vehicle: Vehicle) -> list[Component]:
    """The components of pipeline ``name`` for ``vehicle``; a clear error for unknown names."""
    if name not in PIPELINES:
        known = ", ".join(f"{n} ({d})" for n, (d, _) in PIPELINES.items())
        raise UserError(f"--pipeline {name}: no such pipeline in this build; available: {known}")
    return PIPELINES[name][1](vehicle)
