"""Replay a log into the stack through the device emulators: ``agrihil replay``.

Each device of the plan (:mod:`agrihil.logging.bag_import`) gets a driver — the unmodified
class from the registry — and a device end on an in-memory wire (``mem://replay-<device>``):

- **raw** (our recordings): :class:`RawPlayback` writes the recorded device-to-host chunks
  back onto the wire at their recorded times, byte for byte, and ignores what the driver
  sends. The runtime starts at the recorded run's start (``agrihil.start_ns``), so the driver
  sees the same bytes at the same instants and decodes the same messages;
- **decoded** (a bag from anyone): the device's emulator (Hokuyo SCIP, Xsens Xbus, NMEA GNSS;
  a camera's source-fed camera) is fed by a :class:`ReplaySource` of the bag's messages, so the
  bytes on the wire are the device's own protocol and the driver decodes them as from the
  real device. Each device is started at a time that puts its sampling instants on the bag's
  stamps (``boot = first stamp − N periods − the device's own sampling lead``), so every bag
  sample is taken exactly once.

Everything the stack publishes is recorded with the :class:`~agrihil.logging.recorder.Recorder`
into ``OUT/replay.mcap``; ``OUT/summary.json`` holds the figures. The run is lockstep (a
``SimClock``), so it is deterministic; ``--speed X`` only paces it against the wall clock.
"""

from __future__ import annotations

import json
import math
import shutil
import time as _wall  # wall-clock reads for the speed-up figure only, never for ordering
from collections import Counter
from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from agrihil.clock import NS_PER_S, WallClock, to_ns
from agrihil.config import DriverType
from agrihil.errors import UserError
from agrihil.figures import Figures
from agrihil.logging import bag_import, integrity
from agrihil.logging.recorder import Recorder, WriterOptions
from agrihil.messages import LeaderEstimate, RawChunk, RowEstimate
from agrihil.runtime import Component, Runtime

LEAD_IN_S = 1.0  # the drivers' start-up handshakes finish well within this
TAIL_S = 0.5


class ReplaySource:
    """The bag's samples for one device, each handed out once, to the request nearest in time.

    ``sample(t)`` returns the not-yet-used sample closest to ``t`` within half a period;
    samples that fell behind without ever being closest are counted in ``skipped``.
    """

    def __init__(self, samples: Iterable[Any], period_ns: int, lead_ns: int = 0) -> None:
        self._it: Iterator[Any] = iter(samples)  # streamed: a long bag is never all in memory
        self._next: Any | None = next(self._it, None)
        self.tol = max(1, period_ns // 2)
        self.lead_ns = lead_ns  # the device samples this long before the bag's stamp
        self.used = 0
        self.skipped = 0

    def _advance(self) -> Any:
        cur, self._next = self._next, next(self._it, None)
        return cur

    def sample(self, t_ns: int) -> Any | None:
        t = t_ns + self.lead_ns
        while self._next is not None and self._next.stamp_ns < t - self.tol:
            self._advance()
            self.skipped += 1
        if self._next is not None and abs(self._next.stamp_ns - t) <= self.tol:
            self.used += 1
            return self._advance()
        return None

    @property
    def exhausted(self) -> bool:
        return self._next is None


class RawPlayback(Component):
    """The device end of one wire, playing recorded device-to-host chunks back byte for byte."""

    def __init__(self, name: str, url: str, chunks: Iterable[RawChunk]) -> None:
        super().__init__(f"{name}/playback")
        from agrihil.drivers.transport import Link

        self.device_name = name
        self.link = Link(url, name, "device", record=False)
        self._chunks = (c for c in chunks if c.from_device)  # streamed, one scheduled at a time
        self.sent = 0

    def on_start(self) -> None:
        self.link.open(self, lambda data, recv_ns: None)  # the driver's commands: not answered
        self._schedule_next()

    def _schedule_next(self) -> None:
        c = next(self._chunks, None)
        if c is not None:
            self.runtime.scheduler.call_at(max(self.now_ns(), c.stamp_ns), self._send, c.data,
                                           owner=self.name)

    def _send(self, data: bytes) -> None:
        if self.link.write(data):
            self.sent += 1
        self._schedule_next()

    def on_stop(self) -> None:
        self.link.close()


class RecordedTopics(Component):
    """Decoded messages of some topics of a recording, published again at their recorded
    times: what no wire can replay (``/odom``, which ``Drive`` made from the CAN drives'
    states; recorded CAN traffic is not replayed)."""

    def __init__(self, log: str | Path, topics: list[str]) -> None:
        super().__init__("replay/recorded_topics")
        self.log, self.topics = log, topics
        self.sent = 0
        self._it: Iterator[Any] | None = None

    def on_start(self) -> None:
        from agrihil.logging import bagio, rosmsgs

        self._it = ((m.topic, rosmsgs.decode(m.msgtype, m.msg, m.log_ns), m.log_ns)
                    for m in bagio.iter_messages(self.log, self.topics))
        self._schedule_next()

    def _schedule_next(self) -> None:
        nxt = next(self._it, None) if self._it is not None else None
        if nxt is not None:
            topic, msg, t = nxt
            self.runtime.scheduler.call_at(max(self.now_ns(), t), self._send, topic, msg,
                                           owner=self.name)

    def _send(self, topic: str, msg: Any) -> None:
        self.publish(topic, msg)
        self.sent += 1
        self._schedule_next()


def sampling_lead_ns(feed: bag_import.DeviceFeed) -> int:
    """How long before a message's stamp the device's emulator asks its source for it.

    A Hokuyo is sampled at the start of its sweep, and its LaserScan is stamped at the first
    requested step, ``first_step`` steps later."""
    if feed.device.driver == DriverType.HOKUYO:
        from agrihil.drivers.hokuyo import scip

        p = scip.MODELS[feed.device.options.get("model", "URG-04LX")]
        first = feed.device.options.get("first_step", p.amin)
        return to_ns(first * p.scan_time_s / p.ares)
    return 0


class Pacer(Component):
    """Holds a lockstep run to ``speed`` × real time (never faster), checked every 20 ms."""

    def __init__(self, speed: float) -> None:
        super().__init__("replay/pacer")
        self.speed = speed

    def on_start(self) -> None:
        self.sim0, self.wall0 = self.now_ns(), WallClock().now_ns()
        self.every(0.02, self._pace)

    def _pace(self) -> None:
        due = self.wall0 + (self.now_ns() - self.sim0) / self.speed
        WallClock.sleep_ns(int(due - WallClock().now_ns()))


class Window:
    """Which outputs of a re-encoded device belong to the bag: an emulator streams from boot
    (empty scans before the first sample) and repeats its last sample after the end; those
    are not the bag's data and are left out of replay.mcap, counted by topic."""

    def __init__(self, feeds: dict[str, bag_import.DeviceFeed]) -> None:
        self.spans: dict[str, tuple[int, int]] = {}
        for name, f in feeds.items():
            if f.mode == "decoded" and f.count:
                tol = f.period_ns // 2
                self.spans[f"/{name}/"] = (f.first_ns - tol - sampling_lead_ns(f),
                                           f.last_ns + tol)
        self.outside: Counter[str] = Counter()

    def __call__(self, topic: str, msg: Any) -> bool:
        stamp = getattr(msg, "stamp_ns", None)
        if stamp is None or topic.endswith("/raw"):
            return True
        for prefix, (lo, hi) in self.spans.items():
            if topic.startswith(prefix):
                if lo <= stamp <= hi:
                    return True
                self.outside[topic] += 1
                return False
        return True


class Outputs(Component):
    """Counts what the stack publishes and summarises the pipelines' outputs."""

    def __init__(self) -> None:
        super().__init__("replay/outputs")
        self.counts: Counter[str] = Counter()
        self.rows: dict[str, list[float]] = {}
        self.rows_valid: Counter[str] = Counter()
        self.leader_seen = 0
        self.leader_total = 0

    def on_start(self) -> None:
        self.runtime.bus.subscribe_pattern("*", self._on, owner=self.name)

    def _on(self, topic: str, msg: Any) -> None:
        self.counts[topic] += 1
        if isinstance(msg, RowEstimate):
            if msg.valid:
                self.rows_valid[topic] += 1
                self.rows.setdefault(topic, []).append(abs(msg.lateral_offset_m))
        elif isinstance(msg, LeaderEstimate):
            self.leader_total += 1
            self.leader_seen += int(msg.detected)

    def pipeline_summary(self) -> dict[str, Any]:
        out: dict[str, Any] = {}
        for topic, n in self.rows_valid.items():
            offs = sorted(self.rows.get(topic, []))
            out[topic] = {"valid_count": n,
                          "valid_pct": 100.0 * n / max(1, self.counts[topic]),
                          "abs_lateral_offset_p50_m": offs[len(offs) // 2] if offs else None}
        if self.leader_total:
            out["/leader"] = {"detected_pct": 100.0 * self.leader_seen / self.leader_total}
        return out


class Progress(Component):
    """A rich progress bar over the log's time span, with the speed-up so far."""

    def __init__(self, start_ns: int, end_ns: int) -> None:
        super().__init__("replay/progress")
        self.start_ns, self.end_ns = start_ns, end_ns
        self.bar: Any = None

    def on_start(self) -> None:
        from rich.progress import BarColumn, Progress as Bar, TextColumn, TimeElapsedColumn

        self.bar = Bar(TextColumn("replay"), BarColumn(),
                       TextColumn("{task.completed:.1f}/{task.total:.1f} s"),
                       TextColumn("×{task.fields[speed]:.1f}"), TimeElapsedColumn())
        self.task = self.bar.add_task("replay", total=(self.end_ns - self.start_ns) / NS_PER_S,
                                      speed=0.0)
        self.bar.start()
        self.wall0 = _wall.monotonic()
        self.every(0.1, self._tick)

    def _tick(self) -> None:
        done = (self.now_ns() - self.start_ns) / NS_PER_S
        wall = max(1e-9, _wall.monotonic() - self.wall0)
        self.bar.update(self.task, completed=done, speed=done / wall)

    def on_stop(self) -> None:
        if self.bar is not None:
            self._tick()
            self.bar.stop()


def _add_device(rt: Runtime, feed: bag_import.DeviceFeed, sources: dict[str, Any]) -> list[Any]:
    from agrihil.drivers.registry import build_driver, build_emulator

    url = f"mem://replay-{feed.name}"
    dev = feed.device.model_copy(update={"url": url})
    comps: list[Any] = []
    if feed.mode == "raw":
        from agrihil.drivers.stream import replay_url

        comps.append(RawPlayback(feed.name, url, feed.open()))
        # the driver dates each message at its first byte from the recorded wire's byte time
        raw_dev = dev.model_copy(update={"url": replay_url(url, feed.device.url)})
        comps.append(build_driver(feed.name, raw_dev))
    elif feed.device.driver in bag_import.CAMERAS:
        # a camera has no wire to stand behind: its source-fed camera publishes the frames
        src = ReplaySource(feed.open(), feed.period_ns)
        sources[feed.name] = src
        comps.append(build_emulator(feed.name, dev, src))
    else:
        src = ReplaySource(feed.open(), feed.period_ns, sampling_lead_ns(feed))
        sources[feed.name] = src
        comps.append(build_emulator(feed.name, dev, src))
        comps.append(build_driver(feed.name, dev))
    return comps


@dataclass
class ReplayGraph:
    """A lockstep runtime with every device of a plan wired to its driver, booting on time."""

    plan: bag_import.ReplayPlan
    rt: Runtime
    start_ns: int
    end_ns: int
    window: Window
    sources: dict[str, Any] = field(default_factory=dict)
    missing: dict[str, str] = field(default_factory=dict)


def build_graph(p: bag_import.ReplayPlan, *, seed: int = 0) -> ReplayGraph:
    """Devices and drivers of ``p`` in a new lockstep Runtime (recorder not included)."""
    # when does each device boot? raw: with the recorded run; decoded: on the bag's grid
    boots: dict[str, int] = {}
    for name, f in p.feeds.items():
        if f.mode == "raw":
            boots[name] = p.start_ns
        else:
            per = max(1, f.period_ns)
            lead = sampling_lead_ns(f)
            n = math.ceil(LEAD_IN_S * NS_PER_S / per)
            # time starts at 0 (a lockstep recording's first stamps are near it): fewer whole
            # periods of lead-in then, so the sampling stays on the bag's grid
            n = max(0, min(n, (f.first_ns - lead) // per))
            boots[name] = max(0, f.first_ns - n * per - lead)
    start = min(boots.values())
    # a raw replay ends where the recording ended (later, the driver would time out and
    # start again, which the recorded run never did); decoded feeds get a short tail
    end = max([f.last_ns + (0 if f.mode == "raw" else to_ns(TAIL_S))
               for f in p.feeds.values() if f.count] or [start])
    rt = Runtime("lockstep", seed=seed, start_ns=start)
    g = ReplayGraph(p, rt, start, end, Window(p.feeds))
    for name, f in sorted(p.feeds.items()):
        try:
            comps = _add_device(rt, f, g.sources)
        except UserError as exc:  # e.g. a driver that is not in this build yet
            g.missing[name] = str(exc)
            continue
        for c in comps:
            rt.scheduler.call_at(boots[name], rt.add, c, owner="replay")
    return g


def replay(log: str | Path, out: str | Path, *, mapping: dict[str, str] | None = None,
           vehicle: Any = None, speed: float | None = None,
           pipeline: Callable[[Any], list[Component]] | None = None,
           progress: bool = False, seed: int = 0, reencode: bool = False) -> dict[str, Any]:
    """Replay ``log``; writes OUT/replay.mcap and OUT/summary.json and returns the summary.

    ``pipeline``: builds the components to run on the replayed drivers for the replay's
    vehicle (``agrihil.stack.pipeline_factory``); replay runs whatever graph it is given.

    ``reencode``: feed the emulators from the decoded topics even where raw traffic exists
    (checks the codecs end to end on a recording of ours)."""
    out = Path(out)
    if (out / "replay.mcap").exists():
        raise UserError(f"{out}/replay.mcap exists already; choose another --out")
    salvaged = out / ".salvaged-input"
    shutil.rmtree(salvaged, ignore_errors=True)
    try:  # a truncated or corrupt log: replay what is readable, and say where it ends
        readable_log, damage = integrity.readable(log, salvaged)
        p = plan_or_fail(readable_log, mapping, vehicle, prefer_raw=not reencode)
        s = _replay_plan(p, log, out, speed, pipeline, progress, seed)
    finally:
        shutil.rmtree(salvaged, ignore_errors=True)
    s["input_damaged"] = damage
    if damage:
        (out / "summary.json").write_text(json.dumps(s, indent=2, default=str) + "\n")
    return s


def _replay_plan(p: bag_import.ReplayPlan, log: str | Path, out: Path, speed: float | None,
                 pipeline: Callable[[Any], list[Component]] | None, progress: bool,
                 seed: int) -> dict[str, Any]:
    out.mkdir(parents=True, exist_ok=True)
    g = build_graph(p, seed=seed)
    rt = g.rt
    tmp = out / ".replay-tmp"
    if tmp.exists():
        shutil.rmtree(tmp)
    rec = Recorder(tmp, options=WriterOptions(split_size_mb=None, disk_floor_mb=0),
                   accept=g.window, vehicle=p.vehicle,
                   metadata={"agrihil.replay_of": str(Path(log).resolve()),
                             "agrihil.start_ns": str(g.start_ns)})
    outputs = Outputs()
    rt.add(rec)
    rt.add(outputs)
    pipeline_names: set[str] = set()
    if pipeline is not None:
        for c in pipeline(p.vehicle):
            rt.add(c)
            pipeline_names.add(c.name)
    if speed is not None:
        rt.add(Pacer(speed))
    if progress:
        rt.add(Progress(g.start_ns, g.end_ns))
    wall0 = _wall.monotonic()
    try:
        rt.run_until(g.end_ns)
    finally:
        rt.stop()
    wall = _wall.monotonic() - wall0
    part = tmp / "part_000" / "part_000.mcap"
    shutil.move(str(part), out / "replay.mcap")
    shutil.rmtree(tmp)
    return _summary(p, out, log, outputs, g.sources, g.missing, wall,
                    (g.end_ns - g.start_ns) / NS_PER_S, speed, rt.scheduler.error_count, g.window,
                    pipeline_names)


def plan_or_fail(log: str | Path, mapping: dict[str, str] | None, vehicle: Any,
                 prefer_raw: bool = True) -> bag_import.ReplayPlan:
    p = bag_import.plan(log, mapping=mapping, vehicle=vehicle, prefer_raw=prefer_raw)
    if not p.feeds:
        raise UserError(f"{log}: nothing to replay — no topic maps to a device "
                        f"(topics of replayable types: {', '.join(p.unmapped) or 'none'})")
    return p


def _summary(p: bag_import.ReplayPlan, out: Path, log: Any, outputs: Outputs,
             sources: dict[str, Any], missing: dict[str, str], wall: float, span_s: float,
             speed: float | None, handler_errors: int, window: Window,
             pipeline_names: set[str] | None = None) -> dict[str, Any]:
    report = integrity.inspect(out / "replay.mcap")
    # what a pipeline dropped (a scan without a pose, a clock sample rejected) is the
    # pipeline's figure, not a device's decode error
    drops = {n: v for n, v in report["decode_errors"].items()
             if n in (pipeline_names or set()) or n.endswith(" clock")}
    decode_errors = {n: v for n, v in report["decode_errors"].items() if n not in drops}
    n_err = _total(decode_errors)
    fig = Figures("replay", inputs={
        "log": str(log), "mapping": p.mapping,
        "modes": {n: f.mode for n, f in p.feeds.items()}, "speed": speed or "max"})
    fig.add("wall_time_s", round(wall, 3))
    fig.add("log_duration_s", round(span_s, 3))
    fig.add("speed_up_x", round(span_s / wall, 2) if wall > 0 else None)
    fig.add("input_messages_count", p.input_count)
    fig.add("output_messages_count", sum(outputs.counts.values()))
    fig.add("decode_errors_count", n_err)
    fig.add("pipeline_dropped_count", _total(drops))
    fig.add("handler_errors_count", handler_errors)
    fig.add("unmapped_topics_count", len(p.unmapped))
    for name in p.feeds:  # a column for every replayed device, raw or decoded
        fig.add("output_messages_count", sum(t["count"] for t in report["topics"]
                                             if t["topic"].startswith(f"/{name}/")), method=name)
        fig.add("decode_errors_count", sum(int(float(v)) for v in decode_errors.get(name, {})
                                           .values() if _is_number(v)), method=name)
    for name, src in sources.items():
        fig.add("samples_used_count", src.used, method=name)
        fig.add("samples_skipped_count", src.skipped, method=name)
    d = fig.to_dict()
    d["topics"] = {t["topic"]: {"count": t["count"], "rate_hz": t["rate_hz"]}
                   for t in report["topics"]}
    d["decode_errors"] = decode_errors
    d["pipeline_drops"] = drops
    d["pipeline_outputs"] = outputs.pipeline_summary()
    d["unmapped_topics"] = p.unmapped
    d["outside_bag_span"] = dict(window.outside)
    d["devices_not_replayed"] = missing
    (out / "summary.json").write_text(json.dumps(d, indent=2, default=str) + "\n")
    return d


def _total(counts: dict[str, dict[str, str]]) -> int:
    return sum(int(float(v)) for vals in counts.values() for v in vals.values() if _is_number(v))


def _is_number(v: str) -> bool:
    try:
        float(v)
    except (TypeError, ValueError):
        return False
    return True
