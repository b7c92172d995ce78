"""`agrihil config check FILE`: validate a vehicle file and show its devices and mounts.

Beyond the file's own schema it checks what this build makes of it, so that a file called OK
is one `record` can start: each driver's options and URL (`agrihil.drivers.checks`), devices
sharing a wire, and the pipelines and control mode against the pipeline registry. A pipeline
the project plans but this build lacks is a warning ("not available in this build"); any
other unknown name is an error."""

from __future__ import annotations

from pathlib import Path

import typer
from rich.table import Table

from agrihil.config import (ConfigError, ConfigProblem, Vehicle, load_vehicle, locate,
                            read_config_text, redact_secrets)
from agrihil.figures import console as _console

app = typer.Typer(help="Check and show vehicle configuration files.", no_args_is_help=True)


@app.command("check")
def check(
    file: Path = typer.Argument(..., help="Vehicle YAML file, e.g. configs/rice_weeder.yaml"),
) -> None:
    """Validate FILE; print its devices and mounts, or one line per problem (exit code 2)."""
    vehicle = load_vehicle(file)
    warnings = check_build(file, vehicle)
    console = _console()
    console.print(f"[bold]{vehicle.name}[/bold] ({vehicle.kind.value}) — {vehicle.description}")
    table = Table("device", "driver", "url", "x m", "y m", "z m", "roll°", "pitch°", "yaw°")
    for col in table.columns[:3]:
        col.overflow = "fold"
    for name, dev in vehicle.devices.items():
        m = dev.mount
        table.add_row(name, dev.driver.value, redact_secrets(dev.url), *(f"{v:.3f}" for v in (m.x_m, m.y_m, m.z_m)),
                      *(f"{v:.2f}" for v in (m.roll_deg, m.pitch_deg, m.yaw_deg)))
    console.print(table)
    if vehicle.drive:
        roles = {r: getattr(vehicle.drive, r) for r in ("left", "right", "traction", "steering")}
        console.print("drive: " + ", ".join(f"{r}={d}" for r, d in roles.items() if d))
    console.print(f"pipelines: {', '.join(vehicle.pipelines) or '(none)'}; "
                  f"control: {vehicle.control.mode.value}")
    for w in [*warnings, *_calibration_warnings(file, vehicle)]:
        console.print(f"[yellow]warning:[/yellow] {w}", markup=True, highlight=False)
    console.print("[green]OK[/green]")


def _calibration_warnings(file: Path, vehicle: Vehicle) -> list[str]:
    from agrihil.calibration_file import resolve, staleness
    from agrihil.config import load_calibration

    if vehicle.calibration is None:
        return []
    path = resolve(file, vehicle.calibration)
    return [f"{path}: {w}" for w in staleness(vehicle, load_calibration(path))]


def check_build(file: Path, vehicle: Vehicle) -> list[ConfigProblem]:
    """What this build makes of ``vehicle`` (loaded from ``file``): ConfigError with every
    error, or the warnings (with their lines) to show. `record` runs it too."""
    from agrihil.drivers.checks import check_vehicle

    text = read_config_text(file)
    errors, warnings = _pipeline_problems(vehicle)
    errors = locate(check_vehicle(vehicle) + errors, text)
    if errors:
        raise ConfigError(str(file), errors)
    return locate(warnings, text)


def _pipeline_problems(vehicle: Vehicle) -> tuple[list[ConfigProblem], list[ConfigProblem]]:
    """(errors, warnings) for the pipelines and the control mode, from the pipeline registry."""
    import difflib

    from agrihil.stack import PIPELINES, PLANNED

    errors, warnings = [], []
    known = [*PIPELINES, *PLANNED]
    available = ", ".join(PIPELINES)
    for i, name in enumerate(vehicle.pipelines):
        if name in PIPELINES:
            continue
        where = f"pipelines.{i}"
        if name in PLANNED:
            warnings.append(ConfigProblem(path=where, line=None, value=name, expected=(
                f"not available in this build (available: {available}); runs without it")))
            continue
        close = difflib.get_close_matches(name, known, n=1)
        hint = f"did you mean {close[0]!r}? " if close else ""
        errors.append(ConfigProblem(path=where, line=None, value=name, expected=(
            f"{hint}no such pipeline; known: {', '.join(known)}")))
    need = _pipeline_for_control(vehicle)
    if need and need not in vehicle.pipelines:
        errors.append(ConfigProblem(path="control.mode", line=None, value=vehicle.control.mode.value,
                                    expected=f"needs pipeline {need!r} in pipelines"))
    elif need and need not in PIPELINES:
        warnings.append(ConfigProblem(path="control.mode", line=None,
                                      value=vehicle.control.mode.value, expected=(
            f"not available in this build (it needs pipeline {need!r})")))
    return errors, warnings


def _pipeline_for_control(vehicle: Vehicle) -> str | None:
    mode = vehicle.control.mode.value
    if mode == "row_following" and vehicle.control.row_source != "fused":
        return f"rows_{vehicle.control.row_source}"
    if mode == "leader_following":
        return "leader"
    return None
