"""A recording meets the field: silent devices, outages, link errors, a full disk, a truncated
file — `info`, `record` and `replay` say so (verdicts, exit codes, one line), never a
traceback, and what could be written is a valid bag."""

from __future__ import annotations

import errno
import json
import shutil
import subprocess
from dataclasses import replace
from pathlib import Path

import pytest
from logging_fixtures import Traffic, fix, imu
from test_logging_commands import cli

from agrihil.config import load_vehicle
from agrihil.logging import bagio, integrity, recorder
from agrihil.logging.recorder import BagWriter, Recorder, WriterOptions
from agrihil.messages import DiagnosticLevel, RawChunk
from agrihil.runtime import Component, Runtime

RIG = """
name: rig
kind: differential
dimensions: {length_m: 1.0, width_m: 1.0, track_m: 0.8, wheel_radius_m: 0.2}
devices:
  front_lidar: {driver: hokuyo, url: "serial:///dev/ttyACM0?baudrate=115200"}
  ahrs: {driver: xsens, url: "serial:///dev/ttyUSB0?baudrate=115200"}
  gnss: {driver: gnss, url: "serial:///dev/ttyUSB1?baudrate=115200"}
"""


@pytest.fixture
def rig(tmp_path):
    cfg = tmp_path / "rig.yaml"
    cfg.write_text(RIG)
    return load_vehicle(cfg)


def record(out: Path, vehicle, seconds: float = 3.0, accept=None, extra=()):
    rt = Runtime("lockstep", seed=1)
    rec = Recorder(out, vehicle=vehicle, accept=accept)
    traffic = Traffic()
    for c in (rec, traffic, *extra):
        rt.add(c)
    rt.run_for(seconds)
    rt.stop()
    return rec, traffic


# ----------------------------------------------------------------- devices that deliver nothing


def info(*args: str):
    """`agrihil info` in this process (the exit code as cli.main gives it)."""
    from typer.testing import CliRunner

    from agrihil.cli import app

    return CliRunner().invoke(app, ["info", *args])


def test_info_gives_every_configured_device_a_verdict_and_exit_code(tmp_path, rig):
    record(tmp_path / "all", rig)
    r = info(str(tmp_path / "all"))
    assert r.exit_code == 0, r.output
    assert "integrity: ok" in r.output
    # the GNSS port opened and never sent a byte: nothing of it reached the bus
    _, traffic = record(tmp_path / "silent", rig,
                        accept=lambda topic, msg: not topic.startswith("/gnss/"))
    r = cli("info", str(tmp_path / "silent"), "--json")
    assert r.returncode == 1
    rep = json.loads(r.stdout)
    dev = {d["device"]: d for d in rep["devices"]}
    assert set(dev) == {"front_lidar", "ahrs", "gnss"}
    assert dev["gnss"]["verdict"] == "no data" and dev["gnss"]["frames_count"] == 0
    assert dev["ahrs"]["verdict"] == "ok"
    assert dev["ahrs"]["frames_count"] == traffic.sent["/ahrs/imu"]
    assert dev["ahrs"]["first_s"] == pytest.approx(0.01) and dev["ahrs"]["last_s"] == pytest.approx(3.0)
    assert dev["front_lidar"]["decode_errors_count"] == 2  # Traffic's bad_checksum_count
    assert rep["verdict"] == "no data from gnss"
    table = info(str(tmp_path / "silent"))
    assert table.exit_code == 1 and "no data" in table.output
    assert "integrity: no data from gnss" in table.output
    bad = tmp_path / "bad.mcap"
    bad.write_bytes(b"\x89MCAP0\r\n" + b"\x00" * 100)
    r = info(str(bad))
    assert r.exit_code == 2 and "integrity: unreadable" in r.output


# ----------------------------------------------------------------------------- gaps in info


class Outage(Component):
    """A GNSS at 10 Hz that is silent from 3 s to 10 s and stops for good at 14 s, with a
    link error and decode errors of one kind in two fields (cumulative per kind)."""

    def on_start(self):
        self.k = 0
        self.every(0.1, self._tick)
        self.runtime.scheduler.call_at(5_000_000_000, self._errors, owner=self.name)

    def _tick(self):
        t = self.now_ns()
        self.k += 1
        if t < 3_000_000_000 or 10_000_000_000 <= t < 14_000_000_000:
            self.publish("/gnss/fix", replace(fix(t, self.k), frame_id="outage"))

    def _errors(self):
        for n, fld in ((1, "GGA sentence"), (2, "GGA sentence"), (3, "RMC sentence")):
            self.report(DiagnosticLevel.WARN, f"bad checksum in {fld}", count=n, field=fld,
                        detail="x")
        self.report(DiagnosticLevel.WARN, "no reply in 'MD' reply", count=1, field="'MD' reply",
                    detail="restarting start-up")
        self.report(DiagnosticLevel.ERROR, "could not open port /dev/ttyUSB1: [Errno 2] No such "
                    "file or directory")


def test_a_device_outage_and_a_topic_that_stops_early_are_gaps_and_not_ok(tmp_path, rig):
    # Traffic's own 20 Hz fixes are left out: this GNSS is the Outage
    rec, _ = record(tmp_path / "o", rig, seconds=20.0, extra=[Outage("gnss")],
                    accept=lambda t, m: not (t.startswith("/gnss/") and m.frame_id == "gnss"))
    rep = integrity.inspect(rec.writer.dir)
    gaps = {t["topic"]: t for t in rep["topics"]}["/gnss/fix"]["gaps"]
    assert [round(g["length_s"], 1) for g in gaps] == [7.1, 6.1]  # 2.9→10.0, 13.9→end 20.0
    assert gaps[1].get("to_end") is True
    dev = {d["device"]: d for d in rep["devices"]}["gnss"]
    assert dev["verdict"].startswith("outage 7.1 s") and dev["longest_gap_s"] == pytest.approx(7.1)
    assert rep["status"] == "incomplete" and "gnss outage 7.1 s" in rep["verdict"]
    assert rep["decode_errors"]["gnss"] == {"bad checksum in GGA sentence": "2",
                                            "bad checksum in RMC sentence": "1"}
    link = rep["link_errors"]["gnss"]
    assert link["no reply in 'MD' reply"] == "1"
    assert any(k.startswith("could not open port") for k in link)
    assert dev["link_errors_count"] == 2 and dev["decode_errors_count"] == 3


# ------------------------------------------------------------------------------ a full disk


class Noise(Component):
    """Incompressible raw bytes (20 kB at 10 Hz) and an IMU at 100 Hz; counts its ticks."""

    def on_start(self):
        import numpy as np

        self.rng = np.random.default_rng(1)
        self.ticks = 0
        self.every(0.1, self._raw)
        self.every(0.01, self._imu)

    def _raw(self):
        self.publish("/ahrs/raw", RawChunk(self.now_ns(), "ahrs", self.rng.bytes(20_000)))

    def _imu(self):
        self.ticks += 1
        self.publish("/ahrs/imu", imu(self.now_ns(), self.ticks))


def full_disk_after(monkeypatch, budget: int, fail_once: bool = True) -> dict:
    """Writes past ``budget`` bytes fail with ENOSPC (once: then the freed reserve has room;
    or every time: a disk with no room even for the index)."""
    state = {"left": budget, "failed": 0}
    real = recorder._DiskFile.write

    def write(self, data):
        n = len(memoryview(data).cast("B"))
        if state["left"] < n and (not fail_once or not state["failed"]):
            state["failed"] += 1
            if not fail_once:
                state["left"] = 0  # not a byte more
            raise OSError(errno.ENOSPC, "No space left on device")
        state["left"] -= n
        return real(self, data)

    monkeypatch.setattr(recorder._DiskFile, "write", write)
    return state


def test_enospc_in_lockstep_closes_a_valid_bag_and_the_stack_runs_on(tmp_path, monkeypatch,
                                                                        rig):
    state = full_disk_after(monkeypatch, 300_000)
    rt = Runtime("lockstep", seed=1)
    rec = Recorder(tmp_path / "run", vehicle=rig)
    noise = Noise("noise")
    rt.add(rec)
    rt.add(noise)
    rt.run_for(10.0)
    rt.stop()
    assert state["failed"] == 1 and noise.ticks == 1000  # the stack ran to its end
    assert rt.scheduler.error_count == 0  # no "handler Recorder._on_msg failed" per message
    assert rec.stopped_reason.startswith("disk full (No space left on device)")
    meta = bagio.custom_data(tmp_path / "run")
    assert meta["agrihil.stop_reason"] == rec.stopped_reason  # written before the close
    lost = int(meta["agrihil.not_recorded"])
    assert lost > 0 and rec.summary()["not_recorded"] > lost  # the rest came after the stop
    from rosbags.highlevel import AnyReader

    with AnyReader([tmp_path / "run/part_000"]) as reader:  # a valid index: opens as a bag
        n = sum(1 for _ in reader.messages())
    assert 0 < n and rec.writer.counts.total() - lost == n
    rep = integrity.inspect(tmp_path / "run")
    assert rep["status"] == "incomplete" and rep["parts"][0]["whole"]
    assert f"{lost} message(s) not recorded" in rep["verdict"]
    assert "recording cut short" in rep["verdict"] and "disk full" in rep["verdict"]


def test_enospc_with_no_room_for_the_index_leaves_a_repairable_file(tmp_path, monkeypatch):
    full_disk_after(monkeypatch, 300_000, fail_once=False)
    rt = Runtime("lockstep", seed=1)
    rec = Recorder(tmp_path / "run")
    rt.add(rec)
    rt.add(Noise("noise"))
    rt.run_for(5.0)
    rt.stop()
    assert "--repair" in rec.stopped_reason
    monkeypatch.undo()
    assert integrity.inspect(tmp_path / "run")["verdict"].startswith("incomplete")
    res = integrity.repair(tmp_path / "run")
    assert res[0]["recovered_chunks_count"] >= 1
    assert integrity.inspect(tmp_path / "run")["parts"][0]["whole"]


def test_enospc_in_the_live_writer_thread_stops_at_once_and_honours_the_duration(
        tmp_path, monkeypatch):
    import time

    full_disk_after(monkeypatch, 50_000)  # the first chunk (a second of data) does not fit
    rt = Runtime("live")
    stopped: list[str] = []
    rec = Recorder(tmp_path / "run", on_stop_recording=stopped.append)
    rt.add(rec)
    rt.add(Noise("noise"))
    t0 = time.monotonic()
    rt.run_for(2.0)
    rt.stop()
    assert time.monotonic() - t0 < 20
    assert stopped and stopped[0].startswith("disk full")
    assert rec.stats.dropped.total() == 0  # not "disk cannot keep up": it stopped
    assert int(bagio.custom_data(tmp_path / "run")["agrihil.not_recorded"]) >= 0
    assert integrity.inspect(tmp_path / "run")["parts"][0]["whole"]


def test_disk_floor_stop_is_in_the_metadata_and_the_verdict(tmp_path):
    calls = {"n": 0}

    def free(_):
        calls["n"] += 1
        return 10**12 if calls["n"] < 3 else 100 * 1024 * 1024

    rt = Runtime("lockstep")
    rec = Recorder(tmp_path / "run", writer=BagWriter(tmp_path / "run", free_bytes=free))
    rt.add(rec)
    rt.add(Traffic())
    rt.run_for(5.0)
    rt.stop()
    meta = bagio.custom_data(tmp_path / "run")
    assert "floor of 512 MB" in meta["agrihil.stop_reason"]
    assert meta["agrihil.not_recorded"] == "0"  # lockstep: nothing was queued
    rep = integrity.inspect(tmp_path / "run")
    assert "recording cut short" in rep["verdict"] and rep["status"] == "incomplete"


# ------------------------------------------------------------- a real small filesystem (tmpfs)


@pytest.fixture
def tmpfs(tmp_path):
    """A 2 MiB tmpfs, mounted for the test (needs root; skipped otherwise)."""
    d = tmp_path / "small"
    d.mkdir()
    r = subprocess.run(["mount", "-t", "tmpfs", "-o", "size=2m", "tmpfs", str(d)],
                       capture_output=True, text=True)
    if r.returncode:
        pytest.skip(f"cannot mount a small tmpfs here: {r.stderr.strip() or r.returncode}")
    yield d
    subprocess.run(["umount", "-l", str(d)], check=False)


AHRS_RIG = """
name: rig
kind: differential
dimensions: {{length_m: 1.0, width_m: 1.0, track_m: 0.8, wheel_radius_m: 0.2}}
devices:
  ahrs:
    driver: xsens
    url: pty://{dir}/ahrs
    emulate: true
    options: {{rate_hz: 100}}
recording: {{disk_floor_mb: {floor}}}
"""


def fill(d: Path, leave: int) -> None:
    free = shutil.disk_usage(d).free
    (d / "filler").write_bytes(bytes(max(0, free - leave)))


@pytest.mark.slow
def test_record_into_a_filling_filesystem_ends_in_one_line(tmp_path, tmpfs):
    """Real ENOSPC, the CLI: the emulated devices run over pseudo-terminals; the disk fills
    after the reserve; one line says so, the bag has its index, exit code 1."""
    cfg = tmp_path / "rig.yaml"
    cfg.write_text(AHRS_RIG.format(dir=tmp_path, floor=0))
    fill(tmpfs, leave=1024 * 1024 + 40_000)  # the 1 MiB index reserve and 40 kB for data
    r = cli("record", "--config", str(cfg), "--out", str(tmpfs / "run"), "--duration", "30")
    assert r.returncode == 1, r.stdout + r.stderr
    assert "Traceback" not in r.stderr
    lines = [ln for ln in r.stdout.splitlines() if ln.startswith("recording stopped: disk full")]
    assert len(lines) == 1 and "not recorded" in lines[0]
    assert "recording cut short" in r.stdout  # the integrity line of the end table
    rep = integrity.inspect(tmpfs / "run")
    assert rep["parts"][0]["whole"] and rep["duration_s"] < 25  # stopped at once
    assert "disk full" in rep["parts"][0]["stop_reason"]


@pytest.mark.slow
def test_record_and_repair_on_a_full_filesystem_are_one_line(tmp_path, tmpfs):
    crashed = tmp_path / "crashed"
    rt = Runtime("lockstep", seed=1)
    rt.add(Recorder(crashed, options=WriterOptions(chunk_interval_s=0.2)))
    rt.add(Traffic())
    rt.run_for(3.0)
    rt.stop()
    mcap = crashed / "part_000/part_000.mcap"
    mcap.write_bytes(mcap.read_bytes()[: mcap.stat().st_size * 6 // 10])
    (crashed / "part_000/metadata.yaml").unlink()
    shutil.copytree(crashed, tmpfs / "crashed")
    fill(tmpfs, leave=0)
    r = cli("info", str(tmpfs / "crashed"), "--repair")
    assert r.returncode == 2 and "Traceback" not in r.stderr
    assert r.stderr.count("\n") == 1 and "cannot write the repaired copy" in r.stderr
    cfg = tmp_path / "rig.yaml"
    cfg.write_text(AHRS_RIG.format(dir=tmp_path, floor=1))
    r = cli("record", "--config", str(cfg), "--out", str(tmpfs / "run"), "--duration", "2")
    assert r.returncode == 1 and "Traceback" not in r.stderr, r.stderr
    assert "recording stopped: disk full" in r.stdout
    assert "nothing was recorded" in r.stdout


# ----------------------------------------------------------------- replay of a truncated file


@pytest.mark.slow
def test_replay_of_a_truncated_mcap_replays_what_is_readable(tmp_path):
    from test_logging_replay import record_hil_run

    rec = record_hil_run(tmp_path / "rec", seconds=3.0)
    cut = tmp_path / "cut.mcap"
    blob = (rec / "part_000/part_000.mcap").read_bytes()
    cut.write_bytes(blob[: len(blob) * 6 // 10])
    r = cli("replay", str(cut), "--out", str(tmp_path / "out"), "--no-progress")
    assert r.returncode == 1, r.stderr
    assert "Traceback" not in r.stderr and "AnyReaderError" not in r.stderr
    ends = [ln for ln in r.stderr.splitlines() if ln.startswith("log ends early")]
    assert len(ends) == 1 and "past the end of the file" in ends[0]
    scans = list(bagio.iter_messages(tmp_path / "out/replay.mcap", ["/front_lidar/scan"]))
    assert len(scans) >= 5
    summary = json.loads((tmp_path / "out/summary.json").read_text())
    assert summary["input_damaged"] == ends[0].removeprefix("log ends early: ")
    assert not (tmp_path / "out/.salvaged-input").exists()
    assert cut.read_bytes() == blob[: len(blob) * 6 // 10]  # the input is left as it was
    garbage = tmp_path / "garbage.mcap"
    garbage.write_bytes(b"\x89MCAP0\r\n" + b"\xff" * 500)
    r = cli("replay", str(garbage), "--out", str(tmp_path / "out2"), "--no-progress")
    assert r.returncode == 2 and "no complete chunk" in r.stderr and "Traceback" not in r.stderr
