"""`agrihil batch sim|replay|eval`: many simulated runs or many recordings, one Ray task each.

Local Ray by default (CPUs from the machine, ``--workers N`` to cap), an existing cluster with
``--address auto`` or ``--address ray://host:port``. Writes every run under ``OUT/`` plus
``OUT/batch.json`` and ``OUT/batch.csv``; ``--compare OTHER/batch.json`` prints what got
better or worse. A failed run is named with its one-line error; the rest go on; the exit
code is 1 when any run failed.
"""

from __future__ import annotations

import glob
import json
import sys
import time
from pathlib import Path
from typing import Any

import typer

from agrihil.errors import UserError

app = typer.Typer(help="Scenario sweeps and re-runs of many recordings on Ray (local or a "
                       "cluster).", no_args_is_help=True)

ADDRESS = typer.Option(None, "--address", help="An existing Ray cluster: auto, or "
                       "ray://HOST:PORT (default: a local Ray started for this batch)")
WORKERS = typer.Option(None, "--workers", help="At most this many runs at once (default: "
                       "every CPU Ray has)")
COMPARE = typer.Option(None, "--compare", help="An earlier batch (its batch.json or its "
                       "directory): print what got better or worse per figure")
JSON = typer.Option(False, "--json", help="Print batch.json instead of the tables.")


def _split(csv_list: str | None) -> list[str]:
    return [s.strip() for s in (csv_list or "").split(",") if s.strip()]


@app.command("sim")
def sim(
    scenarios: str = typer.Option(..., "--scenarios", help="Comma-separated scenario names "
                                  "(agrihil sim --list) or scenario YAML files"),
    seeds: int = typer.Option(1, "--seeds", help="Seeds 0 … N-1 for every scenario"),
    out: Path = typer.Option(..., "--out", help="Batch directory: OUT/<scenario>/<seed>/, "
                             "batch.json, batch.csv"),
    duration: float | None = typer.Option(None, "--duration", help="Seconds of field time per "
                                          "run (default: each scenario's)"),
    vehicle: str | None = typer.Option(None, "--vehicle", help="Vehicle YAML for every run "
                                       "(default: each scenario's own)"),
    pipelines: str | None = typer.Option(None, "--pipelines", help="fusion: run fusion and the "
                                         "vehicle's configured pipelines (rows_lidar, ...) in "
                                         "every simulation, as `agrihil sim --fusion`"),
    address: str | None = ADDRESS, workers: int | None = WORKERS,
    compare_to: Path | None = COMPARE, as_json: bool = JSON,
) -> None:
    """Every scenario × seed as one Ray task, each recorded with its own summary.json."""
    from agrihil.batch.tasks import SimTask
    from agrihil.sim.scenario import load_scenario

    names = _split(scenarios)
    if not names:
        raise UserError("--scenarios: name at least one scenario (agrihil sim --list)")
    if seeds < 1:
        raise UserError(f"--seeds {seeds}: must be at least 1")
    if duration is not None and duration <= 0:
        raise UserError(f"--duration {duration}: must be > 0")
    for n in names:
        load_scenario(n)  # a typo fails here, before any worker starts
    label = {n: Path(n).stem if n.endswith((".yaml", ".yml")) else n for n in names}
    tasks = [SimTask(n, s, str(out / label[n] / str(s)), duration, vehicle,
                     tuple(_split(pipelines)))
             for n in names for s in range(seeds)]
    _run("batch sim", {"scenarios": names, "seeds": seeds, "duration_s": duration,
                       "vehicle": vehicle, "pipelines": _split(pipelines)},
         tasks, out, address, workers, compare_to, as_json)


@app.command("replay")
def replay(
    logs: str = typer.Argument(..., help="A directory of recordings (searched below), a glob "
                               "('runs/*/run.mcap', quote it) or one recording"),
    out: Path = typer.Option(..., "--out", help="Batch directory: OUT/<recording>/, "
                             "batch.json, batch.csv"),
    pipeline: str | None = typer.Option(None, "--pipeline", help="Run this pipeline on every "
                                        "replay (agrihil replay --help)"),
    config: Path | None = typer.Option(None, "--config", help="Vehicle YAML for every "
                                       "recording (default: each one's own)"),
    address: str | None = ADDRESS, workers: int | None = WORKERS,
    compare_to: Path | None = COMPARE, as_json: bool = JSON,
) -> None:
    """Every recording (ours or another team's bags) replayed through the drivers, one task each."""
    from agrihil.batch.tasks import ReplayTask

    if pipeline is not None:
        from agrihil.stack import check_names

        check_names([pipeline])  # a typo fails here, before any worker starts
    found = find_recordings(logs)
    if not found:
        raise UserError(f"{logs}: no recordings found (directories with part_NNN/ or "
                        "metadata.yaml, .mcap, .db3 or .bag files)")
    names = _unique_names(found)
    tasks = [ReplayTask(str(p), str(out / n), pipeline, str(config) if config else None)
             for p, n in zip(found, names)]
    _run("batch replay", {"logs": logs, "recordings": [str(p) for p in found],
                          "pipeline": pipeline, "config": str(config) if config else None},
         tasks, out, address, workers, compare_to, as_json)


@app.command("eval")
def eval_(
    kind: str = typer.Argument(..., help="Which eval: rows (agrihil eval rows)"),
    logs: str = typer.Argument(..., help="A directory of recordings (searched below), a glob "
                               "or one recording"),
    out: Path = typer.Option(..., "--out", help="Batch directory: OUT/<recording>/summary.json, "
                             "batch.json, batch.csv"),
    start_s: float = typer.Option(0.0, "--start", help="Score only from this many seconds "
                                  "into each recording"),
    address: str | None = ADDRESS, workers: int | None = WORKERS,
    compare_to: Path | None = COMPARE, as_json: bool = JSON,
) -> None:
    """An `agrihil eval` command over many recordings, one task each."""
    from agrihil.batch.tasks import EVAL_KINDS, EvalTask

    if kind not in EVAL_KINDS:
        raise UserError(f"batch eval {kind}: not in this build (available: "
                        f"{', '.join(EVAL_KINDS)})")
    found = find_recordings(logs)
    if not found:
        raise UserError(f"{logs}: no recordings found")
    tasks = [EvalTask(kind, str(p), str(out / n), start_s)
             for p, n in zip(found, _unique_names(found))]
    _run(f"batch eval {kind}", {"logs": logs, "recordings": [str(p) for p in found],
                                "start_s": start_s}, tasks, out, address, workers, compare_to,
         as_json)


def _run(command: str, inputs: dict[str, Any], tasks: list[Any], out: Path,
         address: str | None, workers: int | None, compare_to: Path | None,
         as_json: bool) -> None:
    from agrihil.batch import report
    from agrihil.batch.runner import run_batch

    old = _load_batch(compare_to) if compare_to is not None else None
    inputs = {**inputs, "address": address or "local", "workers": workers}
    t0 = time.perf_counter()
    results, cap = run_batch(tasks, address=address, workers=workers, progress=not as_json)
    wall = time.perf_counter() - t0
    figs = report.batch_figures(command, inputs, results, wall, cap)
    d = report.write(out, figs, results)
    if as_json:
        print(json.dumps(d, default=str))
    else:
        _print_tables(d)
        for r in results:
            if not r.ok:
                print(f"failed: {r.task.label}: {r.error}")
        if old is not None:
            _print_compare(report.compare(d, old), compare_to)
        print(f"wrote {out / 'batch.json'} and {out / 'batch.csv'}")
    if any(not r.ok for r in results):
        sys.exit(1)  # SystemExit: typer.Exit's code is lost under standalone_mode=False


def _print_tables(d: dict[str, Any]) -> None:
    """The batch's own figures, then per group one row per figure: mean, p95, worst (seed)."""
    from rich.console import Console
    from rich.table import Table

    from agrihil.batch.report import WALL_CLOCK_FIGURES
    from agrihil.figures import Figures

    con = Console(width=None if sys.stdout.isatty() else 200)
    Figures(d["command"], figures=d["figures"]).print()
    for group, f in d["by_method"].items():
        t = Table("figure", "mean", "p95", "worst", "worst seed",
                  title=f"{group}: {f['runs_count']} runs, {f['failed_count']} failed")
        for name in sorted(k.removeprefix("mean_") for k in f if k.startswith("mean_")):
            if name in WALL_CLOCK_FIGURES:
                continue
            seed = f.get(f"worst_seed_{name.rsplit('_', 1)[0]}_count", "")
            t.add_row(name, *(f"{f[p + name]:.4g}" for p in ("mean_", "p95_", "worst_")),
                      str(seed))
        con.print(t)


def _load_batch(path: Path) -> dict[str, Any]:
    f = path / "batch.json" if path.is_dir() else path
    try:
        return json.loads(f.read_text())
    except (OSError, ValueError) as exc:
        raise UserError(f"--compare {path}: not a batch.json ({exc})") from exc


def _print_compare(rows: list[dict[str, Any]], other: Path | None) -> None:
    from rich.console import Console
    from rich.table import Table

    if not rows:
        print(f"compared with {other}: no figure changed")
        return
    t = Table("group", "figure", "before", "after", "verdict", title=f"against {other}")
    for r in rows:
        t.add_row(r["group"], r["figure"], f"{r['before']:.4g}", f"{r['after']:.4g}",
                  r["verdict"])
    Console(width=None if sys.stdout.isatty() else 200).print(t)


def find_recordings(arg: str) -> list[Path]:
    """The recordings ``arg`` names: a glob's matches, one recording, or every recording found
    below a directory (a directory that is a recording is not searched further)."""
    if any(c in arg for c in "*?["):
        return [Path(p) for p in sorted(glob.glob(arg))]
    p = Path(arg)
    if not p.exists():
        raise UserError(f"{arg}: no such file or directory")
    return [p] if p.is_file() or _is_recording(p) else _below(p)


def _is_recording(d: Path) -> bool:
    from agrihil.logging.bagio import part_dirs

    # loose .mcap/.bag files beside each other are recordings of their own, not one
    return (d / "metadata.yaml").exists() or bool(part_dirs(d))


def _below(d: Path) -> list[Path]:
    found: list[Path] = []
    for c in sorted(d.iterdir()):
        if c.is_dir():
            found += [c] if _is_recording(c) else _below(c)
        elif c.suffix in (".mcap", ".bag"):
            found.append(c)
    return found


def _unique_names(paths: list[Path]) -> list[str]:
    names: list[str] = []
    for p in paths:
        base = p.stem if p.is_file() and p.stem not in ("run", "replay") else (
            p.parent.name if p.is_file() else p.name)
        n, i = base, 1
        while n in names:
            i += 1
            n = f"{base}_{i}"
        names.append(n)
    return names
