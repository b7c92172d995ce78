"""Submit batch tasks to Ray and collect one result per task, failures included.

- ``address=None``: a local Ray is started for the batch with ``workers`` CPUs (default: the
  machine's) and shut down after it; ``"auto"`` or ``ray://host:port`` (or ``host:port``)
  joins an existing cluster, where ``workers`` caps how many tasks run at once.
- Each task runs with one CPU, ``max_retries=1`` and ``retry_exceptions=True``: a failed run
  is tried once more, and a run that fails twice is reported with its recording and the
  one-line error while the rest go on.
- A rich progress bar counts done, running and failed tasks, with the time left.
"""

from __future__ import annotations

import os
import socket
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

from agrihil.batch.tasks import Task, describe, run_task
from agrihil.errors import UserError


@dataclass
class TaskResult:
    task: Task
    ok: bool
    summary: dict[str, Any] | None
    error: str | None
    task_wall_s: float | None
    attempts: int
    done_wall_s: float  # since the batch started, when the result came in

    def to_dict(self) -> dict[str, Any]:
        return {"task": describe(self.task), "ok": self.ok, "error": self.error,
                "task_wall_s": self.task_wall_s, "attempts": self.attempts,
                "summary": self.summary}


def one_line(exc: BaseException) -> str:
    """The error a person reads: the cause's type and first line, without Ray's wrapping."""
    cause = getattr(exc, "cause", None) or exc
    text = str(cause).strip().splitlines()
    msg = text[0] if text else ""
    name = type(cause).__name__
    return f"{name}: {msg}" if msg else name


def _attempts(task: Task) -> int:
    from pathlib import Path

    from agrihil.batch.tasks import ATTEMPTS_FILE

    f = Path(task.out) / ATTEMPTS_FILE
    try:
        return int(f.read_text())
    except (OSError, ValueError):
        return 0


_LOOPBACK_ENV = "RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER"  # "0": every Ray process on loopback


def _on_loopback(address: str) -> bool:
    host = address.removeprefix("ray://").rsplit(":", 1)[0]
    return host == "localhost" or host.startswith("127.")


def _prepare_env(address: str | None) -> None:
    os.environ.setdefault("RAY_USAGE_STATS_ENABLED", "0")  # never phone home from a vehicle
    if address is None or _on_loopback(address):
        # a batch's own Ray (or a head on this machine's loopback) talks over 127.0.0.1
        # only; without this Ray's agents use the machine's network address even when
        # told --node-ip-address 127.0.0.1
        os.environ[_LOOPBACK_ENV] = "0"


def _check_reachable(address: str, timeout_s: float = 5.0) -> None:
    """A HOST:PORT that nothing answers on is one line now: ray.init would wait for minutes."""
    if address == "auto":
        return  # Ray finds the local head itself and says at once when there is none
    hostport = address.removeprefix("ray://")
    host, _, port = hostport.rpartition(":")
    if not host or not port.isdigit():
        raise UserError(f"--address {address}: expected auto, HOST:PORT or ray://HOST:PORT")
    try:
        socket.create_connection((host, int(port)), timeout=timeout_s).close()
    except OSError as exc:
        raise UserError(f"--address {address}: cannot reach a Ray cluster ({exc.strerror or exc}); "
                        "start one with `ray start --head` or leave --address out for a "
                        "local Ray") from exc


def _init(address: str | None, workers: int | None) -> bool:
    """Start or join Ray; returns True when this call started a local Ray (to shut down)."""
    import ray

    # no runtime_env: a local Ray's workers inherit this process's environment, and every
    # node of a cluster has agrihil installed (the same version) like any Python package
    kw: dict[str, Any] = dict(include_dashboard=False, log_to_driver=False,
                              configure_logging=False)
    if address is None:
        ray.init(num_cpus=workers or os.cpu_count() or 1, _node_ip_address="127.0.0.1", **kw)
        return True
    _check_reachable(address)
    try:
        ray.init(address=address, **kw)
    except (ConnectionError, RuntimeError, ValueError) as exc:
        raise UserError(f"--address {address}: cannot reach a Ray cluster ({one_line(exc)}); "
                        "start one with `ray start --head` or leave --address out for a "
                        "local Ray") from exc
    return False


def run_batch(tasks: Sequence[Task], *, address: str | None = None, workers: int | None = None,
              progress: bool = True,
              on_result: Callable[[TaskResult], None] | None = None
              ) -> tuple[list[TaskResult], int]:
    """Run every task on Ray; returns the results in the order of ``tasks`` and how many ran
    at once at most."""
    if workers is not None and workers < 1:
        raise UserError(f"--workers {workers}: must be at least 1")
    _prepare_env(address)  # before Ray is imported: it reads these at import
    import ray

    started = _init(address, workers)
    try:
        cap = workers or max(1, int(ray.cluster_resources().get("CPU", 1)))
        remote = ray.remote(num_cpus=1, max_retries=1, retry_exceptions=True)(run_task)
        return _collect(tasks, remote, cap, progress, on_result), cap
    finally:
        if started:
            ray.shutdown()


def _collect(tasks: Sequence[Task], remote: Any, cap: int, progress: bool,
             on_result: Callable[[TaskResult], None] | None) -> list[TaskResult]:
    import ray

    t0 = time.perf_counter()
    results: dict[int, TaskResult] = {}
    queue = list(range(len(tasks)))
    pending: dict[Any, int] = {}
    with _Bar(len(tasks), progress) as bar:
        while queue or pending:
            while queue and len(pending) < cap:  # at most `cap` tasks in flight
                i = queue.pop(0)
                pending[remote.remote(tasks[i])] = i
            bar.update(len(results), len(pending), sum(not r.ok for r in results.values()))
            ready, _ = ray.wait(list(pending), num_returns=1, timeout=0.5)
            for ref in ready:
                i = pending.pop(ref)
                results[i] = _result(tasks[i], ref, time.perf_counter() - t0)
                if on_result is not None:
                    on_result(results[i])
        bar.update(len(results), 0, sum(not r.ok for r in results.values()))
    return [results[i] for i in range(len(tasks))]


def _result(task: Task, ref: Any, at_s: float) -> TaskResult:
    import ray

    try:
        r = ray.get(ref)
    except Exception as exc:  # the run's own error, after its retry: report, go on
        return TaskResult(task, False, None, one_line(exc), None, _attempts(task), at_s)
    return TaskResult(task, True, r["summary"], None, r["task_wall_s"], r["attempts"], at_s)


class _Bar:
    """Progress over tasks: done, running, failed, time left (nothing when not wanted)."""

    def __init__(self, total: int, enabled: bool) -> None:
        self.total, self.enabled = total, enabled
        self.bar: Any = None

    def __enter__(self) -> _Bar:
        if self.enabled:
            from rich.progress import (BarColumn, MofNCompleteColumn, Progress, TextColumn,
                                       TimeElapsedColumn, TimeRemainingColumn)

            self.bar = Progress(TextColumn("[bold]batch"), BarColumn(), MofNCompleteColumn(),
                                TextColumn("running {task.fields[running]}, "
                                           "failed {task.fields[failed]}"),
                                TimeElapsedColumn(), TextColumn("ETA"), TimeRemainingColumn())
            self.bar.start()
            self.task = self.bar.add_task("batch", total=self.total, running=0, failed=0)
        return self

    def update(self, done: int, running: int, failed: int) -> None:
        if self.bar is not None:
            self.bar.update(self.task, completed=done, running=running, failed=failed)

    def __exit__(self, *exc: object) -> None:
        if self.bar is not None:
            self.bar.stop()
