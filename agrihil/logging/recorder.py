"""The recorder: every message on the bus into a rosbag2 recording in MCAP storage.

Layout of a recording directory (``agrihil record --out DIR``)::

    DIR/part_000/part_000.mcap  DIR/part_000/metadata.yaml
    DIR/part_001/...            (a new part when the size or duration limit is reached)

Each part is a complete rosbag2 bag that ros2 bag, Foxglove, Lichtblick, rerun and
``rosbags.highlevel.AnyReader`` open on its own; parts follow each other with no gap (the
message that crosses the limit is the first of the next part). ``agrihil info DIR`` and
``agrihil replay DIR`` read the parts in order.

Writing is done with ``rosbags.rosbag2.Writer`` (MCAP storage plugin). Chunk compression is
rosbags' own: ``CompressionMode.STORAGE`` makes its MCAP writer compress every chunk with zstd
(the rosbag2 "storage" mode), at level 1 instead of rosbags' fixed 3 (twice as fast; see
benchmarks/bench_logging.py); the ``mcap`` library is used only to read damaged files back
(``agrihil.logging.integrity``). rosbags closes a chunk at 1 MiB; to bound what a crash can
lose at low data rates the recorder also closes the pending chunk after ``chunk_interval_s``
and flushes the file (``storage.close_chunk()``, the writer's own method), so a crash loses at
most the last second.

Config and calibration go into the rosbag2 metadata (``custom_data``) and, because a crash
leaves no metadata.yaml, also as a JSON ``std_msgs/String`` on ``/agrihil/metadata`` at the
start of every part; ``info --repair`` puts them back.

A full disk stops the recording the way the disk floor does. rosbags writes through a
buffered file, which hides how far a failed write got, so each part's file is swapped for
:class:`_DiskFile` (unbuffered, every write whole or an ``OSError``; only chunk and index
records reach it, so that costs a few system calls per chunk). On ``ENOSPC`` (or any other
write error) the file is cut back to the end of the last complete chunk, a reserve file
(``.index-reserve``, ``index_reserve_mb``) held since the start is deleted, the summary and
metadata.yaml are written into the room that frees, and the part stays a valid bag with its
index; the stop reason and the number of messages not recorded go into its metadata.

Live mode: the bus handler only puts the message reference on a bounded queue (by count and
by bytes); a writer thread converts, serialises and writes. When the queue is full the
message is dropped, counted by topic, and a WARN Diagnostic says so every second — never
silently. Lockstep mode writes synchronously in the handler, so a run is byte-for-byte
reproducible.
"""

from __future__ import annotations

import errno
import io
import json
import logging as pylog
import os
import queue
import shutil
import threading
from collections import Counter, defaultdict
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from agrihil.clock import NS_PER_S
from agrihil.config import redact_secrets
from agrihil.logging import rosmsgs
from agrihil.messages import CanFrame, DiagnosticLevel, RawChunk
from agrihil.runtime import Component

log = pylog.getLogger("agrihil.logging")

METADATA_TOPIC = "/agrihil/metadata"
TF_STATIC_TOPIC = "/tf_static"
MB = 1024 * 1024


@dataclass
class WriterOptions:
    compression: str = "zstd"  # none | zstd  (rosbags' MCAP writer offers zstd chunks only)
    split_size_mb: float | None = 1024.0
    split_duration_s: float | None = None
    chunk_interval_s: float = 1.0
    zstd_level: int = 1  # rosbags uses zstd's default 3; 1 is ~2x faster at a similar ratio
    disk_floor_mb: float = 512.0
    # held free for the summary of a part cut by a full disk: its chunk index is ~200 B a
    # chunk (a 1 GB part of 1 MiB chunks, or an hour of 1 s chunks, needs well under 1 MiB)
    index_reserve_mb: float = 1.0
    color_format: str = "raw"  # raw | jpeg | png for RgbdFrame colour
    depth_encoding: str = "32FC1"  # 32FC1 (exact) | 16UC1 (mm)

    @classmethod
    def from_config(cls, rec: Any) -> WriterOptions:
        comp = rec.compression
        if comp == "lz4":
            log.warning("recording: lz4 chunks are not written by rosbags; using zstd")
            comp = "zstd"
        return cls(compression=comp, split_size_mb=rec.split_size_mb,
                   split_duration_s=rec.split_duration_s, disk_floor_mb=rec.disk_floor_mb)


class DiskFull(Exception):
    """Free space fell under the floor, or a write failed (ENOSPC); recording has stopped."""


class _DiskFile:
    """An unbuffered file for rosbags' MCAP writer: a write lands whole or raises OSError, so
    after a failed write the file's good end is known (a buffered file may have put part of
    it, or of an earlier write, on the disk)."""

    def __init__(self, path: Path) -> None:
        self._f = open(path, "r+b", buffering=0)  # noqa: SIM115 - owned by the writer
        self._pos = self._f.seek(0, os.SEEK_END)

    def write(self, data: bytes | memoryview) -> int:
        mv = memoryview(data).cast("B")
        while mv:
            n = self._f.write(mv)
            if not n:
                raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
            self._pos += n
            mv = mv[n:]
        return len(data)

    def tell(self) -> int:
        return self._pos

    def flush(self) -> None:
        pass  # nothing is buffered here

    def truncate(self, size: int) -> None:
        self._f.truncate(size)
        self._f.seek(size)
        self._pos = size

    def close(self) -> None:
        self._f.close()


class BagWriter:
    """A recording directory of rosbag2 MCAP parts, written with rosbags.

    ``write(topic, msgtype, log_ns, data)`` takes CDR bytes. Not thread-safe: one writer
    thread (or the lockstep handler) owns it.
    """

    def __init__(self, out_dir: str | Path, options: WriterOptions | None = None,
                 metadata: dict[str, str] | None = None,
                 free_bytes: Callable[[Path], int] | None = None) -> None:
        self.dir = Path(out_dir)
        self.opt = options or WriterOptions()
        self.metadata = dict(metadata or {})
        self._free = free_bytes or (lambda p: shutil.disk_usage(p).free)
        try:
            self.dir.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            from agrihil.errors import UserError

            raise UserError(f"{self.dir}: cannot make the recording directory "
                            f"({exc.strerror or exc})") from exc
        if any(self.dir.glob("part_*")):
            from agrihil.errors import UserError

            raise UserError(f"{self.dir} already holds a recording; choose a new --out")
        self.parts: list[Path] = []
        self.msgdefs: dict[str, str] = {}  # topic -> msgtype, to re-add in every part
        self._writer: Any = None
        self._conns: dict[tuple[str, str], Any] = {}
        self._part_start_ns: int | None = None
        self._chunk_first_ns: int | None = None
        self._bytes_in_part = 0
        self._since_disk_check = 0
        self._disk_checked_ns = -(2**62)
        self.closed = False
        self.stop_reason = ""
        self.counts: Counter[str] = Counter()
        self.bytes_written = 0
        self.failed = False  # a stop (floor or write error) left the part to be closed
        self.lost = 0  # messages handed to write() that are not in the file
        self._good_end = 0  # file offset after the last complete chunk and its index
        self._good_chunks = 0
        self._reserve = self.dir / ".index-reserve"

    # -- parts -----------------------------------------------------------------------
    def _hold_reserve(self) -> None:
        if self.opt.index_reserve_mb <= 0 or self._reserve.exists():
            return
        with open(self._reserve, "wb") as f:
            size = int(self.opt.index_reserve_mb * MB)
            try:
                os.posix_fallocate(f.fileno(), 0, size)
            except OSError as exc:
                if exc.errno != errno.EOPNOTSUPP and exc.errno != errno.EINVAL:
                    raise
                f.write(bytes(size))

    def _release_reserve(self) -> None:
        self._reserve.unlink(missing_ok=True)

    def _open_part(self, first_ns: int) -> None:
        from rosbags.rosbag2 import CompressionFormat, CompressionMode, StoragePlugin, Writer

        self._hold_reserve()
        path = self.dir / f"part_{len(self.parts):03d}"
        w = Writer(path, version=9, storage_plugin=StoragePlugin.MCAP)
        if self.opt.compression == "zstd":
            w.set_compression(CompressionMode.STORAGE, CompressionFormat.ZSTD)
        stored = {k: redact_secrets(v) for k, v in self.metadata.items()}  # no passwords
        for k, v in stored.items():
            w.set_custom_data(k, v)
        w.set_custom_data("agrihil.part", str(len(self.parts)))
        w.open()
        w.storage.bio.close()
        w.storage.bio = _DiskFile(w.storage.path)
        if self.opt.compression == "zstd" and self.opt.zstd_level != 3:
            # the level is not a rosbags option: swap its chunk compressor for the same zstd
            # module at our level (the chunks stay ordinary zstd frames)
            from functools import partial

            from rosbags.rosbag2.storage_mcap import zstd

            w.storage.compressor = partial(zstd.compress, level=self.opt.zstd_level)
        self._writer, self._conns = w, {}
        self.parts.append(path)
        self._part_start_ns, self._bytes_in_part, self._chunk_first_ns = first_ns, 0, None
        self._good_end, self._good_chunks = w.storage.bio.tell(), 0
        meta = json.dumps({**stored, "agrihil.part": str(len(self.parts) - 1)},
                          sort_keys=True)
        self._write_now(METADATA_TOPIC, "std_msgs/msg/String", first_ns,
                        rosmsgs.serialize(rosmsgs.string_msg(meta), "std_msgs/msg/String"))

    def _close_part(self) -> None:
        if self._writer is not None:
            self._writer.close()
            self._writer = None

    def _needs_split(self, log_ns: int) -> bool:
        o = self.opt
        if o.split_size_mb is not None and self._bytes_in_part >= o.split_size_mb * MB:
            return True
        return (o.split_duration_s is not None and self._part_start_ns is not None
                and log_ns - self._part_start_ns >= o.split_duration_s * NS_PER_S)

    # -- writing ---------------------------------------------------------------------
    def write(self, topic: str, msgtype: str, log_ns: int, data: bytes) -> None:
        if self.closed or self.failed:
            self.lost += 1
            return
        try:
            if self._writer is None:
                self._open_part(log_ns)
            elif self._needs_split(log_ns):
                self._close_part()
                self._open_part(log_ns)
            self._write_now(topic, msgtype, log_ns, data)
        except OSError as exc:
            self._write_failed(exc)
        self._since_disk_check += len(data)
        # statvfs costs microseconds; every 4 MB or every second of log time is plenty
        if self._since_disk_check >= 4 * MB or log_ns - self._disk_checked_ns >= NS_PER_S:
            self._since_disk_check, self._disk_checked_ns = 0, log_ns
            self._check_disk()

    def _write_now(self, topic: str, msgtype: str, log_ns: int, data: bytes) -> None:
        key = (topic, msgtype)
        conn = self._conns.get(key)
        if conn is None:
            conn = self._writer.add_connection(topic, msgtype, typestore=rosmsgs.typestore())
            self._conns[key] = conn
        self._writer.write(conn, log_ns, data)
        n = len(data) + 30  # + MCAP message record header
        self._bytes_in_part += n
        self.bytes_written += n
        self.counts[topic] += 1
        if self._chunk_first_ns is None:
            self._chunk_first_ns = log_ns
        elif log_ns - self._chunk_first_ns >= self.opt.chunk_interval_s * NS_PER_S:
            self.flush()
        self._mark_good()

    def _mark_good(self) -> None:
        """Remember where the file ends after each complete chunk (rosbags also closes one
        by itself at 1 MiB)."""
        st = self._writer.storage
        if len(st.chunks) != self._good_chunks:
            self._good_end, self._good_chunks = st.bio.tell(), len(st.chunks)

    def flush(self) -> None:
        """Close the pending MCAP chunk and push it to the disk (crash safety)."""
        if self.closed or self.failed:
            return
        st = getattr(self._writer, "storage", None)
        try:
            if st is not None and st.chunk.bio.tell():
                st.close_chunk()
                st.bio.flush()
                self._mark_good()
        except OSError as exc:
            self._write_failed(exc)
        self._chunk_first_ns = None

    def _check_disk(self) -> None:
        free = self._free(self.dir)
        if free < self.opt.disk_floor_mb * MB:
            self.stop_reason = (f"free disk space {free / MB:.0f} MB fell under the floor of "
                                f"{self.opt.disk_floor_mb:.0f} MB")
            self.failed = True  # the pending chunk is still whole: close() keeps it
            raise DiskFull(self.stop_reason)

    def _write_failed(self, exc: OSError) -> None:
        """A write error (a full disk): cut the file back to its last complete chunk, so that
        close() has the room for the summary, and stop."""
        self._cut_back(exc)
        raise DiskFull(self.stop_reason) from exc

    def _cut_back(self, exc: OSError) -> None:
        if not self.stop_reason:
            what = "disk full" if exc.errno in (errno.ENOSPC, errno.EDQUOT) else "write failed"
            self.stop_reason = f"{what} ({exc.strerror or exc}) in {self.dir}"
        self.failed = True
        st = getattr(self._writer, "storage", None)
        if st is not None:
            self.lost += sum(len(m) for m in st.chunk.msgs.values())
            st.chunks[self._good_chunks:] = []
            st.chunk = type(st.chunk)(2**63 - 1, 0, io.BytesIO(), defaultdict(list))
            st.bio.truncate(self._good_end)

    def close(self, extra_metadata: dict[str, str] | None = None) -> None:
        """Finish the part (summary, index, metadata.yaml). After a write error, a second
        failure leaves the file cut at its last complete chunk (``info --repair`` opens it)."""
        if self.closed:
            return
        self.closed = True
        self._release_reserve()
        if self._writer is not None and extra_metadata:
            for k, v in extra_metadata.items():
                self._writer.set_custom_data(k, redact_secrets(v))
        try:
            try:
                self._close_part()
            except OSError as exc:  # the last chunk did not fit: close without it
                if self._writer.storage is None:
                    raise  # the bag is whole; metadata.yaml did not fit
                self._cut_back(exc)
                self._close_part()
        except OSError as exc:
            st = self._writer.storage
            if st is not None:  # the summary did not fit: back to the last complete chunk
                st.bio.truncate(self._good_end)
                st.bio.close()
            self._writer = None
            self.stop_reason = (self.stop_reason or "write failed") + (
                f"; no room left for the index ({exc.strerror or exc}): run `agrihil info "
                f"{self.dir} --repair` once there is space")


# --------------------------------------------------------------------------- recorder


def _nbytes(msg: Any) -> int:
    """Rough size of a message, for the queue's byte budget."""
    n = 200
    for name in ("rgb", "depth", "ranges", "points", "data"):
        v = getattr(msg, name, None)
        if isinstance(v, np.ndarray):
            n += v.nbytes
        elif isinstance(v, (bytes, bytearray)):
            n += len(v)
    return n


@dataclass
class RecorderStats:
    received: Counter[str] = field(default_factory=Counter)
    written: Counter[str] = field(default_factory=Counter)
    dropped: Counter[str] = field(default_factory=Counter)
    unencodable: Counter[str] = field(default_factory=Counter)
    errors: Counter[str] = field(default_factory=Counter)
    after_stop: Counter[str] = field(default_factory=Counter)  # refused once recording stopped


class Recorder(Component):
    """Subscribes to every topic (``pattern``) and writes it to a recording directory."""

    def __init__(self, out_dir: str | Path, *, name: str = "recorder", pattern: str = "*",
                 options: WriterOptions | None = None, metadata: dict[str, str] | None = None,
                 vehicle: Any = None, raw: bool = True, queue_size: int = 10_000,
                 queue_bytes_max: int = 512 * MB, writer: BagWriter | None = None,
                 on_stop_recording: Callable[[str], None] | None = None,
                 accept: Callable[[str, Any], bool] | None = None) -> None:
        super().__init__(name)
        self.accept = accept  # optional filter (replay drops the devices' warm-up output)
        meta = dict(metadata or {})
        if vehicle is not None:
            meta.setdefault("agrihil.vehicle", vehicle.model_dump_json())
        self.writer = writer or BagWriter(out_dir, options, meta)
        self.opt = self.writer.opt
        self.pattern = pattern
        self.vehicle = vehicle
        self.raw = raw
        self.stats = RecorderStats()
        self._q: queue.Queue[Any] = queue.Queue(maxsize=queue_size)
        self._q_bytes = 0
        self._q_bytes_max = queue_bytes_max
        self._lock = threading.Lock()
        self._thread: threading.Thread | None = None
        self._reported_drops = 0
        self.stopped_reason = ""
        self._said_stop = False
        self._on_stop_recording = on_stop_recording

    # -- lifecycle -------------------------------------------------------------------
    def on_start(self) -> None:
        # where the run began on the stack clock: a raw replay starts its runtime here
        self.writer.metadata.setdefault("agrihil.start_ns", str(self.now_ns()))
        self.runtime.bus.subscribe_pattern(self.pattern, self._on_msg, owner=self.name)
        if self.vehicle is not None:
            tf = rosmsgs.mounts_tf(self.vehicle, self.now_ns())
            self._write_encoded(TF_STATIC_TOPIC, "tf2_msgs/msg/TFMessage", self.now_ns(),
                                rosmsgs.serialize(tf, "tf2_msgs/msg/TFMessage"))
        if self.runtime.mode == "live":
            self._thread = threading.Thread(target=self._drain, name=f"{self.name}-writer",
                                            daemon=True)
            self._thread.start()
        self.every(1.0, self._report)

    def on_stop(self) -> None:
        self.runtime.bus.unsubscribe(self._on_msg)
        if self._thread is not None:
            try:  # a writer thread that is gone must not hang the stop on a full queue
                self._q.put(None, timeout=10.0)
            except queue.Full:
                log.error("%s: writer thread does not drain its queue; closing anyway", self.name)
            self._thread.join(timeout=60.0)
        self._report(final=True)
        self._close()

    def _close(self) -> None:
        """Close the recording; the metadata says why it ended and what it could not keep."""
        self.writer.close({
            "agrihil.dropped": json.dumps(dict(self.stats.dropped), sort_keys=True),
            "agrihil.stop_reason": self.stopped_reason or "stopped",
            "agrihil.not_recorded": str(self.writer.lost + self._q.qsize())})

    # -- bus side --------------------------------------------------------------------
    def _on_msg(self, topic: str, msg: Any) -> None:
        if self.writer.closed or self.writer.failed:
            self.stats.after_stop[topic] += 1
            return
        if not self.raw and isinstance(msg, (RawChunk, CanFrame)) and topic.endswith("/raw"):
            return
        if self.accept is not None and not self.accept(topic, msg):
            return
        self.stats.received[topic] += 1
        log_ns = self.now_ns()
        if self._thread is None:  # lockstep: synchronous, deterministic
            self._write_msg(topic, msg, log_ns)
            return
        size = _nbytes(msg)
        with self._lock:
            over = self._q_bytes + size > self._q_bytes_max
            if not over:
                self._q_bytes += size
        if over:
            self.stats.dropped[topic] += 1
            return
        try:
            self._q.put_nowait((topic, msg, log_ns, size))
        except queue.Full:
            with self._lock:
                self._q_bytes -= size
            self.stats.dropped[topic] += 1

    # -- writer side -----------------------------------------------------------------
    def _drain(self) -> None:
        while True:
            item = self._q.get()
            if item is None:
                return
            if item == "flush":
                try:
                    self.writer.flush()
                except DiskFull as exc:
                    self._stopped(exc)
                continue
            topic, msg, log_ns, size = item
            try:
                self._write_msg(topic, msg, log_ns)
            except Exception as exc:  # the thread must live on, or on_stop waits for it
                self._count_error(topic, exc)
            finally:
                with self._lock:
                    self._q_bytes -= size

    def _write_msg(self, topic: str, msg: Any, log_ns: int) -> None:
        try:
            encoded = rosmsgs.encode(msg, color_format=self.opt.color_format,
                                     depth_encoding=self.opt.depth_encoding)
        except KeyError:
            if not self.stats.unencodable[topic]:
                log.warning("%s: %s has no ROS mapping; not recorded", topic, type(msg).__name__)
            self.stats.unencodable[topic] += 1
            return
        except Exception as exc:  # a malformed message must not stop the recording
            self._count_error(topic, exc)
            return
        for suffix, msgtype, ros in encoded:
            try:
                data = rosmsgs.serialize(ros, msgtype)
            except Exception as exc:
                self._count_error(topic, exc)
                continue
            self._write_encoded(topic + suffix, msgtype, log_ns, data)
        self.stats.written[topic] += 1

    def _write_encoded(self, topic: str, msgtype: str, log_ns: int, data: bytes) -> None:
        try:
            self.writer.write(topic, msgtype, log_ns, data)
        except DiskFull as exc:
            self._stopped(exc)

    def _stopped(self, exc: DiskFull) -> None:
        self.stopped_reason = str(exc)
        self._close()  # at once: the index goes on the disk while there is room
        self.stopped_reason = self.writer.stop_reason  # _report says it, once
        if self._on_stop_recording is not None:
            self._on_stop_recording(self.stopped_reason)

    def not_recorded(self) -> int:
        """Messages handed to the recorder that are not in the file (a stop cut them off)."""
        return self.writer.lost + self.stats.after_stop.total() + self._q.qsize()

    def _count_error(self, topic: str, exc: Exception) -> None:
        if not self.stats.errors[topic]:
            log.warning("%s: %s could not be recorded: %s", self.name, topic, exc)
        self.stats.errors[topic] += 1

    # -- reporting -------------------------------------------------------------------
    def _report(self, final: bool = False) -> None:
        if self.rt is None:
            return
        if self._thread is not None and not final:
            # a quiet bus leaves data in the pending chunk; push it to disk once a second
            try:
                self._q.put_nowait("flush")
            except queue.Full:
                pass
        dropped = self.stats.dropped.total()
        values = {f"dropped_{t.strip('/').replace('/', '_')}_count": n
                  for t, n in sorted(self.stats.dropped.items())}
        values.update(queue_depth_count=self._q.qsize(), dropped_count=dropped,
                      written_count=self.stats.written.total(),
                      not_recorded_count=self.not_recorded())
        if self.stopped_reason:
            if not self._said_stop:  # once: a stopped recorder has nothing new to say
                self._said_stop = True
                self.report(DiagnosticLevel.ERROR, f"recording stopped: {self.stopped_reason}",
                            **values)
        elif dropped > self._reported_drops:
            new = dropped - self._reported_drops
            self._reported_drops = dropped
            self.report(DiagnosticLevel.WARN,
                        f"disk cannot keep up: dropped {new} message(s) in the last second",
                        **values)
        elif not final:
            self.report(DiagnosticLevel.OK, "recording", **values)

    def summary(self) -> dict[str, Any]:
        return {
            "parts": [str(p) for p in self.writer.parts],
            "received": dict(self.stats.received), "written": dict(self.stats.written),
            "dropped": dict(self.stats.dropped), "unencodable": dict(self.stats.unencodable),
            "errors": dict(self.stats.errors), "stopped_reason": self.stopped_reason,
            "bytes_written": self.writer.bytes_written, "not_recorded": self.not_recorded(),
        }
