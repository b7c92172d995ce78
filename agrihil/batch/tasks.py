"""One batch run as a plain, picklable task: what it runs, where it writes, and the function
that runs it inside a Ray worker (or in-process, which is how tests compare the two).

A task owns its output directory: an attempt first clears what an earlier, failed attempt of
the same task left there, so Ray's retry starts clean. The number of attempts is kept in the
directory (``.attempts``) so the batch can report retries.
"""

from __future__ import annotations

import json
import shutil
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

ATTEMPTS_FILE = ".attempts"


@dataclass(frozen=True)
class SimTask:
    """A simulated scenario at one seed, recorded to ``out``."""

    scenario: str
    seed: int
    out: str
    duration_s: float | None = None
    vehicle: str | None = None
    pipelines: tuple[str, ...] = ()

    @property
    def group(self) -> str:
        return self.scenario

    @property
    def label(self) -> str:
        return f"{self.scenario} seed {self.seed}"


@dataclass(frozen=True)
class ReplayTask:
    """One recording (ours or another team's bag) replayed through the drivers (and a pipeline)."""

    log: str
    out: str
    pipeline: str | None = None
    config: str | None = None
    mapping: dict[str, str] = field(default_factory=dict)

    @property
    def group(self) -> str:
        return self.pipeline or "replay"

    @property
    def label(self) -> str:
        return self.log


@dataclass(frozen=True)
class EvalTask:
    """One recording scored by an `agrihil eval` command (``kind``: rows)."""

    kind: str
    log: str
    out: str
    start_s: float = 0.0

    @property
    def group(self) -> str:
        return f"eval {self.kind}"

    @property
    def label(self) -> str:
        return self.log


Task = SimTask | ReplayTask | EvalTask
EVAL_KINDS = ("rows",)  # the eval commands this build has; leader, camera-rows, monitor to come


def describe(task: Task) -> dict[str, Any]:
    """The task's inputs as JSON-ready values, with its kind."""
    d = asdict(task)
    d["kind"] = {SimTask: "sim", ReplayTask: "replay", EvalTask: "eval"}[type(task)]
    if isinstance(task, SimTask):
        d["pipelines"] = list(task.pipelines)
    return d


def _fresh_out(out: Path) -> int:
    """Clear an earlier attempt's output and return this attempt's number (1, 2, ...)."""
    counter = out / ATTEMPTS_FILE
    attempt = int(counter.read_text()) + 1 if counter.exists() else 1
    if out.exists():
        shutil.rmtree(out)
    out.mkdir(parents=True)
    counter.write_text(str(attempt))
    return attempt


def run_task(task: Task) -> dict[str, Any]:
    """Run one task and return its summary (the run's own summary.json) plus timing.

    Raises whatever the run raises: Ray retries the task once and the runner reports the
    final error against the task's recording."""
    out = Path(task.out)
    attempt = _fresh_out(out)
    t0 = time.perf_counter()
    run = {SimTask: _run_sim, ReplayTask: _run_replay, EvalTask: _run_eval}[type(task)]
    summary = run(task, out)
    return {"summary": summary, "task_wall_s": round(time.perf_counter() - t0, 3),
            "attempts": attempt}


def _run_sim(task: SimTask, out: Path) -> dict[str, Any]:
    from agrihil.commands.sim_cmd import run_recorded

    unknown = set(task.pipelines) - {"fusion"}
    if unknown:
        from agrihil.errors import UserError

        raise UserError(f"--pipelines {','.join(sorted(unknown))}: `agrihil sim` runs fusion "
                        "and then the vehicle's own pipelines; name only fusion here")
    figs = run_recorded(task.scenario, task.vehicle, task.duration_s, out, motion="script",
                        seed=task.seed, render_scale=None, command="sim", rrd=False, view=False,
                        progress=False, fusion="fusion" in task.pipelines)
    return figs.to_dict()


def _run_replay(task: ReplayTask, out: Path) -> dict[str, Any]:
    from agrihil.config import load_vehicle
    from agrihil.logging.replay import replay
    from agrihil.stack import pipeline_factory

    vehicle = load_vehicle(Path(task.config)) if task.config else None
    # replay refuses a directory that already holds replay.mcap; the attempt file is all
    # that _fresh_out left there
    summary = replay(task.log, out, mapping=dict(task.mapping) or None, vehicle=vehicle,
                     pipeline=pipeline_factory(task.pipeline) if task.pipeline else None,
                     progress=False)
    return json.loads(json.dumps(summary, default=str))


def _run_eval(task: EvalTask, out: Path) -> dict[str, Any]:
    from agrihil.commands.eval_cmd import rows_figures

    figs, _ = rows_figures(Path(task.log), start_s=task.start_s)
    figs.write(out / "summary.json")
    return figs.to_dict()
