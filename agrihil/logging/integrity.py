"""What a log holds and whether it is whole: ``agrihil info`` and ``agrihil info --repair``.

The report: topics with types, counts, rates, time range, gaps longer than three periods
(the silence between a topic's last message and the log's end is one too), the drivers'
errors from their Diagnostics — decode errors (the bytes) apart from link errors (no reply,
no port), each ``<kind> in <field>`` label with that field's own count — the recorder's drop
counters and stop reason, and a verdict per device the recording's config names (the
``agrihil.vehicle`` metadata): "no data" when none of its decoded topics has a message, an
outage when one of them is silent for ``OUTAGE_S`` or longer. ``status`` sums it up: ``ok``
only when every part is whole, nothing was dropped or cut off and every device delivered;
``incomplete`` when the log is readable but one of those fails; ``unreadable`` when nothing
in it could be read.

Repair. A writer killed mid-write leaves an MCAP file with no summary and no metadata.yaml.
The MCAP records are length-prefixed, so the file is walked record by record (our loop: the
``mcap`` library's stream reader accepts a short read silently), stopping at the first record
that runs past the end of the file; every complete chunk is decompressed and parsed with the
``mcap`` library's record classes, and its messages are written into a fresh bag with
``rosbags`` — so the repaired part has a summary, an index and a metadata.yaml again, holding
everything up to the last complete chunk.
"""

from __future__ import annotations

import io
import json
import shutil
import struct
from array import array
from collections.abc import Iterable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from agrihil.errors import UserError
from agrihil.logging import bagio
from agrihil.logging.recorder import METADATA_TOPIC

MAGIC = b"\x89MCAP0\r\n"
# bursty or event-like topics: a "gap" there means nothing
APERIODIC = {"agrihil_msgs/msg/RawChunk", "agrihil_msgs/msg/CanFrame", "can_msgs/msg/Frame",
             "diagnostic_msgs/msg/DiagnosticArray",
             "std_msgs/msg/String", "tf2_msgs/msg/TFMessage", "agrihil_msgs/msg/SafetyState"}


# --------------------------------------------------------------------------- salvage


@dataclass
class Salvage:
    schemas: dict[int, Any] = field(default_factory=dict)
    channels: dict[int, Any] = field(default_factory=dict)
    messages: list[tuple[int, int, bytes]] = field(default_factory=list)  # channel, time, data
    complete_chunks: int = 0
    has_footer: bool = False
    bytes_used: int = 0
    stop: str = ""


def walk_mcap(path: Path, out: Salvage) -> Iterator[list[tuple[int, int, bytes]]]:
    """The messages of every complete record of an MCAP file, one batch per chunk, read from
    the file record by record (a part may be gigabytes: never the whole file in memory).

    Schemas, channels, the count of complete chunks and where the good part of the file
    stopped are filled into ``out`` as the walk goes."""
    from mcap.data_stream import ReadDataStream
    from mcap.records import Channel, Chunk, Message, Schema
    from mcap.stream_reader import breakup_chunk

    n = path.stat().st_size
    with open(path, "rb") as f:
        if f.read(len(MAGIC)) != MAGIC:
            out.stop = "not an MCAP file (bad magic)"
            return
        pos = len(MAGIC)
        while pos + 9 <= n:
            head = f.read(9)
            opcode = head[0]
            (length,) = struct.unpack_from("<Q", head, 1)
            end = pos + 9 + length
            if end > n:
                out.stop = f"record at byte {pos} runs {end - n} bytes past the end of the file"
                return
            if opcode == 0x0F:  # data end: everything after is summary
                out.has_footer = _ends_with_magic(path, n)
                out.bytes_used = end
                return
            body = f.read(length)
            batch: list[tuple[int, int, bytes]] = []
            try:
                stream = ReadDataStream(io.BytesIO(body))
                if opcode == 0x06:
                    recs: Iterable[Any] = breakup_chunk(Chunk.read(stream))
                elif opcode == 0x03:
                    recs = [Schema.read(stream)]
                elif opcode == 0x04:
                    recs = [Channel.read(stream)]
                elif opcode == 0x05:
                    recs = [Message.read(stream, length)]
                else:
                    recs = []
                for rec in recs:
                    if isinstance(rec, Schema):
                        out.schemas[rec.id] = rec
                    elif isinstance(rec, Channel):
                        out.channels[rec.id] = rec
                    elif isinstance(rec, Message):
                        batch.append((rec.channel_id, rec.log_time, rec.data))
            except Exception as exc:  # a damaged chunk ends the good part of the file
                out.stop = f"record at byte {pos} is damaged ({exc})"
                return
            if opcode == 0x06:
                out.complete_chunks += 1
            pos = end
            out.bytes_used = pos
            if batch:
                yield batch
    out.stop = "file ends inside a record header" if pos < n else "file ends without a summary"


def salvage_mcap(path: Path) -> Salvage:
    """Every schema, channel and message in complete records of an MCAP file."""
    out = Salvage()
    for batch in walk_mcap(path, out):
        out.messages.extend(batch)
    return out


def _ends_with_magic(path: Path, size: int) -> bool:
    if size < 2 * len(MAGIC):
        return False
    with open(path, "rb") as f:
        f.seek(size - len(MAGIC))
        return f.read() == MAGIC


def _part_ok(part: Path) -> tuple[bool, str]:
    """A part is whole when it has metadata.yaml and its MCAP ends with a footer."""
    mcaps = sorted(part.glob("*.mcap")) if part.is_dir() else [part]
    if not mcaps:
        return False, "no .mcap file"
    for m in mcaps:
        if not _ends_with_magic(m, m.stat().st_size):
            return False, f"{m.name} has no summary (writer did not finish)"
    if part.is_dir() and not (part / "metadata.yaml").exists():
        return False, "no metadata.yaml"
    return True, "ok"


def repair(path: str | Path) -> list[dict[str, Any]]:
    """Rewrite every damaged part of a log; returns one line of figures per repaired part."""
    p = Path(path)
    if p.is_file():
        targets = [p]
    elif bagio.part_dirs(p):
        targets = bagio.part_dirs(p)
    else:
        targets = [p]
    out = []
    for t in targets:
        ok, why = _part_ok(t)
        if not ok:
            out.append(_repair_one(t, why))
    return out


def _repair_one(target: Path, why: str) -> dict[str, Any]:
    """Rewrite one damaged part in place; the damaged file is kept as ``.mcap.damaged``."""
    mcap = target if target.is_file() else next(iter(sorted(target.glob("*.mcap"))), None)
    if mcap is None:
        raise UserError(f"{target}: nothing to repair (no .mcap file)")
    name = mcap.stem
    tmp_root = mcap.parent / f".repair-{name}"
    try:
        if tmp_root.exists():
            shutil.rmtree(tmp_root)
        tmp_root.mkdir()
        bag = tmp_root / name
        res = salvage_copy(mcap, bag, why)
        # swap the repaired files in; keep the damaged original beside them for the record
        mcap.replace(mcap.with_suffix(".mcap.damaged"))
        (bag / f"{name}.mcap").replace(mcap)
        if target.is_dir():
            (bag / "metadata.yaml").replace(target / "metadata.yaml")
    except OSError as exc:
        raise UserError(f"{mcap}: cannot write the repaired copy beside it ({exc.strerror or exc}"
                        "); free some space (it needs about the part's size) and run "
                        "`agrihil info LOG --repair` again") from exc
    finally:
        shutil.rmtree(tmp_root, ignore_errors=True)
    return {"part": str(target), "problem": why, **res}


def salvage_copy(mcap: Path, bag: Path, why: str) -> dict[str, Any]:
    """Copy every complete chunk of a damaged MCAP file into a new rosbag2 bag ``bag``, chunk
    by chunk (the file is streamed: memory stays at a chunk or two whatever its size)."""
    from rosbags.rosbag2 import CompressionFormat, CompressionMode, StoragePlugin, Writer

    w = Writer(bag, version=9, storage_plugin=StoragePlugin.MCAP)
    w.set_compression(CompressionMode.STORAGE, CompressionFormat.ZSTD)
    s = Salvage()
    conns: dict[int, Any] = {}
    count, last_ns = 0, 0
    w.open()
    for batch in walk_mcap(mcap, s):
        for cid, ts, data in sorted(batch, key=lambda m: m[1]):
            conn = conns.get(cid)
            if conn is None:
                conn = conns[cid] = _add_channel(w, s, cid)
                if s.channels[cid].topic == METADATA_TOPIC:
                    _restore_metadata(w, s, data)
            w.write(conn, ts, data)
            count, last_ns = count + 1, max(last_ns, ts)
    w.set_custom_data("agrihil.repaired", f"{why}; {s.stop}")
    w.close()
    if not conns:
        shutil.rmtree(bag, ignore_errors=True)
        raise UserError(f"{mcap}: no complete chunk to recover ({s.stop})")
    return {"stopped_at": s.stop, "recovered_messages_count": count,
            "recovered_chunks_count": s.complete_chunks, "recovered_until_ns": last_ns}


def readable(log: str | Path, work: Path) -> tuple[Path, str]:
    """A log whose every part opens: ``log`` itself when whole, else a copy in ``work`` of its
    complete chunks (whole parts linked, damaged ones salvaged), and one line saying where
    the damaged file ends ("" when nothing was damaged)."""
    p = Path(log)
    parts = bagio.part_dirs(p) if p.is_dir() else []
    if p.is_file() and p.suffix == ".mcap":
        ok, why = _part_ok(p)
        if ok:
            return p, ""
        work.mkdir(parents=True, exist_ok=True)
        res = salvage_copy(p, work / p.stem, why)
        return work / p.stem, _ends_line(p, res)
    damaged = [q for q in parts if not _part_ok(q)[0]]
    if not damaged:
        return p, ""
    work.mkdir(parents=True, exist_ok=True)
    lines = []
    for q in parts:
        if q not in damaged:
            (work / q.name).symlink_to(q.resolve(), target_is_directory=True)
            continue
        mcap = next(iter(sorted(q.glob("*.mcap"))), None)
        if mcap is None:
            continue
        res = salvage_copy(mcap, work / q.name, _part_ok(q)[1])
        lines.append(_ends_line(mcap, res))
    return work, "; ".join(lines)


def _ends_line(mcap: Path, res: dict[str, Any]) -> str:
    return (f"{mcap}: {res['stopped_at']}; readable: {res['recovered_messages_count']} "
            f"message(s) in {res['recovered_chunks_count']} complete chunk(s), up to "
            f"log time {res['recovered_until_ns'] / 1e9:.3f} s")


def _add_channel(w: Any, s: Salvage, cid: int) -> Any:
    from rosbags.typesys import Stores, get_types_from_msg, get_typestore

    ch = s.channels[cid]
    schema = s.schemas[ch.schema_id]
    store = _store_for(s, schema.name, get_typestore, Stores, get_types_from_msg)
    return w.add_connection(ch.topic, schema.name, msgdef=schema.data.decode(),
                            rihs01=store.hash_rihs01(schema.name))


def _restore_metadata(w: Any, s: Salvage, data: bytes) -> None:
    """The config and calibration copy on /agrihil/metadata back into custom_data."""
    from rosbags.typesys import Stores, get_types_from_msg, get_typestore

    store = _store_for(s, "std_msgs/msg/String", get_typestore, Stores, get_types_from_msg)
    meta = json.loads(store.deserialize_cdr(data, "std_msgs/msg/String").data)
    for k, v in meta.items():
        w.set_custom_data(k, str(v))


def _store_for(s: Salvage, msgtype: str, get_typestore: Any, Stores: Any,
               get_types_from_msg: Any) -> Any:
    store = get_typestore(Stores.EMPTY)
    for sch in s.schemas.values():
        if sch.name == msgtype:
            store.register(get_types_from_msg(sch.data.decode(), sch.name))
            return store
    from agrihil.logging import rosmsgs

    return rosmsgs.typestore()


# --------------------------------------------------------------------------- report


OUTAGE_S = 1.0  # a device topic silent this long (and > 3 periods) makes the verdict not ok
# count_error kinds and diagnostic words that are the link's trouble, not the bytes'
LINK_KINDS = ("no reply", "timeout")
LINK_WORDS = ("no reply", "could not open", "no device", "link ", "no bytes", "not open",
              "reconnect", "silent", "no such", "permission denied", "unplugged")
LINK_VALUES = ("no_reply_count", "timeout_count", "reconnects")
DECODE_WORDS = ("error", "bad", "skipped", "dropped", "invalid", "truncated", "refused",
                "overflow", "lost", "checksum")


@dataclass
class TopicReport:
    topic: str
    msgtype: str
    count: int = 0
    first_ns: int | None = None
    last_ns: int | None = None
    times: array = field(default_factory=lambda: array("q"))

    def figures(self, log_end_ns: int | None = None) -> dict[str, Any]:
        """Count, rate and gaps longer than three periods — the silence after the topic's
        last message up to the log's end included (``to_end``)."""
        t = np.frombuffer(self.times, dtype=np.int64) if len(self.times) else np.zeros(0, np.int64)
        rate = period = None
        gaps: list[dict[str, Any]] = []
        if len(t) >= 2:
            dt = np.diff(t)
            span = (t[-1] - t[0]) / 1e9
            rate = (len(t) - 1) / span if span > 0 else None
            period = float(np.median(dt)) if len(dt) else None
            if period and period > 0 and self.msgtype not in APERIODIC:
                for i in np.nonzero(dt > 3 * period)[0][:20]:
                    gaps.append({"at_s": (int(t[i]) - int(t[0])) / 1e9,
                                 "length_s": float(dt[i]) / 1e9})
                tail = (log_end_ns or int(t[-1])) - int(t[-1])
                if tail > 3 * period:
                    gaps.append({"at_s": (int(t[-1]) - int(t[0])) / 1e9, "length_s": tail / 1e9,
                                 "to_end": True})
        return {"topic": self.topic, "type": self.msgtype, "count": self.count,
                "rate_hz": rate, "first_ns": self.first_ns, "last_ns": self.last_ns,
                "gaps": gaps}


@dataclass
class ErrorTally:
    """What the drivers' Diagnostics say went wrong, per device: decode errors (the bytes)
    apart from link errors (the wire: no reply, no port), each per field."""

    decode: dict[str, dict[str, str]] = field(default_factory=dict)
    link: dict[str, dict[str, str]] = field(default_factory=dict)
    last_status: dict[str, dict[str, str]] = field(default_factory=dict)
    per_field: dict[str, dict[str, int]] = field(default_factory=dict)
    link_msgs: dict[str, dict[str, int]] = field(default_factory=dict)
    _kind_total: dict[tuple[str, str], int] = field(default_factory=dict)

    def add(self, status: Any) -> None:
        vals = {kv.key: kv.value for kv in status.values}
        lvl = status.level if isinstance(status.level, int) else int.from_bytes(
            bytes(status.level), "little")
        name, msg = status.name, status.message
        if lvl >= 1 and "count" in vals and "field" in vals:
            # a driver's count_error line: "<kind> in <field>"; its count is the kind's total
            # over every field, so this field's share is the step since the kind's last line
            label = msg.split(":")[0]
            kind = label[: -len(" in " + vals["field"])] if label.endswith(
                " in " + vals["field"]) else label
            total = _as_int(vals["count"])
            if total is None:
                return
            prev = self._kind_total.get((name, kind), 0)
            self._kind_total[(name, kind)] = total
            fields = self.per_field.setdefault(name, {})
            fields[label] = fields.get(label, 0) + max(1, total - prev)
        elif lvl >= 1 and any(w in msg.lower() for w in LINK_WORDS):
            key = " ".join("N" if _as_int(w.rstrip("s,")) is not None else w for w in msg.split())
            seen = self.link_msgs.setdefault(name, {})
            seen[key] = seen.get(key, 0) + 1
            self.last_status[name] = vals
        else:
            self.last_status[name] = vals

    def finish(self) -> None:
        for name, vals in self.last_status.items():
            for k, v in vals.items():
                if v in ("0", "0.0"):
                    continue
                if k in LINK_VALUES:
                    self.link.setdefault(name, {})[k] = v
                elif any(w in k for w in DECODE_WORDS):
                    self.decode.setdefault(name, {})[k] = v
        for name, fields in self.per_field.items():
            for label, n in fields.items():
                kind = label.split(" in ")[0]
                (self.link if kind in LINK_KINDS else self.decode).setdefault(name, {})[label] = \
                    str(n)
        for name, msgs in self.link_msgs.items():
            for key, n in msgs.items():
                self.link.setdefault(name, {})[key] = f"{n} report(s)"

    def total(self, kind: str, device: str) -> int:
        """Errors of a device: the per-kind totals of its status line or the sum of its
        per-field counts, whichever saw more; for the link, plus its error reports."""
        vals = (self.decode if kind == "decode" else self.link).get(device, {})
        status = sum(_as_int(v) or 0 for k, v in vals.items()
                     if k.endswith("_count") or k == "reconnects")
        fields = sum(int(v) for k, v in vals.items() if " in " in k and v.isdigit())
        reports = sum(self.link_msgs.get(device, {}).values()) if kind == "link" else 0
        return max(status, fields) + reports


def _as_int(v: str) -> int | None:
    """A Diagnostic value as a count, None when it is no number ("nan" neither)."""
    try:
        return int(float(v))
    except (TypeError, ValueError, OverflowError):
        return None


def _configured_devices(meta: dict[str, str]) -> dict[str, str]:
    """Device name → driver, from the vehicle config the recording carries."""
    try:
        devices = json.loads(meta.get("agrihil.vehicle", "")).get("devices") or {}
    except (ValueError, AttributeError):
        return {}
    return {name: str((d or {}).get("driver", "")) for name, d in devices.items()}


def device_reports(devices: dict[str, str], topics: list[dict[str, Any]], start_ns: int | None,
                   errors: ErrorTally) -> list[dict[str, Any]]:
    """A verdict per configured device: its decoded topics (``/<device>/...`` but raw wire
    traffic, which holds the host's own commands too) must carry messages, with no outage."""
    out = []
    for name, driver in sorted(devices.items()):
        mine = [t for t in topics
                if t["topic"].startswith(f"/{name}/") and not t["topic"].endswith("/raw")]
        # one frame can be several topics (/ahrs/imu and its /ahrs/imu/mag): the busiest
        frames = max((t["count"] for t in mine), default=0)
        firsts = [t["first_ns"] for t in mine if t["first_ns"] is not None]
        lasts = [t["last_ns"] for t in mine if t["last_ns"] is not None]
        gaps = [(g["length_s"], g["at_s"] + (t["first_ns"] - start_ns) / 1e9, t["topic"])
                for t in mine for g in t["gaps"] if start_ns is not None]
        longest = max(gaps, default=None)
        if not frames:
            verdict = "no data"
        elif longest is not None and longest[0] >= OUTAGE_S:
            verdict = f"outage {longest[0]:.1f} s at {longest[1]:.1f} s ({longest[2]})"
        else:
            verdict = "ok"
        rel = (lambda ns: None if ns is None or start_ns is None else (ns - start_ns) / 1e9)
        out.append({
            "device": name, "driver": driver, "topics": [t["topic"] for t in mine],
            "frames_count": frames,
            "first_s": rel(min(firsts, default=None)), "last_s": rel(max(lasts, default=None)),
            "longest_gap_s": longest[0] if longest else 0.0,
            "decode_errors_count": errors.total("decode", name),
            "link_errors_count": errors.total("link", name),
            "verdict": verdict})
    return out


def inspect(path: str | Path) -> dict[str, Any]:
    """The whole report of a log as one JSON-able dict.

    ``status`` is ``ok`` (whole, every configured device delivered, nothing lost),
    ``incomplete`` (readable, but something of that is missing) or ``unreadable``."""
    from ruamel.yaml import YAML

    p = Path(path)
    bagio.log_sources(p)  # a path that is no log at all is the user's mistake: one line
    parts_report = []
    meta: dict[str, str] = {}
    if p.is_dir() and bagio.part_dirs(p):
        for part in bagio.part_dirs(p):
            ok, why = _part_ok(part)
            entry: dict[str, Any] = {"part": part.name, "whole": ok, "problem": "" if ok else why}
            meta_file = part / "metadata.yaml"
            if meta_file.exists():
                info = YAML(typ="safe").load(meta_file.read_text())["rosbag2_bagfile_information"]
                cd = info.get("custom_data") or {}
                meta = meta or dict(cd)
                entry["dropped"] = json.loads(cd.get("agrihil.dropped", "{}"))
                entry["stop_reason"] = cd.get("agrihil.stop_reason", "")
                entry["not_recorded"] = int(cd.get("agrihil.not_recorded", "0") or 0)
                if "agrihil.repaired" in cd:
                    entry["repaired"] = cd["agrihil.repaired"]
            parts_report.append(entry)
    elif p.suffix == ".mcap" or (p.is_dir() and list(p.glob("*.mcap"))):
        ok, why = _part_ok(p)
        parts_report.append({"part": p.name, "whole": ok, "problem": "" if ok else why})
    else:
        parts_report.append({"part": p.name, "whole": True, "problem": ""})

    topics: dict[str, TopicReport] = {}
    errors = ErrorTally()
    read_error = ""
    try:
        for m in _iter_salvaging(p):
            tr = topics.get(m.topic)
            if tr is None:
                tr = topics[m.topic] = TopicReport(m.topic, m.msgtype)
            tr.count += 1
            tr.first_ns = m.log_ns if tr.first_ns is None else tr.first_ns
            tr.last_ns = m.log_ns
            tr.times.append(m.log_ns)
            if m.msgtype == "diagnostic_msgs/msg/DiagnosticArray":
                for st in m.msg.status:
                    errors.add(st)
            elif m.topic == METADATA_TOPIC and not meta and m.msg is not None:
                meta = dict(json.loads(m.msg.data))
    except Exception as exc:  # report what could be read, and say where it stopped
        read_error = f"{type(exc).__name__}: {exc}"
    errors.finish()

    firsts = [t.first_ns for t in topics.values() if t.first_ns is not None]
    lasts = [t.last_ns for t in topics.values() if t.last_ns is not None]
    start, end = (min(firsts), max(lasts)) if firsts else (None, None)
    topic_figs = [topics[k].figures(end) for k in sorted(topics)]
    devices = device_reports(_configured_devices(meta), topic_figs, start, errors)
    count = sum(t.count for t in topics.values())
    status, verdict = _verdict(parts_report, devices, read_error, count)
    return {
        "log": str(p), "status": status, "verdict": verdict, "parts": parts_report,
        "start_ns": start, "end_ns": end,
        "duration_s": (end - start) / 1e9 if firsts else 0.0,
        "message_count": count,
        "topics": topic_figs,
        "devices": devices,
        "decode_errors": errors.decode,
        "link_errors": errors.link,
    }


def _verdict(parts: list[dict[str, Any]], devices: list[dict[str, Any]], read_error: str,
             count: int) -> tuple[str, str]:
    """(status, one line): everything that keeps the log from being whole, worst first."""
    broken = [e for e in parts if not e["whole"]]
    if not count and (read_error or broken):
        why = read_error or "; ".join(f"{e['part']}: {e['problem']}" for e in broken)
        return "unreadable", f"unreadable: {why}"
    problems = []
    if read_error:
        problems.append(f"unreadable after some messages: {read_error}")
    if broken:
        problems.append("incomplete: " + ", ".join(f"{e['part']} ({e['problem']})" for e in broken)
                        + "; run `agrihil info LOG --repair`")
    for e in parts:
        if e.get("stop_reason") not in (None, "", "stopped"):
            problems.append(f"recording cut short in {e['part']}: {e['stop_reason']}; "
                            f"{e.get('not_recorded', 0)} message(s) not recorded")
    dropped = sum(sum(e.get("dropped", {}).values()) for e in parts)
    if dropped:
        problems.append(f"the recorder dropped {dropped} message(s) (see parts[].dropped)")
    silent = [d["device"] for d in devices if d["verdict"] == "no data"]
    if silent:
        problems.append("no data from " + ", ".join(silent))
    outages = [f"{d['device']} {d['verdict']}" for d in devices
               if d["verdict"].startswith("outage")]
    if outages:
        problems.append(", ".join(outages))
    if not problems:
        return "ok", "ok"
    return "incomplete", "; ".join(problems)


def _iter_salvaging(p: Path) -> Any:
    """Messages of every readable part; a part without summary is read from its chunks."""
    from agrihil.logging import rosmsgs

    keep = ("diagnostic_msgs/msg/DiagnosticArray", "std_msgs/msg/String")

    def decoded(topic: str, msgtype: str) -> bool:
        return msgtype == keep[0] or (topic == METADATA_TOPIC and msgtype == keep[1])

    for group in bagio.log_sources(p):
        src = group[0]
        if src.suffix == ".mcap" and not _part_ok(src)[0]:
            s = Salvage()
            for batch in walk_mcap(src, s):
                for cid, ts, data in sorted(batch, key=lambda m: m[1]):
                    ch = s.channels[cid]
                    msgtype = s.schemas[ch.schema_id].name
                    msg = rosmsgs.deserialize(data, msgtype) if decoded(ch.topic, msgtype) else None
                    yield bagio.BagMessage(ch.topic, msgtype, ts, msg)
            continue
        with bagio.open_any(group) as reader:
            for conn, ts, data in reader.messages():
                msg = (reader.deserialize(data, conn.msgtype)
                       if decoded(conn.topic, conn.msgtype) else None)
                yield bagio.BagMessage(conn.topic, conn.msgtype, ts, msg)
