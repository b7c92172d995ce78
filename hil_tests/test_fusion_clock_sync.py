"""Clock sync: a drifting, jittery, batched device clock recovered to under 1 ms."""

from __future__ import annotations

import numpy as np
import pytest

from agrihil.fusion.clock_sync import (
    HOKUYO_MS,
    XSENS_SAMPLE_TIME_FINE,
    ClockSync,
    CounterUnwrapper,
    envelope_fit,
)


def _device_stream(rate_hz: float, seconds: float, *, drift_ppm: float, jitter_ms: float,
                   batch_ms: float, modulus: int, tick_ns: float, start_ticks: int,
                   seed: int = 1, fixed_latency_ms: float = 1.5):
    """True acquisition times, raw wrapping counter values and arrival times (all ns).

    The device samples on its own crystal (``drift_ppm`` fast against the stack's clock). Each
    sample reaches the host after a fixed wire latency plus exponential jitter, and then waits
    in the USB buffer for the reader's next poll; polls come every ``batch_ms`` on the host
    with ``jitter_ms`` of scheduling noise, so poll times are not phase-locked to the device.
    """
    rng = np.random.default_rng(seed)
    dev_period_ns = 1e9 / rate_hz
    n = int(seconds * rate_hz)
    dev_ns = start_ticks * tick_ns + np.arange(n) * dev_period_ns
    t_true = 5e9 + (dev_ns - dev_ns[0]) / (1 + drift_ppm * 1e-6)  # stack-clock acquisition
    raw = np.floor(dev_ns / tick_ns).astype(np.int64) % modulus
    ready = t_true + fixed_latency_ms * 1e6 + rng.exponential(jitter_ms * 1e6, n)
    if batch_ms:
        steps = batch_ms * 1e6 + rng.normal(0, jitter_ms * 1e6, int(seconds * 1e3 / batch_ms) + 50)
        polls = 5e9 + np.cumsum(np.clip(steps, 1e6, None))
        arrive = polls[np.searchsorted(polls, ready)]
    else:
        arrive = ready
    return t_true, raw, arrive.astype(np.int64)


# (device, rate, counter, settle time, bounds on max and RMS error, drift tolerance ppm). The Hokuyo's
# stamp is whole milliseconds at 10 Hz: ±0.5 ms of quantisation alone, and ten times fewer
# samples near the envelope, so its bound on the *max* is looser; its RMS stays near 1 ms.
CASES = [
    ("xsens", 100.0, XSENS_SAMPLE_TIME_FINE, 15.0, 1.0, 0.5, 5.0),
    ("hokuyo", 10.0, HOKUYO_MS, 30.0, 3.0, 1.5, 30.0),
]


@pytest.mark.parametrize("name,rate,counter,settle_s,max_ms,rms_ms,ppm_tol", CASES)
def test_drift_jitter_batching_recovered_under_1ms(name, rate, counter, settle_s, max_ms, rms_ms,
                                                  ppm_tol):
    modulus, tick = counter
    # start 20 s before the counter wraps so the run crosses a wrap
    start = modulus - int(20e9 / tick)
    t_true, raw, arrive = _device_stream(rate, 120.0, drift_ppm=80.0, jitter_ms=3.0,
                                         batch_ms=20.0, modulus=modulus, tick_ns=tick,
                                         start_ticks=start)
    sync = ClockSync(modulus, tick, window_s=60.0, min_latency_ns=int(1.5e6))
    est = np.array([sync.update(int(r), int(a)) for r, a in zip(raw, arrive)])
    err_ms = np.abs(est - t_true) / 1e6
    settled = t_true > t_true[0] + settle_s * 1e9
    naive_ms = np.abs(arrive - t_true)[settled].max() / 1e6
    st = sync.stats()
    rms = float(np.sqrt(np.mean(err_ms[settled] ** 2)))
    print(f"{name}: max error {err_ms[settled].max():.3f} ms, RMS {rms:.3f} ms "
          f"(arrival stamp: {naive_ms:.1f} ms), drift {st.drift_ppm:.1f} ppm, "
          f"jitter {st.jitter_ms:.2f} ms, wraps {st.wraps}")
    assert err_ms[settled].max() < max_ms
    assert rms < rms_ms
    assert naive_ms > 10.0  # the raw arrival time is far off: the test is not trivial
    assert st.drift_ppm == pytest.approx(80.0, abs=ppm_tol)  # the device runs 80 ppm fast
    assert st.wraps == 1
    assert 2.0 < st.jitter_ms < 12.0
    assert st.latency_ms > 1.5


def test_unwrapper_handles_wrap_and_late_sample():
    u = CounterUnwrapper(1 << 24, 1e6)
    top = (1 << 24) - 2
    assert u(top) == top * 1e6
    assert u(3) == ((1 << 24) + 3) * 1e6  # wrapped
    assert u(top + 1) == (top + 1) * 1e6  # a late sample from before the wrap
    assert u(5) == ((1 << 24) + 5) * 1e6
    assert u.wraps == 1


def test_envelope_fit_is_exact_under_positive_noise():
    rng = np.random.default_rng(3)
    x = np.linspace(0, 100, 400)
    y = 7.0 + 0.5 * x + rng.exponential(2.0, 400)
    a, b = envelope_fit(x, y)
    assert b == pytest.approx(0.5, abs=0.01)
    assert a == pytest.approx(7.0, abs=0.2)
    # least squares would carry the mean delay into the offset
    assert np.polyfit(x, y, 1)[1] > 8.5


def test_device_reset_restarts_model_and_single_glitch_is_dropped():
    sync = ClockSync(1 << 32, 1e5)
    t = np.arange(0, 20, 0.01) * 1e9
    for ti in t:
        sync.update(int(ti / 1e5) + 1000, int(ti + 2e6))
    before = sync.update(int(20e9 / 1e5) + 1000, int(20e9 + 2e6))
    glitch = sync.update(7, int(20.01e9 + 2e6))  # one bogus counter value
    assert sync.rejected == 1 and sync.resets == 0
    # stamped from its arrival less the usual delay, not from the bad counter
    assert abs(glitch - (20.01e9 + 2e6)) < 1e6
    for k in range(5):  # the device rebooted: its counter restarts near zero
        sync.update(k * 100, int(21e9 + k * 1e7 + 2e6))
    assert sync.resets == 1
    assert abs(sync.to_stack(400) - (21e9 + 4e7 + 2e6)) < 1e6  # new model, same 2 ms delay
    assert before > 0


def test_incremental_hull_equals_full_fit_over_the_window():
    rng = np.random.default_rng(8)
    sync = ClockSync(None, 1.0, window_s=5.0, bin_s=0.05)
    for k in range(3000):  # 30 s at 100 Hz: the 5 s window slides many times
        t = k * 1e7
        sync.update(int(t * (1 + 50e-6)), int(t + 1e6 + rng.exponential(3e6)))
        if k % 250 == 249:
            xs = np.array([b[1] for b in sync._bins])
            ys = np.array([b[2] for b in sync._bins])
            a, b = envelope_fit(xs, ys)
            assert (sync._a, sync._b) == pytest.approx((a, b), rel=1e-9, abs=1e-3)
