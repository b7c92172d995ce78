"""CAN log files: candump ``.log``, Vector ``.asc`` and ``.blf``, PEAK ``.trc`` (python-can's
readers) as ``CanFrame`` messages, and a minimal rosbag2/MCAP writer for them.

The recording format proper is the logging layer's (issue 6). Until it lands, a CAN log is
written as one topic per channel, ``/<channel>/raw``, of the standard ROS type
``can_msgs/msg/Frame`` (ros2_socketcan / ros_canopen), whose definition travels in the file,
so ros2 bag, Foxglove and rosbags read it. Timestamps keep the log's own time base.
"""

from __future__ import annotations

import io
import re
from collections.abc import Iterable, Iterator
from dataclasses import dataclass, field
from pathlib import Path

import can

from agrihil.errors import UserError
from agrihil.messages import CanFrame

SUFFIXES = (".log", ".asc", ".blf", ".trc")
CAN_FRAME_MSGDEF = """std_msgs/Header header
uint32 id
bool is_rtr
bool is_extended
bool is_error
uint8 dlc
uint8[8] data
"""


@dataclass
class ImportStats:
    frames: int = 0
    bad: int = 0
    first_ns: int | None = None
    last_ns: int | None = None
    channels: dict[str, int] = field(default_factory=dict)
    error: str = ""


def check_can_log(path: str | Path) -> Path:
    """The log's path if it exists and has a format we read; UserError otherwise."""
    p = Path(path)
    if not p.is_file():
        raise UserError(f"CAN log {p} not found")
    if p.suffix.lower() not in SUFFIXES:
        raise UserError(f"CAN log {p}: unknown format {p.suffix!r} (expected "
                        f"{', '.join(SUFFIXES)})")
    return p


def read_can_log(path: str | Path, channel: str | None = None,
                 stats: ImportStats | None = None) -> Iterator[CanFrame]:
    """Every frame of a candump/ASC/BLF/TRC file, as CanFrame (stamp = the log's time).

    ``channel`` names frames whose log has no channel (candump names its interface; ASC/BLF
    number channels: ``1`` becomes ``can1``). A reader that stops on a bad line ends the
    iteration and counts it in ``stats.bad`` with the reason in ``stats.error``.
    """
    p = check_can_log(path)
    st = stats if stats is not None else ImportStats()
    if p.suffix.lower() == ".log":
        reader = can.io.CanutilsLogReader(_good_candump_lines(p, st))
    else:
        # ASC stamps are relative to its header's date unless asked: keep the wall time base
        kw = {"relative_timestamp": False} if p.suffix.lower() == ".asc" else {}
        reader = can.LogReader(str(p), **kw)
    try:
        it = iter(reader)
        while True:
            try:
                msg = next(it)
            except StopIteration:
                break
            except (ValueError, IndexError, KeyError, can.CanError) as exc:
                st.bad += 1
                st.error = f"{p.name}: unreadable record after frame {st.frames}: {exc}"
                break
            yield _frame(msg, channel, st)
    finally:
        stop = getattr(reader, "stop", None)
        if stop:
            stop()


_CANDUMP = re.compile(r"^\s*\(\d+(\.\d+)?\)\s+\S+\s+[0-9A-Fa-f]{3,8}#(R\d?|#?[0-9A-Fa-f]*)\s*[RT]?\s*$")


def _good_candump_lines(p: Path, st: ImportStats) -> io.StringIO:
    """python-can's candump reader stops at the first bad line; we skip and count it."""
    good = []
    for i, line in enumerate(p.read_text(errors="replace").splitlines(), 1):
        if not line.strip():
            continue
        m = _CANDUMP.match(line)
        payload = line.split("#", 1)[-1].lstrip("#") if m else ""
        if m and (payload.startswith("R") or len(payload) % 2 == 0):
            good.append(line)
        else:
            st.bad += 1
            st.error = st.error or f"{p.name} line {i}: not a candump frame: {line[:60]!r}"
    return io.StringIO("\n".join(good) + "\n")


def _frame(msg: can.Message, channel: str | None, st: ImportStats) -> CanFrame:
    ch = msg.channel
    if ch is None or ch == "":
        name = channel or "can0"
    elif isinstance(ch, int) or str(ch).isdigit():
        name = channel or f"can{ch}"
    else:
        name = str(ch)
    t = int(round(msg.timestamp * 1e9))
    st.frames += 1
    st.first_ns = t if st.first_ns is None else st.first_ns
    st.last_ns = t
    st.channels[name] = st.channels.get(name, 0) + 1
    return CanFrame(stamp_ns=t, recv_ns=t, channel=name, arbitration_id=msg.arbitration_id,
                    data=bytes(msg.data), is_extended_id=msg.is_extended_id,
                    is_remote_frame=msg.is_remote_frame, is_error_frame=msg.is_error_frame,
                    is_rx=msg.is_rx)


def write_can_bag(frames: Iterable[CanFrame], out: str | Path) -> int:
    """Write frames into a new rosbag2 (MCAP) directory ``out``; returns the count."""
    import numpy as np
    from rosbags.rosbag2 import StoragePlugin, Writer
    from rosbags.typesys import Stores, get_types_from_msg, get_typestore

    store = get_typestore(Stores.ROS2_HUMBLE)
    store.register(get_types_from_msg(CAN_FRAME_MSGDEF, "can_msgs/msg/Frame"))
    Frame = store.types["can_msgs/msg/Frame"]
    Header = store.types["std_msgs/msg/Header"]
    Time = store.types["builtin_interfaces/msg/Time"]
    out = Path(out)
    if out.exists():
        raise UserError(f"output {out} exists; choose a new directory")
    n = 0
    with Writer(out, version=8, storage_plugin=StoragePlugin.MCAP) as w:
        conns: dict[str, object] = {}
        for f in frames:
            topic = f"/{f.channel}/raw"
            if topic not in conns:
                conns[topic] = w.add_connection(topic, "can_msgs/msg/Frame", typestore=store)
            data = np.zeros(8, dtype=np.uint8)
            data[:len(f.data)] = np.frombuffer(f.data[:8], dtype=np.uint8)
            msg = Frame(header=Header(stamp=Time(sec=f.stamp_ns // 1_000_000_000,
                                                 nanosec=f.stamp_ns % 1_000_000_000),
                                      frame_id=f.channel),
                        id=f.arbitration_id, is_rtr=f.is_remote_frame, is_extended=f.is_extended_id,
                        is_error=f.is_error_frame, dlc=len(f.data), data=data)
            w.write(conns[topic], f.stamp_ns, store.serialize_cdr(msg, "can_msgs/msg/Frame"))
            n += 1
    return n


def read_can_bag(path: str | Path) -> Iterator[CanFrame]:
    """The frames of a bag written by :func:`write_can_bag` (or any can_msgs/Frame bag)."""
    from rosbags.rosbag2 import Reader
    from rosbags.typesys import Stores, get_types_from_msg, get_typestore

    store = get_typestore(Stores.ROS2_HUMBLE)
    store.register(get_types_from_msg(CAN_FRAME_MSGDEF, "can_msgs/msg/Frame"))
    with Reader(path) as r:
        conns = [c for c in r.connections if c.msgtype == "can_msgs/msg/Frame"]
        for conn, t, raw in r.messages(connections=conns):
            m = store.deserialize_cdr(raw, conn.msgtype)
            yield CanFrame(stamp_ns=t, recv_ns=t, channel=m.header.frame_id, arbitration_id=m.id,
                           data=bytes(m.data[:m.dlc]), is_extended_id=m.is_extended,
                           is_remote_frame=m.is_rtr, is_error_frame=m.is_error)
