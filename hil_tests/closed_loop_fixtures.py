"""Closed-loop runs for the scenario tests: simulator + emulators at the wire + the whole stack
(fusion, the configured row pipeline, the row follower, the safety supervisor, ``Drive``
through CANopen), lockstep, armed at start, scored against the simulator's truth."""

from __future__ import annotations

from pathlib import Path
from typing import Any, Callable

import yaml

from agrihil.commands.sim_cmd import run_recorded
from agrihil.config import Vehicle, load_vehicle
from agrihil.sim.scenario import load_scenario

ROOT = Path(__file__).resolve().parents[1]


def paddy_weeder(**control: Any) -> Vehicle:
    """The rice weeder on LiDAR rows alone (no camera: it costs render time and guides
    nothing here), with its wheels in the lanes: a track of two row spacings (0.6 m). The
    shipped config's 0.9 m is three spacings, which puts both wheels on rows whenever the
    weeder drives on a lane centre, as seed 001's weeder does."""
    v = load_vehicle(ROOT / "configs" / "rice_weeder.yaml")
    devices = {n: d for n, d in v.devices.items() if n != "camera"}
    v = v.model_copy(update={"devices": devices, "pipelines": ["rows_lidar"],
                             "dimensions": v.dimensions.model_copy(update={"track_m": 0.6})})
    if control:
        v = v.model_copy(update={"control": v.control.model_copy(update=control)})
    return v


def paddy_camera_weeder(method: str) -> Vehicle:
    """The shipped rice weeder steering on camera rows alone (``method``: the front end), no
    LiDAR. It straddles a row, so its shipped track of three spacings (0.9 m) puts both
    wheels in lanes."""
    v = load_vehicle(ROOT / "configs" / "rice_weeder.yaml")
    devices = {n: d for n, d in v.devices.items() if n != "front_lidar"}
    return v.model_copy(update={
        "devices": devices, "pipelines": ["rows_camera"],
        "rows_camera": v.rows_camera.model_copy(update={"method": method}),
        "control": v.control.model_copy(update={"row_source": "camera"})})


def paddy(tmp: Path, on_row: bool = False, **gnss: Any) -> str:
    """The rice paddy with the GNSS receiver at RTK fixed from the start (a receiver that
    converged on the headland). With the default schedule (single, float, fixed at 5 s) the
    fixed fix re-anchors the pose mid-row, the LiDAR row detector starts its row window
    again, and ten failed frames later the supervisor stops the weeder, as it should.
    ``on_row``: the vehicle starts over a row (half a spacing left of the lane centre), as a
    follower of the nearest row must: from a lane centre two rows are equally near."""
    g = {"schedule": [{"from_s": 0.0, "quality": "rtk_fixed"}], **gnss}
    path = {"path": {"lateral_m": 0.15}} if on_row else {}
    return scenario_file(tmp, "rice-paddy", sensors={"gnss": g}, **path)


def with_drive(v: Vehicle, **drive: Any) -> Vehicle:
    return v.model_copy(update={"drive": v.drive.model_copy(update=drive)})


def scenario_file(tmp: Path, name: str, **update: Any) -> str:
    """A built-in scenario with top-level fields replaced (nested: dicts merged), as YAML."""
    data = load_scenario(name).model_dump(mode="json")
    for k, v in update.items():
        if isinstance(v, dict) and isinstance(data.get(k), dict):
            _merge(data[k], v)
        else:
            data[k] = v
    path = tmp / f"{name}.yaml"
    path.write_text(yaml.safe_dump(data))
    return str(path)


def _merge(into: dict, new: dict) -> None:
    for k, v in new.items():
        if isinstance(v, dict) and isinstance(into.get(k), dict):
            _merge(into[k], v)
        else:
            into[k] = v


def corrupted(v: Vehicle, links: tuple[str, ...], rate: float) -> Vehicle:
    """``v`` with a bit error rate per byte on the named devices' links (their ``faults``)."""
    devices = {n: d.model_copy(update={"options": {**d.options, "faults": {"corrupt_rate": rate}}})
               if n in links else d for n, d in v.devices.items()}
    return v.model_copy(update={"devices": devices})


def closed_loop(out: Path, scenario: str, vehicle: Vehicle, duration_s: float,
                setup: Callable[[Any], None] | None = None,
                render_scale: float | None = None) -> dict[str, Any]:
    """One lockstep run; its summary's ``figures`` (KPIs, safety events, devices)."""
    figs = run_recorded(scenario, None, duration_s, out, motion="motors", seed=None,
                        render_scale=render_scale, command="closed_loop", rrd=False, view=False,
                        progress=False, control=True, vehicle_cfg=vehicle, setup=setup,
                        camera_fps=5.0)
    return figs.figures


def at(sim: Any, t_s: float, fn: Callable[[], None]) -> None:
    """Call ``fn`` at field time ``t_s`` of the simulation's runtime."""
    sim.rt.scheduler.call_at(int(t_s * 1e9), fn, owner="test")


def event(figures: dict[str, Any], state: str) -> dict[str, Any] | None:
    return next((e for e in figures["safety_events"] if e["state"] == state), None)
