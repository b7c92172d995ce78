"""`agrihil train …`: train the project's networks on this CPU (progress bar, resumable
checkpoints, a seed), writing a checkpoint and its model card (DESIGN "Learned models")."""

from __future__ import annotations

import typer

app = typer.Typer(help="Train the project's networks on this CPU: progress bar, resumable "
                  "checkpoints, a seed; writes a checkpoint and its model card.",
                  no_args_is_help=True)
# one line per trainer: app.command("NAME")(module.function)
from agrihil.commands import train_plant_seg  # noqa: E402

app.command("plant-seg")(train_plant_seg.plant_seg)
