"""`agrihil replay LOG --out DIR`: play a recording or anyone's bag through the emulators into
the unmodified drivers, and record what the stack makes of it."""

from __future__ import annotations

import sys
from pathlib import Path

import typer

from agrihil.errors import UserError


def replay(
    log: Path = typer.Argument(..., help="A recording of ours, a rosbag2 directory (MCAP or "
                                         "sqlite3), a .mcap file or a ROS 1 .bag"),
    out: Path = typer.Option(..., "--out", help="Output directory: replay.mcap + summary.json"),
    map_: list[str] | None = typer.Option(None, "--map", help="TOPIC=DEVICE, when a topic's "
                                          "device is not clear from its type (repeatable)"),
    config: Path | None = typer.Option(None, "--config", help="Vehicle YAML whose devices the "
                                       "bag feeds (default: the one stored in the recording, "
                                       "or one made up from the bag's topics)"),
    pipeline: str | None = typer.Option(None, "--pipeline", help="Run this pipeline on the "
                                        "replayed data: fusion (clock sync, pose, clouds), "
                                        "rows_lidar, rows_gridmap"),
    speed: float | None = typer.Option(None, "--speed", help="Hold the replay to X times real "
                                       "time (default: as fast as possible, --max)"),
    max_: bool = typer.Option(False, "--max", help="As fast as possible (the default)."),
    reencode: bool = typer.Option(False, "--reencode", help="Feed the emulators from the "
                                  "decoded topics even where raw traffic was recorded."),
    no_progress: bool = typer.Option(False, "--no-progress", help="No progress bar."),
    as_json: bool = typer.Option(False, "--json", help="Print the summary as JSON."),
) -> None:
    """Replay a recording (or anyone's ROS 1/ROS 2 bag) through the emulators into the drivers.

    Raw wire traffic goes back through the wire byte for byte; a bag without raw traffic
    (LaserScan, Imu, NavSatFix, images) is re-encoded into each device's protocol (SCIP, Xbus,
    NMEA, recorded camera) so the real drivers decode it. Lockstep and deterministic; writes
    OUT/replay.mcap and OUT/summary.json."""
    from agrihil.config import load_vehicle
    from agrihil.figures import Figures
    from agrihil.logging import bag_import
    from agrihil.logging.replay import replay as run

    if speed is not None and max_:
        raise UserError("--speed and --max exclude each other")
    if speed is not None and speed <= 0:
        raise UserError(f"--speed {speed}: must be > 0")
    from agrihil.stack import pipeline_factory

    vehicle = load_vehicle(config) if config else None
    s = run(log, out, mapping=bag_import.parse_map(map_), vehicle=vehicle, speed=speed,
            pipeline=pipeline_factory(pipeline) if pipeline else None, progress=not no_progress and not as_json, reencode=reencode)
    if as_json:
        import json

        print(json.dumps(s, default=str))
    else:
        Figures(s["command"], s["inputs"], s["figures"], s["by_method"]).print()
        for name, why in s["devices_not_replayed"].items():
            print(f"not replayed: {name}: {why}")
        if s["unmapped_topics"]:
            print("not mapped to a device: " + ", ".join(s["unmapped_topics"]))
        print(f"wrote {out / 'replay.mcap'} and {out / 'summary.json'}")
    if s["input_damaged"]:  # what was readable is replayed; the log itself is not whole
        print(f"log ends early: {s['input_damaged']}", file=sys.stderr)
        raise SystemExit(1)  # cli.main loses a typer.Exit's code (standalone_mode=False)
