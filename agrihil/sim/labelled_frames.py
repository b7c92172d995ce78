"""Labelled camera frames straight from the simulator, without a recording: the colour image
and its per-pixel truth (``sim/segmentation.py`` labels and instance ids) at chosen times
along a scenario's scripted path, for training and scoring segmentation networks.

The camera is the scenario vehicle's first camera; a frame costs one render (the stereo
depth is computed too, the source makes no shortcut), so callers cache what they render.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Iterator

import numpy as np

ROOT = Path(__file__).resolve().parents[2]


@dataclass
class LabelledFrame:
    rgb: np.ndarray  # (H, W, 3) uint8
    labels: np.ndarray  # (H, W) uint8, sim.segmentation values
    instances: np.ndarray  # (H, W) int32, 0 = none


def labelled_frames(scenario: str, seed: int, times_s: list[float], render_scale: float
                    ) -> Iterator[LabelledFrame]:
    """The first camera's frames at ``times_s`` of ``scenario`` built from ``seed``."""
    from agrihil.config import CAMERA_DRIVERS, load_vehicle
    from agrihil.sim.scenario import load_scenario
    from agrihil.sim.sensors import build_sources
    from agrihil.sim.vehicle import ScriptedVehicle
    from agrihil.sim.world import World

    sc = load_scenario(scenario)
    cam_model = sc.sensors.camera.model_copy(update={"render_scale": render_scale})
    sc = sc.model_copy(update={"seed": seed,
                               "sensors": sc.sensors.model_copy(update={"camera": cam_model})})
    veh = load_vehicle(ROOT / "configs" / f"{sc.vehicle}.yaml")
    name = next(n for n, d in veh.devices.items() if d.driver in CAMERA_DRIVERS)
    world = World(sc)
    src = build_sources(veh, world, ScriptedVehicle(world, veh, sc), sc)[name]
    got: dict[str, object] = {}
    src.truth = lambda topic, msg: got.__setitem__(topic, msg)
    for t in times_s:
        frame = src.sample(int(round(t * 1e9)))
        seg = got[f"/truth/{name}/segmentation"]
        yield LabelledFrame(frame.rgb, seg.labels, seg.instances)  # type: ignore[attr-defined]
