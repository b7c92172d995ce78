"""`agrihil config check FILE`: validate a vehicle file and show its devices and mounts."""

from __future__ import annotations

from pathlib import Path

import typer
from rich.console import Console
from rich.table import Table

from agrihil.config import load_vehicle

app = typer.Typer(help="Check and show vehicle configuration files.", no_args_is_help=True)


@app.command("check")
def check(
    file: Path = typer.Argument(..., help="Vehicle YAML file, e.g. configs/rice_weeder.yaml"),
) -> None:
    """Validate FILE; print its devices and mounts, or one line per problem (exit code 2)."""
    vehicle = load_vehicle(file)
    console = Console()
    console.print(f"[bold]{vehicle.name}[/bold] ({vehicle.kind.value}) — {vehicle.description}")
    table = Table("device", "driver", "url", "x m", "y m", "z m", "roll°", "pitch°", "yaw°")
    for col in table.columns[:3]:
        col.overflow = "fold"
    for name, dev in vehicle.devices.items():
        m = dev.mount
        table.add_row(name, dev.driver.value, dev.url, *(f"{v:.3f}" for v in (m.x_m, m.y_m, m.z_m)),
                      *(f"{v:.2f}" for v in (m.roll_deg, m.pitch_deg, m.yaw_deg)))
    console.print(table)
    if vehicle.drive:
        roles = {r: getattr(vehicle.drive, r) for r in ("left", "right", "traction", "steering")}
        console.print("drive: " + ", ".join(f"{r}={d}" for r, d in roles.items() if d))
    console.print(f"pipelines: {', '.join(vehicle.pipelines) or '(none)'}; "
                  f"control: {vehicle.control.mode.value}")
    console.print("[green]OK[/green]")
