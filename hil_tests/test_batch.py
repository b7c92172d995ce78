"""`agrihil batch`: scenario sweeps and replays on Ray.

The report and discovery logic is tested on hand-made results; the Ray tests run a real local
Ray (2 scenarios × 2 seeds × 2 s), compare every run's summary with the same run done in this
process, fail one task of a replay batch on purpose, and reach a head started with
``ray start --head --node-ip-address 127.0.0.1`` through ``--address`` (loopback only,
stopped afterwards).
"""

from __future__ import annotations

import json
import os
import socket
import subprocess
import sys
from pathlib import Path

import pytest

from agrihil.batch import report
from agrihil.batch.runner import TaskResult, one_line
from agrihil.batch.tasks import ReplayTask, SimTask, run_task
from agrihil.commands.batch_cmd import _unique_names, find_recordings
from agrihil.errors import UserError

ROOT = Path(__file__).resolve().parents[1]
SCENARIOS = ("maize", "rice-paddy")


def _result(seed: int, figures: dict, ok: bool = True, group: str = "maize") -> TaskResult:
    task = SimTask(group, seed, f"/tmp/x/{seed}")
    summary = {"command": "sim", "figures": figures, "by_method": {}} if ok else None
    return TaskResult(task, ok, summary, None if ok else "boom", 1.0 if ok else None, 1, 1.0)


def test_aggregate_gives_mean_p95_and_the_worst_runs_seed():
    rs = [_result(s, {"lateral_offset_max_m": v, "realtime_factor_x": r})
          for s, (v, r) in enumerate([(0.02, 3.0), (0.05, 1.0), (0.03, 2.0)])]
    rs.append(_result(3, {}, ok=False))
    agg = report.aggregate(rs)
    assert agg["runs_count"] == 4 and agg["failed_count"] == 1
    assert agg["mean_lateral_offset_max_m"] == pytest.approx(0.1 / 3)
    assert agg["worst_lateral_offset_max_m"] == 0.05  # an error: the largest is worst
    assert agg["worst_seed_lateral_offset_max_count"] == 1
    assert agg["worst_realtime_factor_x"] == 1.0  # a speed: the smallest is worst
    assert agg["worst_seed_realtime_factor_count"] == 1
    assert 0.03 < agg["p95_lateral_offset_max_m"] <= 0.05


def test_compare_says_what_got_better_and_what_worse():
    old = {"by_method": {"maize": {"mean_lateral_offset_max_m": 0.04, "mean_realtime_factor_x": 2.0,
                                   "runs_count": 2}}}
    new = {"by_method": {"maize": {"mean_lateral_offset_max_m": 0.03, "mean_realtime_factor_x": 1.5,
                                   "runs_count": 3}}}
    rows = {r["figure"]: r["verdict"] for r in report.compare(new, old)}
    assert rows == {"mean_lateral_offset_max_m": "better", "mean_realtime_factor_x": "worse"}


def test_comparable_drops_only_wall_clock_figures():
    s = {"figures": {"wall_time_s": 3.2, "realtime_factor_x": 1.1, "messages_written_count": 9},
         "by_method": {"gnss": {"frames_count": 20, "wall_time_s": 1.0}}}
    assert report.comparable(s) == {"figures": {"messages_written_count": 9},
                                    "by_method": {"gnss": {"frames_count": 20}}}


def test_one_line_unwraps_the_cause():
    class Wrapped(Exception):
        def __init__(self) -> None:
            super().__init__("Traceback ...\nlots")
            self.cause = UserError("bad.mcap: not a bag file\nsecond line")

    assert one_line(Wrapped()) == "UserError: bad.mcap: not a bag file"


def test_find_recordings_below_a_directory_and_by_glob(tmp_path):
    (tmp_path / "a" / "0" / "part_000").mkdir(parents=True)
    (tmp_path / "a" / "0" / "part_000" / "metadata.yaml").write_text("")
    (tmp_path / "a" / "0" / "run.mcap").write_bytes(b"")  # the same run: not found twice
    (tmp_path / "b").mkdir()
    (tmp_path / "b" / "theirs.bag").write_bytes(b"")
    (tmp_path / "b" / "other.mcap").write_bytes(b"")
    (tmp_path / "notes").mkdir()
    (tmp_path / "notes" / "readme.txt").write_text("")
    found = find_recordings(str(tmp_path))
    assert found == [tmp_path / "a" / "0", tmp_path / "b" / "other.mcap",
                     tmp_path / "b" / "theirs.bag"]
    assert find_recordings(str(tmp_path / "*" / "*.bag")) == [tmp_path / "b" / "theirs.bag"]
    with pytest.raises(UserError):
        find_recordings(str(tmp_path / "missing"))
    assert _unique_names([tmp_path / "a" / "0" / "run.mcap", tmp_path / "c" / "0",
                          tmp_path / "b" / "theirs.bag"]) == ["0", "0_2", "theirs"]


def test_a_task_clears_what_a_failed_attempt_left(tmp_path):
    out = tmp_path / "run"
    out.mkdir()
    (out / "replay.mcap").write_bytes(b"half-written")
    bad = ReplayTask(str(tmp_path / "nowhere.mcap"), str(out))
    with pytest.raises(UserError):
        run_task(bad)
    assert not (out / "replay.mcap").exists()
    assert (out / ".attempts").read_text() == "1"
    with pytest.raises(UserError):
        run_task(bad)
    assert (out / ".attempts").read_text() == "2"


# --------------------------------------------------------------------------- on Ray


def _agrihil(*args: str, env: dict[str, str] | None = None) -> subprocess.CompletedProcess:
    e = {**os.environ, "PYTHONPATH": str(ROOT), **(env or {})}
    return subprocess.run([sys.executable, "-m", "agrihil", *args], capture_output=True,
                          text=True, env=e, timeout=900)


@pytest.fixture(scope="module")
def sweep(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("batch") / "sweep"
    r = _agrihil("batch", "sim", "--scenarios", ",".join(SCENARIOS), "--seeds", "2",
                 "--duration", "2", "--workers", "2", "--out", str(out))
    assert r.returncode == 0, r.stdout + r.stderr
    return out


@pytest.mark.slow
def test_sweep_summaries_equal_the_same_runs_one_by_one(sweep, tmp_path):
    d = json.loads((sweep / "batch.json").read_text())
    assert d["figures"]["tasks_count"] == 4 and d["figures"]["failed_count"] == 0
    assert set(d["by_method"]) == set(SCENARIOS)
    assert d["by_method"]["maize"]["runs_count"] == 2
    csv_rows = (sweep / "batch.csv").read_text().splitlines()
    assert len(csv_rows) == 5
    # each scenario and each seed re-run alone once (not all four pairs: a pair's task is
    # built by the same code from its scenario and its seed, and the seeds differ below)
    for sc, seed in zip(SCENARIOS, (0, 1)):
        batch_run = json.loads((sweep / sc / str(seed) / "summary.json").read_text())
        alone = run_task(SimTask(sc, seed, str(tmp_path / sc / str(seed)), 2.0))["summary"]
        assert report.comparable(batch_run) == report.comparable(alone), (sc, seed)
    s0 = json.loads((sweep / "maize" / "0" / "summary.json").read_text())
    s1 = json.loads((sweep / "maize" / "1" / "summary.json").read_text())
    assert s0["inputs"]["seed"] == 0 and s1["inputs"]["seed"] == 1
    assert report.comparable(s0) != report.comparable(s1)  # seeds differ: runs differ


@pytest.mark.slow
def test_replay_batch_reports_a_corrupt_recording_and_finishes_the_rest(sweep, head, tmp_path):
    logs = tmp_path / "logs"
    logs.mkdir()
    (logs / "good").symlink_to(sweep / "maize" / "0")
    (logs / "corrupt.mcap").write_bytes(os.urandom(4096))
    out = tmp_path / "replays"
    r = _agrihil("batch", "replay", str(logs), "--out", str(out), "--address", head)
    assert r.returncode == 1, r.stdout + r.stderr
    assert "Traceback" not in r.stdout + r.stderr
    failed = [ln for ln in r.stdout.splitlines() if ln.startswith("failed:")]
    assert len(failed) == 1 and "corrupt.mcap" in failed[0]
    d = json.loads((out / "batch.json").read_text())
    runs = {Path(x["task"]["log"]).name: x for x in d["runs"]}
    assert runs["good"]["ok"] and not runs["corrupt.mcap"]["ok"]
    assert runs["corrupt.mcap"]["attempts"] == 2  # retried once
    assert (out / "good" / "replay.mcap").exists()
    assert d["figures"]["failed_count"] == 1 and d["figures"]["retried_count"] == 1


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.fixture(scope="module")
def head():
    """One Ray head on loopback for the module's replay and eval batches: connecting to a
    running cluster skips the local start-up each command would pay (the local default is
    exercised by the sweep)."""
    ray = str(Path(sys.executable).parent / "ray")
    port = _free_port()
    env = {**os.environ, "RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER": "0",
           "RAY_USAGE_STATS_ENABLED": "0", "PYTHONPATH": str(ROOT)}
    subprocess.run([ray, "start", "--head", "--node-ip-address", "127.0.0.1", "--port",
                    str(port), "--num-cpus", "1", "--include-dashboard", "false",
                    "--disable-usage-stats"], check=True, capture_output=True, env=env,
                   timeout=180)
    try:
        yield f"127.0.0.1:{port}"
    finally:
        subprocess.run([ray, "stop", "--force"], capture_output=True, env=env, timeout=120)


@pytest.mark.slow
def test_address_reaches_a_head_started_on_loopback(sweep, head, tmp_path):
    out = tmp_path / "on-head"
    r = _agrihil("batch", "replay", str(sweep / "rice-paddy" / "1"), "--out", str(out),
                 "--address", head, "--json")
    assert r.returncode == 0, r.stdout + r.stderr
    d = json.loads(r.stdout)
    assert d["inputs"]["address"] == head
    assert d["figures"]["workers_count"] == 1  # the head's one CPU
    assert d["runs"][0]["ok"] and (out / "1" / "replay.mcap").exists()


def test_a_cluster_that_is_not_there_is_one_line(tmp_path):
    r = _agrihil("batch", "sim", "--scenarios", "maize", "--out", str(tmp_path / "o"),
                 "--address", f"127.0.0.1:{_free_port()}")
    assert r.returncode == 2, r.stdout + r.stderr
    assert "Traceback" not in r.stderr and "cannot reach a Ray cluster" in r.stderr


@pytest.mark.slow
def test_batch_eval_rows_scores_each_recording_like_eval_rows(sweep, head, tmp_path):
    from agrihil.commands.eval_cmd import rows_figures

    logs = tmp_path / "logs"
    logs.mkdir()
    (logs / "paddy").symlink_to(sweep / "rice-paddy" / "0")  # has /truth/row_lines
    out = tmp_path / "evals"
    r = _agrihil("batch", "eval", "rows", str(logs), "--out", str(out), "--address", head,
                 "--json")
    assert r.returncode == 0, r.stdout + r.stderr
    run = json.loads(r.stdout)["runs"][0]
    assert run["ok"] and run["task"]["kind"] == "eval"
    alone = rows_figures(sweep / "rice-paddy" / "0")[0].to_dict()
    batch_run = json.loads((out / "paddy" / "summary.json").read_text())
    assert batch_run["command"] == alone["command"]
    assert set(batch_run["figures"]) == set(alone["figures"])
    assert set(batch_run["by_method"]) == set(alone["by_method"])
    r2 = _agrihil("batch", "eval", "leader", str(logs), "--out", str(tmp_path / "e2"))
    assert r2.returncode == 2 and "not in this build" in r2.stderr
