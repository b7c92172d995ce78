"""Scheduler, publish/subscribe bus and components: the graph every part of the stack runs in.

Two schedulers share one interface:

- ``LockstepScheduler``: single-threaded on a ``SimClock``. Events are ordered by time, then
  by a sequence number taken when they were scheduled, so a run is a pure function of its
  inputs and seed. Time jumps from event to event: faster than real time.
- ``LiveScheduler``: the same event loop on the ``WallClock``; other threads (blocking
  transport reads) hand work in with ``call_soon``, which is thread-safe. Handlers always run
  on the scheduler's own thread, so components never need locks.

The bus delivers through the scheduler (``call_soon``): publishing never re-enters a
handler, delivery order is deterministic, and a slow subscriber cannot stall a publisher's
thread.

Two lanes: an event in the *background* lane (``background=True``; a subscription can ask
for it) runs only once no ordinary event is due, so work no command waits for (the ground
plane a camera frame also feeds, which the row detector reads one frame late anyway) runs
after the frame's chain to the drives, not before it. The order stays a pure function of
the events: ordinary before background at one instant, time first otherwise. Nothing
preempts a running handler, so a long background handler still delays what arrives while
it runs. A handler that raises is counted and reported as one line naming the component;
it does not stop the run (``strict=True`` re-raises, for tests that want to see it).

Written here rather than on asyncio because lockstep needs a virtual clock with a stable
tie-break order and no event-loop policy, and live mode needs thread hand-off from blocking
pyserial reads; both are a few dozen lines on ``heapq``.
"""

from __future__ import annotations

import fnmatch
import heapq
import itertools
import logging
import threading
import zlib
from abc import ABC, abstractmethod
from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, Literal

import numpy as np

from agrihil.clock import NS_PER_S, Clock, SimClock, WallClock, to_ns
from agrihil.messages import Diagnostic, DiagnosticLevel

log = logging.getLogger("agrihil")

Mode = Literal["lockstep", "live"]
DIAGNOSTICS_TOPIC = "/diagnostics"
_PRUNE_MIN = 64  # a component's timers / rate-limited lines before done ones are dropped
BEHIND_NS = 100_000_000  # live: an event run later than this after it was due is counted


class Handle:
    """A scheduled call; ``cancel()`` stops it (and, for a periodic timer, all later ones)."""

    __slots__ = ("when_ns", "seq", "fn", "args", "period_ns", "cancelled", "owner")

    def __init__(
        self, when_ns: int, seq: int, fn: Callable[..., Any], args: tuple[Any, ...],
        period_ns: int | None = None, owner: str = "",
    ) -> None:
        self.when_ns = when_ns
        self.seq = seq
        self.fn = fn
        self.args = args
        self.period_ns = period_ns
        self.cancelled = False
        self.owner = owner

    def cancel(self) -> None:
        self.cancelled = True


@dataclass(frozen=True, slots=True)
class HandlerError:
    when_ns: int
    owner: str
    error: BaseException


class Scheduler(ABC):
    """Calls functions at times on a clock."""

    mode: Mode

    def __init__(self, clock: Clock, strict: bool = False) -> None:
        self.clock = clock
        self.strict = strict
        self.errors: list[HandlerError] = []
        self.error_count = 0
        # (when_ns, seq, handle): tuples compare in C, and seq is unique, so the handle itself
        # is never compared and equal times keep their scheduling order (a Handle.__lt__ in
        # Python cost a demo 13 s of its 60)
        self._heap: list[tuple[int, int, Handle]] = []
        self._later: list[tuple[int, int, Handle]] = []  # the background lane, same order
        self._seq = itertools.count()
        self._stop = False

    # -- scheduling ------------------------------------------------------------------
    def call_at(self, t_ns: int, fn: Callable[..., Any], *args: Any, owner: str = "",
                background: bool = False) -> Handle:
        """``fn(*args)`` at ``t_ns``; ``background``: only once no ordinary event is due."""
        h = Handle(int(t_ns), next(self._seq), fn, args, owner=owner)
        self._push(h, self._later if background else self._heap)
        return h

    def call_later(self, delay_ns: int, fn: Callable[..., Any], *args: Any, owner: str = "") -> Handle:
        return self.call_at(self.clock.now_ns() + max(0, int(delay_ns)), fn, *args, owner=owner)

    def call_soon(self, fn: Callable[..., Any], *args: Any, owner: str = "",
                  background: bool = False) -> Handle:
        return self.call_at(self.clock.now_ns(), fn, *args, owner=owner, background=background)

    def call_every(
        self, period_ns: int, fn: Callable[..., Any], *args: Any,
        first_ns: int | None = None, owner: str = "",
    ) -> Handle:
        """Fixed-rate timer: the k-th call is due at first + k·period, so it never drifts."""
        if period_ns <= 0:
            raise ValueError(f"timer period must be positive, got {period_ns} ns")
        start = self.clock.now_ns() + period_ns if first_ns is None else int(first_ns)
        h = Handle(start, next(self._seq), fn, args, period_ns=int(period_ns), owner=owner)
        self._push(h)
        return h

    def request_stop(self) -> None:
        self._stop = True
        self._wake()

    @abstractmethod
    def run(self, until_ns: int | None = None) -> None:
        """Run events until ``until_ns`` (inclusive) or ``request_stop()``."""

    # -- internals -------------------------------------------------------------------
    def _push(self, h: Handle, lane: list[tuple[int, int, Handle]] | None = None) -> None:
        heapq.heappush(self._heap if lane is None else lane, (h.when_ns, h.seq, h))

    def _lane(self, now_ns: int) -> list[tuple[int, int, Handle]]:
        """The lane whose head runs next: the background head only when it is due before
        the ordinary head is (both counted from ``now_ns``: anything overdue is due now)."""
        heap, later = self._heap, self._later
        if later and (not heap or max(later[0][0], now_ns) < max(heap[0][0], now_ns)):
            return later
        return heap

    def _wake(self) -> None:
        pass

    def _dispatch(self, h: Handle) -> None:
        if h.period_ns is not None:
            self._reschedule(h)
        try:
            h.fn(*h.args)
        except Exception as exc:  # a handler's bug must not stop the vehicle's other parts
            self.error_count += 1
            if len(self.errors) < 1000:
                self.errors.append(HandlerError(h.when_ns, h.owner, exc))
            if self.strict:
                raise
            log.error("%s: handler %s failed: %s", h.owner or "runtime",
                      getattr(h.fn, "__qualname__", h.fn), exc,
                      exc_info=log.isEnabledFor(logging.DEBUG))

    def _reschedule(self, h: Handle) -> None:
        # a periodic timer reuses its one handle, so the caller's cancel() reaches every
        # later occurrence; it was popped before dispatch, so re-pushing keeps the heap valid
        assert h.period_ns is not None
        h.when_ns += h.period_ns
        h.seq = next(self._seq)
        self._push(h)


class LockstepScheduler(Scheduler):
    """Deterministic single-threaded event loop on a ``SimClock``."""

    mode: Mode = "lockstep"

    def __init__(self, clock: SimClock | None = None, strict: bool = False) -> None:
        super().__init__(clock or SimClock(), strict)
        self.sim_clock: SimClock = self.clock  # type: ignore[assignment]

    def run(self, until_ns: int | None = None) -> None:
        self._stop = False
        heap, later = self._heap, self._later
        while (heap or later) and not self._stop:
            lane = self._lane(self.sim_clock.now_ns()) if later else heap
            if until_ns is not None and lane[0][0] > until_ns:
                break
            h = heapq.heappop(lane)[2]
            if h.cancelled:
                continue
            if h.when_ns > self.sim_clock.now_ns():
                self.sim_clock.advance_to(h.when_ns)
            self._dispatch(h)
        if until_ns is not None and not self._stop and until_ns > self.sim_clock.now_ns():
            self.sim_clock.advance_to(until_ns)

    def pending(self) -> int:
        return sum(1 for _, _, h in self._heap + self._later if not h.cancelled)


class LiveScheduler(Scheduler):
    """The same event loop on the wall clock; ``call_soon`` may be called from any thread."""

    mode: Mode = "live"

    def __init__(self, clock: WallClock | None = None, strict: bool = False) -> None:
        super().__init__(clock or WallClock(), strict)
        self._cv = threading.Condition()
        self.late_count = 0  # periods a fixed-rate timer skipped
        # events run more than BEHIND_NS after they were due, by owner: a starved process
        # (a loaded machine, a simulator heavier than its CPU share) falls behind visibly
        self.behind: Counter[str] = Counter()
        self.behind_max_ns = 0
        self.dispatched: Counter[str] = Counter()  # events run, by owner
        self._behind_said_ns: int | None = None

    def _push(self, h: Handle, lane: list[tuple[int, int, Handle]] | None = None) -> None:
        with self._cv:
            heapq.heappush(self._heap if lane is None else lane, (h.when_ns, h.seq, h))
            self._cv.notify()

    def _wake(self) -> None:
        with self._cv:
            self._cv.notify_all()

    def shift_clock(self, t_ns: int) -> None:
        """Make the clock read ``t_ns`` now; events already scheduled keep their distance."""
        assert isinstance(self.clock, WallClock)
        with self._cv:
            delta = self.clock.set_now(t_ns)
            for _, _, h in self._heap + self._later:
                h.when_ns += delta
            # a uniform shift keeps the heaps ordered (in place: run() holds no copy)
            self._heap[:] = [(h.when_ns, seq, h) for _, seq, h in self._heap]
            self._later[:] = [(h.when_ns, seq, h) for _, seq, h in self._later]

    def _reschedule(self, h: Handle) -> None:
        assert h.period_ns is not None
        now = self.clock.now_ns()
        if now - h.when_ns > h.period_ns:  # fell behind by more than a period: skip, count it
            self.late_count += 1
            missed = (now - h.when_ns) // h.period_ns
            h.when_ns += int(missed) * h.period_ns
        super()._reschedule(h)

    def run(self, until_ns: int | None = None) -> None:
        """Every event due up to ``until_ns`` (inclusive), as in lockstep, and none due later:
        behind the wall clock, a backlog of later events no longer stretches the run for ever
        (the next ``run`` starts with it)."""
        self._stop = False
        while not self._stop:
            with self._cv:
                h = self._next_due(until_ns)
            if h is not None:
                self._note_lag(h)
                self._dispatch(h)
            elif until_ns is not None and self.clock.now_ns() >= until_ns:
                return

    def _note_lag(self, h: Handle) -> None:
        owner = h.owner or "runtime"
        self.dispatched[owner] += 1
        lag = self.clock.now_ns() - h.when_ns
        if lag <= BEHIND_NS:
            return
        self.behind[owner] += 1
        self.behind_max_ns = max(self.behind_max_ns, lag)
        now = self.clock.now_ns()
        if self._behind_said_ns is None or now - self._behind_said_ns >= 5 * NS_PER_S:
            self._behind_said_ns = now
            log.warning("runtime: %s ran %.0f ms behind the wall clock (%d events over %.0f ms "
                        "late so far, worst %.0f ms)", h.owner or "an event", lag / 1e6,
                        sum(self.behind.values()), BEHIND_NS / 1e6, self.behind_max_ns / 1e6)

    def _next_due(self, until_ns: int | None) -> Handle | None:
        """Pop the next due event, or wait (bounded) and return None."""
        now = self.clock.now_ns()
        for heap in (self._heap, self._later):
            while heap and heap[0][2].cancelled:
                heapq.heappop(heap)
        deadline = until_ns if until_ns is not None else now + NS_PER_S
        lane = self._lane(now)
        if lane and lane[0][0] <= min(now, deadline):
            return heapq.heappop(lane)[2]
        for heap in (self._heap, self._later):
            if heap:
                deadline = min(deadline, heap[0][0])
        if deadline > now and not self._stop:
            self._cv.wait(timeout=(deadline - now) / NS_PER_S)
        return None


class Bus:
    """Publish/subscribe by topic. Patterns use shell globs: ``/front_lidar/*``, ``*``."""

    def __init__(self, scheduler: Scheduler) -> None:
        self._scheduler = scheduler
        self._exact: dict[str, list[tuple[Callable[[Any], None], str, bool]]] = {}
        self._patterns: list[tuple[str, Callable[[str, Any], None], str]] = []
        self._lock = threading.Lock()
        self.counts: Counter[str] = Counter()
        self.types: dict[str, type] = {}

    def subscribe(self, topic: str, handler: Callable[[Any], None], owner: str = "",
                  background: bool = False) -> None:
        """Deliver every message on exactly ``topic`` to ``handler(msg)`` (``background``:
        in the scheduler's background lane)."""
        with self._lock:
            self._exact.setdefault(topic, []).append((handler, owner, background))

    def subscribe_pattern(
        self, pattern: str, handler: Callable[[str, Any], None], owner: str = ""
    ) -> None:
        """Deliver every message on a topic matching ``pattern`` to ``handler(topic, msg)``."""
        with self._lock:
            self._patterns.append((pattern, handler, owner))

    def unsubscribe(self, handler: Callable[..., None]) -> None:
        with self._lock:
            for subs in self._exact.values():
                subs[:] = [s for s in subs if s[0] != handler]
            self._patterns = [p for p in self._patterns if p[1] != handler]

    def publish(self, topic: str, msg: Any) -> None:
        with self._lock:
            self.counts[topic] += 1
            self.types.setdefault(topic, type(msg))
            exact = list(self._exact.get(topic, ()))
            patterns = [(h, o) for p, h, o in self._patterns if fnmatch.fnmatchcase(topic, p)]
        call = self._scheduler.call_soon
        for handler, owner, background in exact:
            call(handler, msg, owner=owner, background=background)
        for handler, owner in patterns:
            call(handler, topic, msg, owner=owner)


class Component:
    """A part of the graph with a name, ``start``/``stop`` and message handlers.

    Subclasses override ``on_start`` (subscribe, start timers) and ``on_stop``. All waiting
    goes through ``every``/``after`` on the runtime's clock, never ``time.sleep``.
    """

    def __init__(self, name: str) -> None:
        self.name = name
        self.rt: Runtime | None = None
        self._timers: list[Handle] = []
        self._prune_at = _PRUNE_MIN
        self._said: dict[str, int] = {}
        self._said_prune_at = _PRUNE_MIN

    # -- lifecycle -------------------------------------------------------------------
    def start(self, rt: Runtime) -> None:
        self.rt = rt
        self.on_start()

    def stop(self) -> None:
        for t in self._timers:
            t.cancel()
        self._timers.clear()
        self.on_stop()

    def on_start(self) -> None:
        pass

    def on_stop(self) -> None:
        pass

    # -- helpers ---------------------------------------------------------------------
    @property
    def runtime(self) -> Runtime:
        if self.rt is None:
            raise RuntimeError(f"{self.name}: component used before start()")
        return self.rt

    def now_ns(self) -> int:
        return self.runtime.clock.now_ns()

    def publish(self, topic: str, msg: Any) -> None:
        self.runtime.bus.publish(topic, msg)

    def subscribe(self, topic: str, handler: Callable[[Any], None],
                  background: bool = False) -> None:
        self.runtime.bus.subscribe(topic, handler, owner=self.name, background=background)

    def every(self, period_s: float, fn: Callable[..., Any], *args: Any) -> Handle:
        h = self.runtime.scheduler.call_every(to_ns(period_s), fn, *args, owner=self.name)
        self._timers.append(h)
        return h

    def after(self, delay_s: float, fn: Callable[..., Any], *args: Any) -> Handle:
        h = self.runtime.scheduler.call_later(to_ns(delay_s), fn, *args, owner=self.name)
        self._timers.append(h)
        if len(self._timers) > self._prune_at:  # a driver re-arming a timeout per read
            now = self.now_ns()
            self._timers = [t for t in self._timers if not t.cancelled
                            and (t.period_ns is not None or t.when_ns >= now)]
            self._prune_at = max(_PRUNE_MIN, 2 * len(self._timers))
        return h

    def report(self, level: DiagnosticLevel, message: str, **values: Any) -> None:
        """Publish a Diagnostic and log it as one line, at most once per 5 s per message."""
        now = self.now_ns()
        self.publish(DIAGNOSTICS_TOPIC, Diagnostic(
            now, self.name, level, message,
            tuple((k, str(v)) for k, v in sorted(values.items())),
        ))
        if level >= DiagnosticLevel.WARN:
            last = self._said.get(message)
            if last is None or now - last >= 5 * NS_PER_S:
                if len(self._said) >= self._said_prune_at:  # forget lines whose 5 s are over
                    self._said = {m: t for m, t in self._said.items() if now - t < 5 * NS_PER_S}
                    self._said_prune_at = max(_PRUNE_MIN, 2 * len(self._said))
                self._said[message] = now
                log.log(logging.ERROR if level >= DiagnosticLevel.ERROR else logging.WARNING,
                        "%s: %s", self.name, message)


class Runtime:
    """One graph: a clock, its scheduler, a bus, and the components wired onto them."""

    def __init__(self, mode: Mode = "lockstep", *, seed: int = 0, strict: bool = False,
                 start_ns: int = 0, live_start_ns: int | None = None) -> None:
        self.mode: Mode = mode
        self.seed = seed
        if mode == "lockstep":
            self.scheduler: Scheduler = LockstepScheduler(SimClock(start_ns), strict)
        elif mode == "live":  # live_start_ns: what the clock reads when the graph starts
            self.scheduler = LiveScheduler(WallClock(live_start_ns), strict)
        else:
            raise ValueError(f"runtime mode must be 'lockstep' or 'live', got {mode!r}")
        self.clock: Clock = self.scheduler.clock
        self.bus = Bus(self.scheduler)
        self.components: list[Component] = []
        self._threads: list[threading.Thread] = []
        self._started = False
        self._live_start_ns = live_start_ns if mode == "live" else None

    def add(self, component: Component) -> Component:
        if any(c.name == component.name for c in self.components):
            raise ValueError(f"two components named {component.name!r}")
        self.components.append(component)
        if self._started:
            component.start(self)
        return component

    def rng(self, name: str) -> np.random.Generator:
        """A random generator owned by ``name``, derived from the run's seed alone."""
        return np.random.default_rng([self.seed, zlib.crc32(name.encode())])

    def spawn(self, target: Callable[[], None], name: str) -> threading.Thread:
        """A daemon thread for blocking I/O (live mode only); it hands results in via call_soon."""
        if self.mode != "live":
            raise RuntimeError(f"{name}: blocking threads are not allowed in lockstep mode")
        t = threading.Thread(target=target, name=name, daemon=True)
        self._threads.append(t)
        t.start()
        return t

    def start(self) -> None:
        if not self._started:
            self._started = True
            if self._live_start_ns is not None:  # a simulator's field time 0 at its start,
                self.scheduler.shift_clock(self._live_start_ns)  # however long the build took
                self._live_start_ns = None
            for c in list(self.components):
                c.start(self)

    def run_for(self, seconds_: float) -> None:
        self.start()
        self.scheduler.run(self.clock.now_ns() + to_ns(seconds_))

    def run_until(self, t_ns: int) -> None:
        self.start()
        self.scheduler.run(t_ns)

    def stop(self) -> None:
        if not self._started:
            return
        self._started = False
        for c in reversed(self.components):
            try:
                c.stop()
            except Exception as exc:
                log.error("%s: stop failed: %s", c.name, exc)
        self.scheduler.request_stop()
        for t in self._threads:
            t.join(timeout=2.0)

    def __enter__(self) -> Runtime:
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop()
