import threading
import time

import numpy as np
import pytest

from agrihil.clock import NS_PER_MS, NS_PER_S, SimClock, WallClock
from agrihil.messages import Diagnostic, ImuSample, message_digest
from agrihil.runtime import Component, LockstepScheduler, Runtime


def test_lockstep_orders_by_time_then_sequence():
    s = LockstepScheduler()
    out = []
    s.call_at(20, out.append, "c")
    s.call_at(10, out.append, "a")
    s.call_at(10, out.append, "b")  # same time: scheduling order decides
    s.call_at(30, out.append, "late")
    s.run(until_ns=25)
    assert out == ["a", "b", "c"]
    assert s.clock.now_ns() == 25
    s.run(until_ns=40)
    assert out[-1] == "late"


def test_periodic_timer_is_fixed_rate_and_cancellable():
    s = LockstepScheduler()
    times = []
    h = s.call_every(10 * NS_PER_MS, lambda: times.append(s.clock.now_ns()))
    s.run(until_ns=55 * NS_PER_MS)
    assert times == [k * 10 * NS_PER_MS for k in range(1, 6)]
    h.cancel()
    s.run(until_ns=200 * NS_PER_MS)
    assert len(times) == 5


def test_handler_error_is_counted_not_fatal():
    s = LockstepScheduler()
    out = []
    s.call_at(1, lambda: 1 / 0, owner="broken")
    s.call_at(2, out.append, "still running")
    s.run(until_ns=10)
    assert out == ["still running"]
    assert s.error_count == 1 and s.errors[0].owner == "broken"
    strict = LockstepScheduler(strict=True)
    strict.call_at(1, lambda: 1 / 0)
    with pytest.raises(ZeroDivisionError):
        strict.run(until_ns=10)


def test_sim_clock_never_goes_back():
    c = SimClock(100)
    with pytest.raises(ValueError):
        c.advance_to(50)


class NoisyImu(Component):
    """Publishes at 100 Hz with random jitter from the runtime's seeded generator."""

    def on_start(self):
        self.rng = self.runtime.rng(self.name)
        self.every(0.01, self.tick)

    def tick(self):
        jitter_s = float(self.rng.uniform(0, 0.004))
        self.after(jitter_s, self.emit)

    def emit(self):
        g = tuple(float(v) for v in self.rng.normal(0, 0.01, 3))
        t = self.now_ns()
        self.publish(f"/{self.name}/imu", ImuSample(t, t, self.name, angular_velocity=g))


class Averager(Component):
    def __init__(self, name, topics):
        super().__init__(name)
        self.topics = topics
        self.acc = np.zeros(3)

    def on_start(self):
        for t in self.topics:
            self.subscribe(t, self.on_imu)

    def on_imu(self, msg):
        self.acc = 0.9 * self.acc + 0.1 * np.asarray(msg.angular_velocity)
        t = self.now_ns()
        self.publish("/fusion/rate", ImuSample(t, msg.recv_ns, "base_link",
                                               angular_velocity=tuple(self.acc.tolist())))
        if abs(self.acc[2]) > 0.004:
            self.report(1, "rate high", z=f"{self.acc[2]:.4f}")


def _run_graph(seed: int) -> list[tuple[int, str, str]]:
    rt = Runtime("lockstep", seed=seed, strict=True)
    seen: list[tuple[int, str, str]] = []
    rt.bus.subscribe_pattern("*", lambda topic, m: seen.append(
        (rt.clock.now_ns(), topic, message_digest(m))))
    rt.add(NoisyImu("imu_a"))
    rt.add(NoisyImu("imu_b"))
    rt.add(Averager("avg", ["/imu_a/imu", "/imu_b/imu"]))
    rt.run_for(2.0)
    rt.stop()
    return seen


def test_lockstep_run_is_deterministic():
    first, second = _run_graph(seed=7), _run_graph(seed=7)
    assert len(first) > 600  # 2 s × 2 × 100 Hz sensors plus the averager's outputs
    assert first == second  # every message, its topic and its delivery time
    assert _run_graph(seed=8) != first  # and the seed really drives it


class Counter(Component):
    def __init__(self, name):
        super().__init__(name)
        self.ticks = 0
        self.got: list[int] = []

    def on_start(self):
        self.subscribe("/ping", lambda m: self.got.append(m.stamp_ns))
        self.every(0.02, self.tick)

    def tick(self):
        self.ticks += 1


def test_live_scheduler_runs_on_the_wall_clock():
    rt = Runtime("live")
    c = rt.add(Counter("counter"))
    wall = WallClock()
    rt.start()

    def other_thread():  # blocking I/O threads hand work in through the bus
        for i in range(5):
            rt.bus.publish("/ping", Diagnostic(i, "t", 0, "ping"))

    threading.Thread(target=other_thread).start()
    t0 = wall.now_ns()
    rt.run_for(0.3)
    elapsed = (wall.now_ns() - t0) / NS_PER_S
    rt.stop()
    assert 0.28 <= elapsed < 0.6
    assert 11 <= c.ticks <= 16  # 0.3 s at 50 Hz
    assert c.got == [0, 1, 2, 3, 4]


def test_spawn_is_refused_in_lockstep():
    rt = Runtime("lockstep")
    with pytest.raises(RuntimeError, match="lockstep"):
        rt.spawn(lambda: None, "reader")


class Hog(Component):
    """A 50 Hz timer whose handler takes 150 ms: the process cannot keep up."""

    def __init__(self):
        super().__init__("hog")
        self.ticks = 0

    def on_start(self):
        self.every(0.02, self.tick)

    def tick(self):
        self.ticks += 1
        time.sleep(0.15)
        if self.ticks >= 20:  # 3 s: where a run that ignores its end would stop
            self.runtime.scheduler.request_stop()


def test_a_live_run_behind_the_wall_clock_ends_on_time_and_counts_its_late_events(caplog):
    rt = Runtime("live", live_start_ns=0)
    hog = rt.add(Hog())
    time.sleep(0.2)  # a build that takes its time
    rt.start()
    assert rt.clock.now_ns() < NS_PER_S // 10  # field time starts at 0 like a lockstep run
    t0 = WallClock().now_ns()
    rt.run_for(0.5)
    elapsed = (WallClock().now_ns() - t0) / NS_PER_S
    rt.stop()
    # the events due by 0.5 s, the last of them run late; not the 3 s of the whole backlog
    assert elapsed < 1.0 and hog.ticks <= 6
    sched = rt.scheduler
    assert sched.behind["hog"] >= 2 and sched.behind_max_ns > 100_000_000
    assert sched.dispatched["hog"] == hog.ticks
    assert "behind the wall clock" in caplog.text


@pytest.mark.parametrize("mode", ["lockstep", "live"])
def test_a_background_subscriber_runs_after_the_chain_its_message_also_starts(mode):
    """A frame feeds a slow background handler (queued first, as fusion's ground plane is)
    and a detector whose estimate becomes a command: the command goes out first, and the
    background handler still runs before anything due later."""
    rt = Runtime(mode, strict=True)
    out: list[str] = []

    def detector(frame: str) -> None:
        out.append("detector")
        rt.bus.publish("/rows", frame)

    rt.bus.subscribe("/frame", lambda m: out.append("background"), background=True)
    rt.bus.subscribe("/frame", detector)
    rt.bus.subscribe("/rows", lambda m: rt.bus.publish("/command", m))
    rt.bus.subscribe("/command", lambda m: out.append("command"))
    start = rt.clock.now_ns()
    rt.scheduler.call_at(start + NS_PER_MS, rt.bus.publish, "/frame", "f1")
    rt.scheduler.call_at(start + 30 * NS_PER_MS, out.append, "next tick")
    rt.run_until(start + 60 * NS_PER_MS)
    rt.stop()
    assert out == ["detector", "command", "background", "next tick"]


def test_background_events_keep_time_order_and_yield_only_to_due_events():
    s = LockstepScheduler()
    out = []
    s.call_at(20, out.append, "bg 20", background=True)
    s.call_at(10, out.append, "bg 10", background=True)
    s.call_at(20, out.append, "fg 20")
    s.call_at(15, out.append, "fg 15")
    s.run(until_ns=30)
    assert out == ["bg 10", "fg 15", "fg 20", "bg 20"]
    assert s.pending() == 0
