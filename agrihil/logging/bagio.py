"""Opening logs: our recording directories, single rosbag2 bags (MCAP or sqlite3), bare .mcap
files and ROS 1 .bag files, all through ``rosbags.highlevel.AnyReader``.

A "log" on the command line may be:

- a recording directory of ours (``part_000/``, ``part_001/`` ... inside): parts in order;
- a rosbag2 directory (``metadata.yaml`` inside) — from ros2 bag or anyone;
- a bare ``.mcap`` or ``.db3`` file, or a ROS 1 ``.bag`` file (several .bag files in a folder
  are read together).

Messages come out as ``(topic, msgtype, log_ns, ros_message)``; types are taken from the
definitions stored in the file, with ROS 2 Humble + agrihil_msgs as the fallback for bags
that carry none (ROS 1 bags always carry theirs).
"""

from __future__ import annotations

from collections.abc import Iterable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from agrihil.errors import UserError


def part_dirs(path: Path) -> list[Path]:
    return sorted(p for p in path.glob("part_[0-9][0-9][0-9]") if p.is_dir())


def log_sources(path: str | Path) -> list[list[Path]]:
    """What to open, as groups for AnyReader: one group per part, in time order."""
    p = Path(path)
    if not p.exists():
        raise UserError(f"{p}: no such log (a recording directory, bag directory, .mcap, .db3 "
                        "or .bag file)")
    if p.is_file():
        if p.suffix not in (".mcap", ".db3", ".bag"):
            raise UserError(f"{p}: not a bag file (expected .mcap, .db3 or .bag)")
        return [[p]]
    if (p / "metadata.yaml").exists():
        return [[p]]
    parts = part_dirs(p)
    if parts:
        return [[_part_source(q)] for q in parts]
    bags = sorted(p.glob("*.bag"))
    if bags:
        return [bags]
    mcaps = sorted(p.glob("*.mcap"))
    if mcaps:
        return [[m] for m in mcaps]
    raise UserError(f"{p}: holds no recording (no part_NNN/, metadata.yaml, .mcap or .bag)")


def _part_source(part: Path) -> Path:
    """A part with metadata.yaml opens as a bag; a crashed one only as its bare .mcap."""
    if (part / "metadata.yaml").exists():
        return part
    mcaps = sorted(part.glob("*.mcap"))
    return mcaps[0] if mcaps else part


def open_any(paths: list[Path]) -> Any:
    from rosbags.highlevel import AnyReader

    from agrihil.logging import rosmsgs

    return AnyReader(paths, default_typestore=rosmsgs.typestore())


@dataclass(frozen=True, slots=True)
class BagMessage:
    topic: str
    msgtype: str
    log_ns: int
    msg: Any


def iter_messages(path: str | Path, topics: Iterable[str] | None = None,
                  raw: bool = False) -> Iterator[BagMessage]:
    """Every message of a log in time order (parts one after the other).

    With ``raw=True`` ``msg`` is the serialized bytes (CDR or ROS 1) instead of a message.
    """
    wanted = set(topics) if topics is not None else None
    for group in log_sources(path):
        with open_any(group) as reader:
            conns = [c for c in reader.connections if wanted is None or c.topic in wanted]
            if not conns:
                continue
            for conn, ts, data in reader.messages(connections=conns):
                yield BagMessage(conn.topic, conn.msgtype, ts,
                                 data if raw else reader.deserialize(data, conn.msgtype))


def topic_types(path: str | Path) -> dict[str, str]:
    out: dict[str, str] = {}
    for group in log_sources(path):
        with open_any(group) as reader:
            for c in reader.connections:
                out.setdefault(c.topic, c.msgtype)
    return out


def custom_data(path: str | Path) -> dict[str, str]:
    """The rosbag2 custom_data of the first part (config, calibration), or the copy on
    /agrihil/metadata when the part has no metadata.yaml (a crash)."""
    import json

    from ruamel.yaml import YAML

    for group in log_sources(path):
        for src in group:
            meta = src / "metadata.yaml" if src.is_dir() else None
            if meta is not None and meta.exists():
                info = YAML(typ="safe").load(meta.read_text())["rosbag2_bagfile_information"]
                if info.get("custom_data"):
                    return dict(info["custom_data"])
        break
    for m in iter_messages(path, ["/agrihil/metadata"]):
        return dict(json.loads(m.msg.data))
    return {}
