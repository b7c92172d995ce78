"""Training frames of the leader tractor (seed 004 §2.2.1), rendered by the simulator's own
camera and labelled from its per-frame truth boxes (``/truth/<camera>/leader``).

A grid of variants of the built-in ``leader-straight`` scenario: the three light conditions ×
leader paths (straight, the seed's S-curve, a tight one on rough ground) × follower poses
(centred, offset sideways, turned). The follower stands still and the leader drives away from
2 m, so each variant's frames sweep the leader from 2 m to 25 m at the angles its path gives;
frame times are chosen for evenly spread distances. Partial occlusion by the image border
comes with the near frames; occluders inside the image are the trainer's augmentation.

Each frame is written once, at the network's input size, as ``images/<variant>_<k>.png`` and
``labels/<variant>_<k>.txt`` in YOLO txt format (class cx cy w h, normalised; 0 = cab window,
1 = tractor): a cache that a later run (or ``--images`` of a user's own data) reads the same
way. A variant whose frames are all on disk is not rendered again.
"""

from __future__ import annotations

from collections.abc import Callable, Iterator
from dataclasses import dataclass
from itertools import product
from pathlib import Path

import cv2
import numpy as np

from agrihil.sim.scenario import Illumination, Scenario, load_scenario
from agrihil.sim.world import Material

LIGHTS = (Illumination.SUNNY, Illumination.CLOUDY, Illumination.OVERCAST)
# (path, amplitude m, wavelength m, terrain roughness m)
PATHS = (("straight", 0.0, 30.0, 0.01), ("s_curve", 2.0, 30.0, 0.02), ("s_curve", 3.0, 20.0, 0.04))
# follower (lateral m, heading offset deg)
POSES = ((0.0, 0.0), (1.2, 6.0), (-1.2, -6.0))
LEADER_SPEED_MPS = 3.0
START_GAP_M = 2.0
FAR_M = 25.0
CLASSES = {Material.CAB_WINDOW: 0, Material.TRACTOR_BODY: 1}


@dataclass(frozen=True)
class Variant:
    name: str
    light: Illumination
    path: str
    amplitude_m: float
    wavelength_m: float
    roughness_m: float
    lateral_m: float
    heading_deg: float
    seed: int


def variants() -> list[Variant]:
    out = []
    for k, (light, (path, amp, wl, rough), (lat, hdg)) in enumerate(product(LIGHTS, PATHS, POSES)):
        out.append(Variant(f"v{k:02d}", light, path, amp, wl, rough, lat, hdg, 100 + k))
    return out


def scenario_of(v: Variant) -> Scenario:
    sc = load_scenario("leader-straight")
    d = sc.model_dump()
    d.update(seed=v.seed, illumination=v.light.value)
    d["field"]["terrain"]["roughness_m"] = v.roughness_m
    d["path"].update(follow_leader=False, speed_mps=0.0, lateral_m=v.lateral_m,
                     heading_offset_deg=v.heading_deg)
    d["leader"].update(path=v.path, s_amplitude_m=v.amplitude_m, s_wavelength_m=v.wavelength_m,
                       start_gap_m=START_GAP_M, speed_mps=LEADER_SPEED_MPS, wait_s=0.0)
    return Scenario.model_validate(d)


def times_for_gaps(n: int, accel: float, rng: np.random.Generator) -> np.ndarray:
    """Frame times (s) at which the leader has driven to n distances spread evenly over
    START_GAP_M..FAR_M (jittered), inverting its accelerate-then-cruise motion."""
    d = np.linspace(0.0, FAR_M - START_GAP_M, n) + rng.uniform(0, (FAR_M - START_GAP_M) / n, n)
    t_acc = LEADER_SPEED_MPS / accel
    d_acc = 0.5 * accel * t_acc**2
    return np.where(d < d_acc, np.sqrt(2 * d / accel), t_acc + (d - d_acc) / LEADER_SPEED_MPS)


def yolo_lines(points: np.ndarray, labels: np.ndarray, width: int, height: int,
               min_px: float = 2.0) -> list[str]:
    """YOLO txt lines of a ``/truth/<camera>/leader`` PointCloud (corner pairs per class)."""
    lines = []
    for i in range(0, len(points) - 1, 2):
        cls = CLASSES.get(Material(int(labels[i])))
        (u0, v0, _), (u1, v1, _) = points[i], points[i + 1]
        if cls is None or min(u1 - u0, v1 - v0) < min_px:
            continue
        lines.append(f"{cls} {(u0 + u1) / 2 / width:.6f} {(v0 + v1) / 2 / height:.6f} "
                     f"{(u1 - u0) / width:.6f} {(v1 - v0) / height:.6f}")
    return lines


def camera(v: Variant) -> tuple[object, dict[str, object]]:
    """The follower's simulated camera (CameraSource) in this variant's world, and the dict
    its truth (``/truth/<camera>/leader`` …) lands in at each ``sample``."""
    from agrihil.commands.sim_cmd import _vehicle_path
    from agrihil.config import load_vehicle
    from agrihil.sim.sensors import CameraSource, build_sources
    from agrihil.sim.vehicle import ScriptedVehicle
    from agrihil.sim.world import World

    sc = scenario_of(v)
    cfg = load_vehicle(_vehicle_path(sc.vehicle))
    cfg = cfg.model_copy(update={"devices": {n: d for n, d in cfg.devices.items()
                                             if str(d.driver) == "depthai"}})
    world = World(sc)
    src = build_sources(cfg, world, ScriptedVehicle(world, cfg, sc), sc)
    cam = next(s for s in src.values() if isinstance(s, CameraSource))
    truth: dict[str, object] = {}
    cam.truth = truth.__setitem__
    return cam, truth


def render(out: Path, size: tuple[int, int], frames_per_variant: int,
           only: Callable[[int], bool] = lambda k: True,
           on_frame: Callable[[], None] = lambda: None) -> Iterator[Path]:
    """Render (or find cached) every variant's frames under ``out``; yields image paths."""
    from agrihil.sim.leader import LeaderMotion

    (out / "images").mkdir(parents=True, exist_ok=True)
    (out / "labels").mkdir(parents=True, exist_ok=True)
    for k, v in enumerate(variants()):
        names = [f"{v.name}_{i:03d}" for i in range(frames_per_variant)]
        if not only(k):
            continue
        if all((out / "labels" / f"{n}.txt").exists() for n in names):
            for n in names:
                on_frame()
                yield out / "images" / f"{n}.png"
            continue
        cam, truth = camera(v)
        rng = np.random.default_rng(v.seed)
        times = np.sort(times_for_gaps(frames_per_variant, LeaderMotion.ACCEL_MPS2, rng))
        for n, t in zip(names, times):
            frame = cam.sample(int(round(t * 1e9)))  # type: ignore[attr-defined]
            box = truth[f"/truth/{cam.name}/leader"]  # type: ignore[attr-defined]
            H, W = frame.rgb.shape[:2]
            lines = yolo_lines(box.points, box.labels, W, H)  # type: ignore[attr-defined]
            img = cv2.resize(frame.rgb, size, interpolation=cv2.INTER_AREA)
            cv2.imwrite(str(out / "images" / f"{n}.png"), img[:, :, ::-1])
            (out / "labels" / f"{n}.txt").write_text("".join(f"{ln}\n" for ln in lines))
            on_frame()
            yield out / "images" / f"{n}.png"


def frame_count(frames_per_variant: int) -> int:
    return len(variants()) * frames_per_variant
