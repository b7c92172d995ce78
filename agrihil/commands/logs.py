"""`agrihil info`, `agrihil export` and `agrihil view`: look into a recording.

Heavy imports (rosbags, mcap, rerun) happen inside the commands so `agrihil --help` stays fast.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import typer

from agrihil.errors import UserError

LOG_HELP = ("A recording directory (part_000/ ...), a rosbag2 directory, a .mcap/.db3 file or a "
            "ROS 1 .bag")


def info(
    log: Path = typer.Argument(..., help=LOG_HELP),
    as_json: bool = typer.Option(False, "--json", help="Print one JSON object instead of tables."),
    repair: bool = typer.Option(False, "--repair",
                                help="Rewrite parts a crash left without index, keeping every "
                                     "complete chunk; the damaged file is kept as .mcap.damaged."),
) -> None:
    """Inspect a log: topics, rates, gaps, devices, errors, drops and an integrity verdict.

    Topics, types, counts, rates, time range, gaps (> 3 periods, the silence before the end
    included), a verdict per device of the recording's config (frames, first/last message,
    longest gap, decode and link errors), drops and an integrity verdict. Exit code 0 when the
    log is whole and every configured device delivered, 1 when it is readable but incomplete
    or devices were silent, 2 when it is unreadable."""
    from agrihil.logging import integrity

    repaired = integrity.repair(log) if repair else []
    report = integrity.inspect(log)
    report["repaired"] = repaired
    if as_json:
        print(json.dumps(report, indent=2, default=str))
    else:
        _print_report(report)
    if report["status"] != "ok":
        raise SystemExit(2 if report["status"] == "unreadable" else 1)


def _print_report(report: dict) -> None:
    from rich.table import Table

    from agrihil.figures import console

    con = console()
    for r in report["repaired"]:
        con.print(f"[yellow]repaired[/yellow] {r['part']}: kept {r['recovered_messages_count']} "
                  f"messages in {r['recovered_chunks_count']} chunks ({r['stopped_at']})")
    con.print(f"[bold]{report['log']}[/bold]: {report['message_count']} messages, "
              f"{report['duration_s']:.1f} s, {len(report['parts'])} part(s)")
    t = Table("topic", "type", "count", "rate Hz", "gaps > 3 periods")
    for tp in report["topics"]:
        gaps = ", ".join(f"{g['length_s']:.2f} s at {g['at_s']:.1f} s"
                         + (" to the end" if g.get("to_end") else "") for g in tp["gaps"][:3])
        if len(tp["gaps"]) > 3:
            gaps += f" (+{len(tp['gaps']) - 3})"
        rate = f"{tp['rate_hz']:.2f}" if tp["rate_hz"] else "—"
        t.add_row(tp["topic"], tp["type"].replace("/msg/", "/"), str(tp["count"]), rate, gaps)
    con.print(t)
    if report["devices"]:
        con.print(device_table(report["devices"]))
    for dev, vals in report["decode_errors"].items():
        con.print(f"decode errors {dev}: " + ", ".join(f"{k}={v}" for k, v in vals.items()))
    for dev, vals in report["link_errors"].items():
        con.print(f"link errors {dev}: " + ", ".join(f"{k}={v}" for k, v in vals.items()))
    for p in report["parts"]:
        if p.get("dropped"):
            con.print(f"[red]{p['part']}: recorder dropped[/red] " +
                      ", ".join(f"{k}: {v}" for k, v in p["dropped"].items()))
    color = "green" if report["verdict"] == "ok" else "red"
    con.print(f"integrity: [{color}]{report['verdict']}[/{color}]")


def device_table(devices: list[dict]) -> Any:
    """One row per configured device (a rich Table): what it delivered and its verdict."""
    from rich.table import Table

    def s(v: float | None) -> str:
        return "—" if v is None else f"{v:.1f}"

    t = Table("device", "driver", "frames", "first s", "last s", "longest gap s",
              "decode errors", "link errors", "verdict")
    for d in devices:
        ok = d["verdict"] == "ok"
        t.add_row(d["device"], d["driver"], str(d["frames_count"]), s(d["first_s"]),
                  s(d["last_s"]), f"{d['longest_gap_s']:.2f}", str(d["decode_errors_count"]),
                  str(d["link_errors_count"]),
                  d["verdict"] if ok else f"[red]{d['verdict']}[/red]")
    return t


def export(
    log: Path = typer.Argument(..., help=LOG_HELP),
    topic: str = typer.Option(..., "--topic", help="Topic to export, e.g. /gnss/fix"),
    csv: Path = typer.Option(..., "--csv", help="CSV file to write"),
) -> None:
    """Export one topic of a log as a CSV file for a spreadsheet.

    One row per message, a column per field (nested fields dotted,
    short arrays spread over columns, long arrays in one space-separated cell)."""
    from agrihil.logging import bagio, export as ex

    types = bagio.topic_types(log)
    if topic not in types:
        raise UserError(f"{log}: no topic {topic!r}; it has {', '.join(sorted(types))}")
    n = ex.export_csv(log, topic, csv)
    print(f"wrote {n} rows of {topic} ({types[topic]}) to {csv}")


def view(
    log: Path = typer.Argument(..., help=LOG_HELP),
    save: Path | None = typer.Option(None, "--save", help="Write a .rrd file instead of opening "
                                                          "a viewer (works without a display)."),
    topic: list[str] | None = typer.Option(None, "--topic", help="Only these topics (repeatable)."),
    bind: str = typer.Option("127.0.0.1", "--bind", help="Address the viewer listens on "
                             "(0.0.0.0: reachable from the network)."),
) -> None:
    """Show a log in rerun (or save it as an .rrd file).

    Pose and path, scans and clouds in the world frame, camera images
    with rows and leader drawn on them, and time series (lateral offset, heading error, gap to
    leader, steering command, wheel speeds)."""
    from agrihil.logging.view import view_log

    if save is not None and save.suffix != ".rrd":
        raise UserError(f"--save {save}: the file name must end in .rrd")
    counts = view_log(log, save=save, spawn=save is None, topics=topic or None, bind=bind)
    print(f"logged {sum(counts.values())} items to {len(counts)} entities"
          + (f"; saved {save}" if save else ""))
