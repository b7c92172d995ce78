"""Write a stream of stack messages (already in hand, e.g. from an imported log) into a new
recording, through the same ROS mapping and writer the live recorder uses, so an imported
file and a recorded one read the same way (`agrihil info`, `replay`, `export`)."""

from __future__ import annotations

from collections.abc import Iterable
from pathlib import Path
from typing import Any

from agrihil.logging import rosmsgs
from agrihil.logging.recorder import BagWriter, WriterOptions


def write_messages(items: Iterable[tuple[str, Any]], out_dir: str | Path,
                   metadata: dict[str, str] | None = None,
                   options: WriterOptions | None = None) -> int:
    """Write ``(topic, message)`` pairs, stamped by each message's ``stamp_ns``; return the count."""
    writer = BagWriter(out_dir, options, metadata=metadata)
    n = 0
    try:
        for topic, msg in items:
            for suffix, msgtype, ros in rosmsgs.encode(msg):
                writer.write(topic + suffix, msgtype, msg.stamp_ns, rosmsgs.serialize(ros, msgtype))
            n += 1
    finally:
        writer.close()
    return n
