"""The recorder: what it writes opens with rosbags, splits lose nothing, drops are reported,
the disk floor stops it cleanly, and a crashed recording is repaired by info --repair."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from logging_fixtures import Traffic

from agrihil.config import load_vehicle
from agrihil.logging import bagio, integrity, rosmsgs
from agrihil.logging.recorder import BagWriter, Recorder, WriterOptions
from agrihil.messages import Diagnostic, DiagnosticLevel
from agrihil.runtime import Component, Runtime

ROOT = Path(__file__).resolve().parents[1]


def record_lockstep(out: Path, seconds: float = 2.0, options: WriterOptions | None = None,
                    vehicle=None, scale: float = 1.0) -> tuple[Traffic, Recorder]:
    rt = Runtime("lockstep", seed=1)
    traffic = Traffic(scale=scale)
    rec = Recorder(out, options=options or WriterOptions(), vehicle=vehicle,
                   metadata={"agrihil.calibration": json.dumps({"ahrs": {"yaw_offset_rad": 0.01}})})
    rt.add(rec)
    rt.add(traffic)
    rt.run_for(seconds)
    rt.stop()
    return traffic, rec


def test_recording_opens_with_plain_rosbags_and_holds_every_message(tmp_path, configs_dir):
    from rosbags.highlevel import AnyReader

    vehicle = load_vehicle(configs_dir / "rice_weeder.yaml")
    traffic, rec = record_lockstep(tmp_path / "run", vehicle=vehicle)
    part = tmp_path / "run" / "part_000"
    assert (part / "metadata.yaml").exists() and (part / "part_000.mcap").exists()
    counts: dict[str, int] = {}
    with AnyReader([part]) as reader:  # no typestore of ours: definitions come from the file
        conns = {c.topic: c for c in reader.connections}
        assert conns["/rows/lidar"].msgtype == "agrihil_msgs/msg/RowEstimate"
        assert conns["/front_lidar/scan"].msgtype == "sensor_msgs/msg/LaserScan"
        assert conns["/front_lidar/raw"].msgtype == "agrihil_msgs/msg/RawChunk"
        for conn, ts, data in reader.messages():
            counts[conn.topic] = counts.get(conn.topic, 0) + 1
            if conn.topic == "/rows/lidar":
                row = reader.deserialize(data, conn.msgtype)
                assert row.source == "lidar" and row.rows[0].id == 1
            if conn.topic == "/tf_static":
                tf = reader.deserialize(data, conn.msgtype)
                assert {t.child_frame_id for t in tf.transforms} == set(vehicle.devices)
    for topic, n in traffic.sent.items():
        if topic != "/diagnostics":
            assert counts[topic] == n, topic
    assert counts["/ahrs/imu_extras"] == traffic.sent["/ahrs/imu"]
    # the stack's own diagnostics (traffic's and the recorder's) are all there
    assert counts["/diagnostics"] >= traffic.sent["/diagnostics"]
    meta = bagio.custom_data(tmp_path / "run")
    assert json.loads(meta["agrihil.vehicle"])["name"] == vehicle.name
    assert json.loads(meta["agrihil.calibration"])["ahrs"]["yaw_offset_rad"] == 0.01


def test_recorded_values_decode_back(tmp_path):
    traffic, _ = record_lockstep(tmp_path / "run", seconds=1.0)
    scans = [m for m in bagio.iter_messages(tmp_path / "run", ["/front_lidar/scan"])]
    from logging_fixtures import scan

    assert len(scans) == traffic.sent["/front_lidar/scan"]
    first = rosmsgs.decode(scans[0].msgtype, scans[0].msg, scans[0].log_ns)
    want = scan(first.stamp_ns, 0)
    np.testing.assert_array_equal(first.ranges, want.ranges)


def test_lockstep_recording_is_byte_for_byte_deterministic(tmp_path):
    record_lockstep(tmp_path / "a", seconds=1.0)
    record_lockstep(tmp_path / "b", seconds=1.0)
    a = (tmp_path / "a/part_000/part_000.mcap").read_bytes()
    b = (tmp_path / "b/part_000/part_000.mcap").read_bytes()
    assert a == b


def test_split_by_duration_has_no_gap(tmp_path):
    opts = WriterOptions(split_duration_s=0.5)
    traffic, rec = record_lockstep(tmp_path / "run", seconds=2.0, options=opts)
    parts = bagio.part_dirs(tmp_path / "run")
    assert len(parts) >= 4
    imu_times = [m.log_ns for m in bagio.iter_messages(tmp_path / "run", ["/ahrs/imu"])]
    assert len(imu_times) == traffic.sent["/ahrs/imu"]
    assert np.all(np.diff(imu_times) == 10_000_000)  # 100 Hz, not one sample missing at a seam
    # each part is a bag on its own, starting with the metadata copy
    first = next(bagio.iter_messages(parts[2]))
    assert first.topic == "/agrihil/metadata"


def test_split_by_size(tmp_path):
    opts = WriterOptions(split_size_mb=0.05, compression="none")
    traffic, rec = record_lockstep(tmp_path / "run", seconds=2.0, options=opts)
    parts = bagio.part_dirs(tmp_path / "run")
    assert len(parts) >= 3
    total = sum(1 for m in bagio.iter_messages(tmp_path / "run", ["/front_lidar/scan"]))
    assert total == traffic.sent["/front_lidar/scan"]


def test_chunks_are_zstd_compressed(tmp_path):
    from mcap.reader import make_reader

    record_lockstep(tmp_path / "run", seconds=1.0)
    with open(tmp_path / "run/part_000/part_000.mcap", "rb") as f:
        summary = make_reader(f).get_summary()
    comps = {c.compression for c in summary.chunk_indexes}
    assert comps == {"zstd"}


class SlowWriter(BagWriter):
    """A disk that takes 4 ms per message."""

    def write(self, *args, **kw):
        time.sleep(0.004)
        super().write(*args, **kw)


class DiagCatcher(Component):
    def on_start(self):
        self.seen: list[Diagnostic] = []
        self.subscribe("/diagnostics", self.seen.append)


def test_throttled_disk_drops_are_counted_and_reported(tmp_path):
    rt = Runtime("live")
    writer = SlowWriter(tmp_path / "run", WriterOptions())
    rec = Recorder(tmp_path / "run", writer=writer, queue_size=20)
    catcher = DiagCatcher("catcher")
    traffic = Traffic(scale=3.0)  # ~600 msg/s against a disk that writes 250/s
    for c in (rec, catcher, traffic):
        rt.add(c)
    t = threading_run(rt, 1.6)
    assert t < 10
    st = rec.stats
    assert st.dropped.total() > 50
    for topic, n in st.received.items():  # nothing vanished without being counted
        assert st.written[topic] + st.dropped[topic] == n, topic
    warns = [d for d in catcher.seen if d.name == "recorder" and d.level == DiagnosticLevel.WARN]
    assert warns and "dropped" in warns[0].message
    assert int(warns[-1].value("dropped_count")) > 0
    info = integrity.inspect(tmp_path / "run")
    assert info["parts"][0]["dropped"] == dict(st.dropped)
    assert "dropped" in info["verdict"]


def threading_run(rt: Runtime, seconds: float) -> float:
    t0 = time.monotonic()
    rt.run_for(seconds)
    rt.stop()
    return time.monotonic() - t0


def test_disk_floor_stops_cleanly(tmp_path):
    calls = {"n": 0}

    def free(_):
        calls["n"] += 1
        return 10**12 if calls["n"] < 3 else 100 * 1024 * 1024  # then 100 MB left

    stopped: list[str] = []
    rt = Runtime("lockstep")
    writer = BagWriter(tmp_path / "run", WriterOptions(disk_floor_mb=512), free_bytes=free)
    rec = Recorder(tmp_path / "run", writer=writer, on_stop_recording=stopped.append)
    catcher = DiagCatcher("catcher")
    for c in (rec, catcher, Traffic()):
        rt.add(c)
    rt.run_for(5.0)
    rt.stop()
    assert stopped and "floor of 512 MB" in stopped[0]
    errs = [d for d in catcher.seen if d.level == DiagnosticLevel.ERROR]
    assert errs and "recording stopped" in errs[0].message
    info = integrity.inspect(tmp_path / "run")
    assert info["parts"][0]["whole"]  # closed properly: index and metadata are there
    assert info["duration_s"] < 5.0


def _copy_imu_prefix_check(orig: list, repaired: list) -> None:
    assert 0 < len(repaired) <= len(orig)
    assert [m.log_ns for m in repaired] == [m.log_ns for m in orig[: len(repaired)]]


def test_truncated_recording_is_repaired_up_to_last_complete_chunk(tmp_path):
    opts = WriterOptions(chunk_interval_s=0.2)
    record_lockstep(tmp_path / "run", seconds=3.0, options=opts)
    orig = list(bagio.iter_messages(tmp_path / "run", ["/ahrs/imu"], raw=True))
    part = tmp_path / "run/part_000"
    mcap = part / "part_000.mcap"
    blob = mcap.read_bytes()
    mcap.write_bytes(blob[: len(blob) * 6 // 10])  # the crash: no summary, half a chunk
    (part / "metadata.yaml").unlink()
    info = integrity.inspect(tmp_path / "run")
    assert info["verdict"].startswith("incomplete") and "--repair" in info["verdict"]
    res = integrity.repair(tmp_path / "run")
    assert len(res) == 1 and res[0]["recovered_chunks_count"] >= 5
    rep = list(bagio.iter_messages(tmp_path / "run", ["/ahrs/imu"], raw=True))
    _copy_imu_prefix_check(orig, rep)
    assert len(rep) > len(orig) // 3
    assert [m.msg for m in rep] == [m.msg for m in orig[: len(rep)]]  # same bytes
    assert integrity.inspect(tmp_path / "run")["verdict"] == "ok"
    assert "agrihil.vehicle" not in bagio.custom_data(tmp_path / "run")  # none was given
    assert "agrihil.calibration" in bagio.custom_data(tmp_path / "run")  # restored copy


CRASH_SCRIPT = """
import sys, time
sys.path.insert(0, {root!r})
from logging_fixtures import Traffic
from agrihil.logging.recorder import Recorder, WriterOptions
from agrihil.runtime import Runtime
rt = Runtime("live")
rec = Recorder({out!r}, options=WriterOptions(chunk_interval_s=0.1))
rt.add(rec); rt.add(Traffic(scale=2.0))
rt.start()
import threading
threading.Thread(target=lambda: rt.scheduler.run(), daemon=True).start()
while rec.writer.counts.total() < 400:
    time.sleep(0.01)
print("writing", flush=True)
time.sleep(30)
"""


def test_killed_writer_process_is_repaired(tmp_path):
    out = tmp_path / "run"
    script = CRASH_SCRIPT.format(root=str(ROOT / "hil_tests"), out=str(out))
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    proc = subprocess.Popen([sys.executable, "-c", script], stdout=subprocess.PIPE, env=env)
    try:
        assert proc.stdout.readline().strip() == b"writing"
        time.sleep(0.3)
        proc.send_signal(signal.SIGKILL)
    finally:
        proc.wait(timeout=10)
    assert not (out / "part_000/metadata.yaml").exists()
    res = integrity.repair(out)
    assert res and res[0]["recovered_messages_count"] >= 300
    info = integrity.inspect(out)
    assert info["verdict"] == "ok"
    n = {t["topic"]: t["count"] for t in info["topics"]}
    assert n["/ahrs/imu"] >= 100 and n["/front_lidar/scan"] >= 5


@pytest.mark.parametrize("bad", [b"", b"\x89MCAP0\r\n", b"not an mcap at all"])
def test_repair_of_hopeless_file_is_one_clear_error(tmp_path, bad):
    from agrihil.errors import UserError

    part = tmp_path / "run/part_000"
    part.mkdir(parents=True)
    (part / "part_000.mcap").write_bytes(bad)
    with pytest.raises(UserError, match="part_000.mcap"):
        integrity.repair(tmp_path / "run")


class OneShot(Component):
    def on_start(self):
        from agrihil.messages import SafetyLevel, SafetyState

        self.publish("/safety/state", SafetyState(self.now_ns(), SafetyLevel.ARMED, "start"))


def test_quiet_bus_still_reaches_the_disk_within_a_second_or_two(tmp_path):
    """Live: one message and then silence; without closing, it is on disk in a whole chunk
    (what a power cut would leave)."""
    import threading as th

    rt = Runtime("live")
    rec = Recorder(tmp_path / "run")
    rt.add(rec)
    rt.add(OneShot("oneshot"))
    rt.start()
    t = th.Thread(target=rt.scheduler.run, kwargs={"until_ns": rt.clock.now_ns() + 2_300_000_000})
    t.start()
    t.join()
    s = integrity.salvage_mcap(tmp_path / "run/part_000/part_000.mcap")
    topics = {s.channels[c].topic for c, _, _ in s.messages}
    rt.stop()
    assert "/safety/state" in topics and s.complete_chunks >= 1
