"""The simulated camera's per-pixel truth: which class and which object every pixel shows,
from the same rasteriser buffers as the picture, so a segmentation network can train on
simulated frames (published as ``/truth/<camera>/segmentation``, a
:class:`~agrihil.messages.LabelImage`; recorded as ``…/segmentation/labels`` mono8,
``…/segmentation/instances`` 32SC1 and ``…/segmentation/camera_info``).

Label values (``labels``, uint8) — stable, other code may rely on them:

======  ========  =========================================================
value   name      what
======  ========  =========================================================
0       sky       nothing was hit
1       soil      bare ground, mounds (ridges), the far ground at the horizon
2       mulch     mulch foil over the mounds
3       crop      leaves and stems of the row crop (also its overhanging shoots)
4       weed      any weed
5       leader    the leader tractor: body, cab glass and tyres
6       water     standing water (paddy fields)
7       obstacle  a scenario's occluder (the box that hides a leader)
======  ========  =========================================================

Instance ids (``instances``, int32): 1 + the plant's index in ``World.plants`` on crop and
weed pixels (so ``World.plants.position[id - 1]`` is its stem), 0 everywhere else.
"""

from __future__ import annotations

import numpy as np

from agrihil.sim.world import Material

SKY, SOIL, MULCH, CROP, WEED, LEADER, WATER, OBSTACLE = range(8)
LABEL_NAMES = ("sky", "soil", "mulch", "crop", "weed", "leader", "water", "obstacle")

LABEL_OF_MATERIAL = np.zeros(256, np.uint8)
for _m, _l in {Material.NONE: SKY, Material.SOIL: SOIL, Material.MOUND: SOIL,
               Material.MULCH_FOIL: MULCH, Material.CROP: CROP, Material.WEED: WEED,
               Material.TRACTOR_BODY: LEADER, Material.CAB_WINDOW: LEADER, Material.TYRE: LEADER,
               Material.WATER: WATER, Material.OBSTACLE: OBSTACLE}.items():
    LABEL_OF_MATERIAL[_m] = _l


def labels_of(material: np.ndarray) -> np.ndarray:
    """Label image (uint8) from a material image."""
    return np.take(LABEL_OF_MATERIAL, material)


def instances_of(instance: np.ndarray) -> np.ndarray:
    """Instance image (int32, 0 = none) from plant indices (-1 = none)."""
    return (instance + 1).astype(np.int32)
