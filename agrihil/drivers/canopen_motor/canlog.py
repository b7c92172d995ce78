"""CAN log files: candump ``.log``, Vector ``.asc`` and ``.blf``, PEAK ``.trc`` (python-can's
readers) as ``CanFrame`` messages, with bad records counted instead of fatal.

Writing them into a recording is the logging layer's job (``agrihil can import`` hands the
frames to ``agrihil.logging.write_messages``); timestamps keep the log's own time base.
"""

from __future__ import annotations

import io
import re
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path

import can

from agrihil.errors import UserError
from agrihil.messages import CanFrame

SUFFIXES = (".log", ".asc", ".blf", ".trc")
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
