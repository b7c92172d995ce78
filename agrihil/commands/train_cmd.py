"""`agrihil train …`: train the project's networks on this CPU (progress bar, resumable
checkpoints, a seed), writing a checkpoint and its model card (DESIGN "Learned models")."""

from __future__ import annotations

import typer

from agrihil.commands import train_leader, train_plant_seg, train_rowseg

app = typer.Typer(help="Train the project's networks on this CPU: progress bar, resumable "
                  "checkpoints, a seed; writes a checkpoint and its model card.",
                  no_args_is_help=True)
# one line per trainer: app.command("NAME")(module.function)
app.command("leader-detector")(train_leader.leader_detector)
app.command("plant-seg")(train_plant_seg.plant_seg)
app.command("row-seg")(train_rowseg.row_seg)
