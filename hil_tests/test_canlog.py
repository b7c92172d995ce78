"""CAN log import: frames of a lockstep run written by python-can's own writers (candump .log,
ASC, BLF, TRC) come back identical through the importer, and through the MCAP bag."""

from __future__ import annotations

import json

import can
import pytest

from agrihil.drivers.canopen_motor.canlog import ImportStats, read_can_log
from agrihil.errors import UserError
from hil_tests.inproc_cli import agrihil
from hil_tests.test_canopen_motor import Rig


@pytest.fixture(scope="module")
def frames():
    r = Rig("cia402")
    r.rt.run_for(0.1)
    r.hold(0.2, ch1=1.0)
    r.close()
    return r.raw[:300]


@pytest.mark.parametrize("suffix", [".log", ".asc", ".blf", ".trc"])
def test_python_can_logs_round_trip(tmp_path, frames, suffix):
    path = tmp_path / f"run{suffix}"
    with can.Logger(str(path)) as w:
        for f in frames:
            w.on_message_received(can.Message(
                timestamp=1_700_000_000 + f.stamp_ns / 1e9, arbitration_id=f.arbitration_id,
                is_extended_id=f.is_extended_id, data=f.data, channel="can0" if suffix == ".log" else 0,
                is_rx=f.is_rx))
    st = ImportStats()
    got = list(read_can_log(path, "can0", st))
    assert st.bad == 0 and len(got) == len(frames)
    assert [(g.arbitration_id, g.data) for g in got] == [(f.arbitration_id, f.data) for f in frames]
    assert {g.channel for g in got} == {"can0"}
    # timestamps survive to the format's resolution (ASC/TRC: 10 µs or coarser)
    tol_ns = 1_000 if suffix in (".log", ".blf") else 100_000
    for g, f in zip(got, frames):
        assert abs((g.stamp_ns - got[0].stamp_ns) - (f.stamp_ns - frames[0].stamp_ns)) <= tol_ns


def test_bag_written_and_read_back(tmp_path, frames):
    """Imported frames land as the recorder's own CAN type, direction included."""
    from agrihil.logging import bagio, rosmsgs
    from agrihil.logging.write_messages import write_messages

    n = write_messages(((f"/{f.channel}/raw", f) for f in frames), tmp_path / "bag")
    assert bagio.topic_types(tmp_path / "bag")["/can0/raw"] == "agrihil_msgs/msg/CanFrame"
    back = [rosmsgs.decode(m.msgtype, m.msg, m.log_ns)
            for m in bagio.iter_messages(tmp_path / "bag", ["/can0/raw"])]
    assert n == len(back) == len(frames)
    assert [(b.stamp_ns, b.arbitration_id, b.data, b.is_rx) for b in back] == \
        [(f.stamp_ns, f.arbitration_id, f.data, f.is_rx) for f in frames]
    assert {f.is_rx for f in frames} == {True, False}  # both directions were on the wire


def test_bad_input_is_one_clear_line(tmp_path):
    (tmp_path / "x.txt").write_text("")
    with pytest.raises(UserError, match="unknown format '.txt'"):
        list(read_can_log(tmp_path / "x.txt"))
    with pytest.raises(UserError, match="not found"):
        list(read_can_log(tmp_path / "missing.log"))
    bad = tmp_path / "bad.log"
    bad.write_text("(1.000000) can0 123#1122\n(1.100000) can0 12G#zz\n(1.2) can0 124#33\n")
    st = ImportStats()
    got = list(read_can_log(bad, None, st))
    assert [(g.arbitration_id, g.data) for g in got] == [(0x123, b"\x11\x22"), (0x124, b"\x33")]
    assert st.bad == 1 and "line 2" in st.error  # counted, named, and the import went on


def test_cli_import(tmp_path, frames):
    path = tmp_path / "run.log"
    with can.Logger(str(path)) as w:
        for f in frames[:50]:
            w.on_message_received(can.Message(timestamp=f.stamp_ns / 1e9, arbitration_id=f.arbitration_id,
                                              is_extended_id=False, data=f.data, channel="can0"))
    out = agrihil("can", "import", str(path), "--json")  # in-process: seconds of imports saved
    assert out.returncode == 0, out.stderr
    fig = json.loads(out.stdout)
    assert fig["figures"]["frames_count"] == 50 and fig["by_method"]["can0"]["frames_count"] == 50
    assert (tmp_path / "run_bag").is_dir()
