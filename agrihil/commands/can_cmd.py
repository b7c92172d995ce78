"""`agrihil can ...`: CAN log files. `agrihil can import FILE` reads a candump .log, Vector
.asc/.blf or PEAK .trc log (python-can's readers) into a recording (rosbag2 + MCAP, topic
/<channel>/raw of agrihil_msgs/CanFrame, as the recorder writes CAN traffic) and prints what
it found."""

from __future__ import annotations

from pathlib import Path

import typer

from agrihil.errors import UserError

app = typer.Typer(help="CAN logs: import candump/ASC/BLF/TRC files into recordings.",
                  no_args_is_help=True)


@app.command("import")
def import_(
    file: Path = typer.Argument(..., help="CAN log: .log (candump -l), .asc, .blf or .trc"),
    out: Path = typer.Option(None, "--out", help="recording directory (default: FILE stem + _bag)"),
    channel: str = typer.Option(None, "--channel", help="channel name for logs without one"),
    as_json: bool = typer.Option(False, "--json", help="print the figures as one JSON object"),
) -> None:
    """Import a CAN log into a recording and print frame counts per channel."""
    from agrihil.drivers.canopen_motor.canlog import ImportStats, check_can_log, read_can_log
    from agrihil.figures import Figures
    from agrihil.logging.write_messages import write_messages

    check_can_log(file)  # before the output directory is made
    stats = ImportStats()
    target = out or file.with_name(file.stem + "_bag")
    if target.exists() and any(target.iterdir()):
        raise UserError(f"output {target} exists; choose a new directory with --out")
    frames = read_can_log(file, channel, stats)
    n = write_messages(((f"/{f.channel}/raw", f) for f in frames), target,
                       metadata={"imported_from": str(file)})
    fig = Figures("can import", inputs={"file": str(file), "out": str(target)})
    fig.add("frames_count", n)
    fig.add("bad_records_count", stats.bad)
    fig.add("channels_count", len(stats.channels))
    if stats.first_ns is not None and stats.last_ns is not None:
        fig.add("duration_s", (stats.last_ns - stats.first_ns) / 1e9)
    for ch, k in stats.channels.items():
        fig.add("frames_count", k, method=ch)
    fig.print(as_json)
    if stats.error:
        typer.echo(f"warning: {stats.error}", err=True)
