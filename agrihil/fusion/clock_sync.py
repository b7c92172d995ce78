"""Clock synchronisation: a device's own clock mapped onto the stack's clock, online.

Every sample that carries a device counter (Hokuyo 24-bit millisecond time stamp, Xsens
SampleTimeFine at 10 kHz, GNSS time of the fix) also has an arrival time ``recv_ns`` on the
stack's clock. Arrival is always *later* than acquisition: transport latency, OS jitter and
USB batching only ever add delay. So the pairs (device time, arrival time) lie on or above
the line ``stack = offset + rate · device`` and the best estimate of that line is the lower
envelope of the cloud, not a least-squares fit through it (least squares would put the
mean latency and the batching period into the offset).

The estimator is the convex-hull / linear-programming method of Moon, Skelly & Towsley
("Estimation and removal of clock skew from network delay measurements", 1999): minimise
Σ (recv_i − line(dev_i)) subject to the line lying under every point. The optimum is the
lower-convex-hull edge that spans the mean device time of the window. It is exact under
pure positive delay noise, needs no tuning for the jitter's distribution, and ignores the
batching period (the first sample of each batch, which waited longest, is above the
envelope; the one that arrived just before the host's read defines it). That needs the
host's reads not to be phase-locked to the device's sample clock, which holds in practice:
the reader's poll timer runs on the host crystal and the OS jitters it. A batching period
locked exactly to the sample period would hide its delay from any one-way estimator.

Written here rather than taken from a library because no maintained Python package
implements one-way (non-NTP) skew estimation; the hull is a monotone chain of ~20 lines.

To keep the cost flat, the window holds one representative per ``bin_s`` of device time:
the sample with the least delay in that bin (only those can be hull vertices). A window of
60 s in 0.1 s bins is 600 points; the fit is redone once per new bin.

One clock domain. A counter that starts at boot (Hokuyo, Xsens) is placed on the stack's
clock by the fit alone. A GNSS time is absolute but repeats (NMEA: UTC time of day, no date;
u-blox iTOW: GPS time of week, 18 s ahead of UTC): given the stack clock's calendar time
(``stack_unix_ns``: the UTC instant of stack time 0), :class:`DeviceEpoch` puts the first
sample in the day (week) that lies nearest its arrival, GPS − UTC applied, so the model's
``offset_ms`` is what it should be on any date — transmission delay plus the host clock's
error — and not the device's epoch (the −7 200 000 ms of a 02:00 UTC start).

Counters wrap: :class:`CounterUnwrapper` turns a wrapping counter into a monotonic tick
count (2**24 ms for the Hokuyo ≈ 4.66 h, 2**32 × 100 µs for Xsens ≈ 4.97 days, 86 400 s
for a GNSS UTC time of day, one week for a GNSS time of week).
"""

from __future__ import annotations

import bisect
import itertools
import math
from collections import deque
from dataclasses import dataclass

import numpy as np

from agrihil.clock import NS_PER_S


class CounterUnwrapper:
    """Unwraps a counter modulo ``modulus`` ticks of ``tick_ns`` into monotonic nanoseconds.

    A step backwards of less than half the modulus is a reordering/glitch and is returned as
    is (negative step); a larger one is a wrap. ``wraps`` counts wraps for telemetry.
    """

    def __init__(self, modulus: int | None, tick_ns: float) -> None:
        self.modulus = modulus
        self.tick_ns = tick_ns
        self._last: int | None = None
        self._epoch = 0  # accumulated ticks from wraps
        self.wraps = 0

    def __call__(self, raw: int) -> float:
        raw = int(raw)
        if self.modulus is not None:
            raw %= self.modulus
            if self._last is not None:
                step = raw - self._last
                if step < -self.modulus // 2:
                    self._epoch += self.modulus
                    self.wraps += 1
                elif step > self.modulus // 2:  # a late sample from before the last wrap
                    return float((self._epoch - self.modulus + raw) * self.tick_ns)
            self._last = raw
        return float((self._epoch + raw) * self.tick_ns)


# The counters the stack's devices carry (DESIGN.md "Time").
HOKUYO_MS = (1 << 24, 1_000_000.0)  # SCIP time stamp: 24-bit, 1 ms
XSENS_SAMPLE_TIME_FINE = (1 << 32, 100_000.0)  # 10 kHz ticks, 32-bit
GNSS_UTC_TIME_OF_DAY_MS = (86_400_000, 1_000_000.0)  # ms since midnight, wraps daily
# GNSS time in ns: u-blox iTOW is time of week, so count modulo one week (a time since the
# GPS epoch reduces to the same time of week, so both forms unwrap alike)
GNSS_TIME_NS = (604_800 * 1_000_000_000, 1.0)


GPS_EPOCH_UNIX_NS = 315_964_800 * NS_PER_S  # 1980-01-06T00:00:00Z
GPS_UTC_LEAP_S = 18  # GPS − UTC since 2017-01-01 (IERS Bulletin C: no leap second since)
CALENDAR_MIN_NS = 946_684_800 * NS_PER_S  # 2000-01-01: a stack clock this large is UTC (ROS time)


@dataclass(frozen=True, slots=True)
class DeviceEpoch:
    """Where a device time that repeats every ``period_ns`` sits on UTC: its zero is at
    ``zero_unix_ns + k·period_ns`` (Unix ns, UTC) for some whole k."""

    period_ns: int
    zero_unix_ns: int

    def stack_ns_of_zero(self, device_ns: float, recv_ns: int, stack_unix_ns: int) -> int:
        """Stack time of device time 0 of the period that puts this sample nearest its arrival."""
        k = round((recv_ns + stack_unix_ns - self.zero_unix_ns - device_ns) / self.period_ns)
        return self.zero_unix_ns + k * self.period_ns - stack_unix_ns


UTC_TIME_OF_DAY = DeviceEpoch(86_400 * NS_PER_S, 0)
# GPS time of week 0 is Sunday 00:00 GPS time, which is 18 s *earlier* in UTC
GPS_TIME_OF_WEEK = DeviceEpoch(604_800 * NS_PER_S, GPS_EPOCH_UNIX_NS - GPS_UTC_LEAP_S * NS_PER_S)


def lower_hull(x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """Indices of the lower convex hull of points sorted by x (Andrew's monotone chain)."""
    hull: list[int] = []
    for i in range(len(x)):
        while len(hull) >= 2:
            a, b = hull[-2], hull[-1]
            # drop b if it lies on or above the segment a→i
            cross = (x[b] - x[a]) * (y[i] - y[a]) - (y[b] - y[a]) * (x[i] - x[a])
            if cross <= 0:
                hull.pop()
            else:
                break
        hull.append(i)
    return np.asarray(hull, dtype=np.int64)


def _hull_push(hull: list[tuple[float, float]], x: float, y: float) -> None:
    """Monotone-chain step: append (x, y) to a lower hull whose points are all left of x."""
    while len(hull) >= 2:
        (xa, ya), (xb, yb) = hull[-2], hull[-1]
        if (xb - xa) * (y - ya) - (yb - ya) * (x - xa) <= 0:
            hull.pop()
        else:
            break
    hull.append((x, y))


def envelope_fit(x: np.ndarray, y: np.ndarray) -> tuple[float, float]:
    """(intercept, slope) of the line under every point minimising the summed gap (LP optimum)."""
    if len(x) == 1:
        return float(y[0]), 0.0
    h = lower_hull(x, y)
    xm = float(np.mean(x))
    k = int(np.searchsorted(x[h], xm))
    k = min(max(k, 1), len(h) - 1)
    i, j = h[k - 1], h[k]
    slope = float((y[j] - y[i]) / (x[j] - x[i]))
    return float(y[i] - slope * x[i]), slope


@dataclass(frozen=True, slots=True)
class SyncStats:
    """Telemetry of one device's clock model (published as Diagnostics)."""

    samples: int
    offset_ms: float  # stack − device at the latest sample
    drift_ppm: float  # device clock rate vs the stack's: +80 means the device runs 80 ppm fast
    jitter_ms: float  # std of arrival delay above the envelope
    latency_ms: float  # mean arrival delay above acquisition (incl. min_latency)
    wraps: int
    resets: int
    rejected: int
    window_s: float


class ClockSync:
    """Online map from a device counter to stack time; feed ``(device_time, recv_ns)`` pairs.

    ``min_latency_ns`` is the part of the delay that no sample avoids (e.g. the bytes' time
    on a 115 200 Bd wire): the envelope finds the *least-delayed* arrival, so it is subtracted
    to get acquisition time. A jump of the model by more than ``reset_s`` (device rebooted,
    counter reset) restarts the window and is counted. ``tick_phase``: where in its tick a
    counter's sample was taken on average (0.5: a truncating counter such as the Hokuyo's
    milliseconds; 0: a time that is exact at its resolution, such as a GNSS time of fix,
    whose epochs lie on whole UTC milliseconds).
    """

    def __init__(self, modulus: int | None = None, tick_ns: float = 1.0, *,
                 window_s: float = 60.0, bin_s: float = 0.1, min_latency_ns: int = 0,
                 reset_s: float = 1.0, tick_phase: float = 0.5,
                 epoch: DeviceEpoch | None = None, stack_unix_ns: int | None = None) -> None:
        self.unwrap = CounterUnwrapper(modulus, tick_ns)
        self.epoch = epoch if stack_unix_ns is not None else None
        self.stack_unix_ns = stack_unix_ns or 0
        self.epoch_ns = 0  # stack time of device time 0 (0: the device's epoch is unknown)
        self.tick_phase = tick_phase
        self.window_ns = window_s * NS_PER_S
        self.bin_ns = bin_s * NS_PER_S
        self.min_latency_ns = int(min_latency_ns)
        self.reset_ns = reset_s * NS_PER_S
        self._bins: deque[list[float]] = deque()  # [bin index, dev_ns, recv_ns]
        self._hull: list[tuple[float, float]] = []  # lower hull of the closed bins
        self._sum_x = 0.0  # Σ x over the closed bins
        self._x0: float | None = None  # device-time origin (keeps float64 exact)
        self._y0 = 0.0
        self._a = 0.0  # stack − y0 = a + b·(dev − x0)
        self._b = 1.0
        self._fitted = False
        self._delays: deque[float] = deque(maxlen=500)
        self.samples = 0
        self.resets = 0
        self.rejected = 0
        self._bad_run = 0
        self._last_dev = 0.0

    # ------------------------------------------------------------------ feeding
    def update(self, device_time: int, recv_ns: int) -> int:
        """Add one pair; return the corrected acquisition stamp (stack ns) of this sample."""
        dev = self.unwrap(device_time)
        if self._x0 is None:
            if self.epoch is not None:
                self.epoch_ns = self.epoch.stack_ns_of_zero(dev, recv_ns, self.stack_unix_ns)
            self._x0, self._y0 = dev, float(recv_ns)
        x, y = dev - self._x0, float(recv_ns) - self._y0
        if self._fitted and self._inconsistent(x, y):
            # negative delay, or a delay of many seconds: one glitch is dropped and counted,
            # three in a row mean the device clock was reset: start a new model
            self._bad_run += 1
            self.rejected += 1
            if self._bad_run < 3:
                mean_delay = float(np.mean(self._delays)) if self._delays else 0.0
                return int(recv_ns - mean_delay) - self.min_latency_ns
            self._restart(dev, recv_ns)
            x, y = 0.0, 0.0
        self._bad_run = 0
        self.samples += 1
        self._last_dev = x
        self._add(x, y)
        self._delays.append(y - self._line(x))
        return self._stamp(x)

    def _inconsistent(self, x: float, y: float) -> bool:
        gap = y - self._line(x)
        return gap < -self.reset_ns or gap > 10 * self.reset_ns

    def to_stack(self, device_time: int) -> int:
        """Stack time of a device time, without adding it to the model (e.g. per-step times)."""
        if self._x0 is None:
            raise ValueError("clock sync has no samples yet")
        return self._stamp(self.unwrap(device_time) - self._x0)

    # ------------------------------------------------------------------ model
    def _line(self, x: float) -> float:
        return self._a + self._b * x

    def _stamp(self, x: float) -> int:
        # a counter reads the start of its tick: the sample was taken half a tick later on
        # average (0.5 ms for the Hokuyo's millisecond stamp)
        x += self.tick_phase * self.unwrap.tick_ns
        return int(round(self._y0 + self._line(x))) - self.min_latency_ns

    def _restart(self, dev: float, recv_ns: int) -> None:
        self.resets += 1
        self._bins.clear()
        self._hull = []
        self._sum_x = 0.0
        self._delays.clear()
        self._x0, self._y0 = dev, float(recv_ns)
        self._a, self._b, self._fitted = 0.0, 1.0, False

    def _add(self, x: float, y: float) -> None:
        k = math.floor(x / self.bin_ns)
        bins = self._bins
        if bins and bins[-1][0] == k:
            last = bins[-1]
            if y - x < last[2] - last[1]:  # keep the least-delayed sample of the bin
                last[1], last[2] = x, y
                self._fit()
            return
        if bins and k < bins[-1][0]:  # out-of-order sample: its bin is closed already
            return
        if bins:  # the open bin closes: its point joins the hull of closed bins
            _hull_push(self._hull, bins[-1][1], bins[-1][2])
            self._sum_x += bins[-1][1]
        bins.append([k, x, y])
        while bins and x - bins[0][1] > self.window_ns:
            old = bins.popleft()
            self._sum_x -= old[1]
            if self._hull and self._hull[0][0] == old[1]:
                self._drop_first_vertex()
        self._fit()

    def _drop_first_vertex(self) -> None:
        """The leftmost hull vertex left the window: only the chain up to the next vertex
        changes (points there lie above the old first edge, so the new chain meets the old
        one convexly); the rest of the hull stands."""
        rest = self._hull[1:]
        limit = rest[0][0] if rest else math.inf
        hull: list[tuple[float, float]] = []
        for b in itertools.islice(self._bins, 0, len(self._bins) - 1):  # closed bins only
            if b[1] >= limit:
                break
            _hull_push(hull, b[1], b[2])
        for px, py in rest:
            _hull_push(hull, px, py)
        self._hull = hull

    def _fit(self) -> None:
        """Line of the lower-hull edge spanning the window's mean device time (LP optimum).

        The hull of the closed bins is kept incrementally (points arrive in x order, so a
        monotone-chain push is amortised O(1)); the open bin's point is pushed onto a copy of
        its tail only, so a sample costs O(hull size), ~20 vertices, not O(window).
        """
        bins = self._bins
        n = len(bins)
        last = bins[-1]
        if n < 3 or last[1] - bins[0][1] < 2 * self.bin_ns:
            # too short a span for a rate: nominal rate, least offset
            self._b = 1.0
            self._a = min(b[2] - b[1] for b in bins)
            return
        hull = list(self._hull)
        _hull_push(hull, last[1], last[2])
        xm = (self._sum_x + last[1]) / n
        j = bisect.bisect_left(hull, (xm, -math.inf))
        j = min(max(j, 1), len(hull) - 1)
        (x1, y1), (x2, y2) = hull[j - 1], hull[j]
        self._b = (y2 - y1) / (x2 - x1)
        self._a = y1 - self._b * x1
        self._fitted = True

    # ------------------------------------------------------------------ telemetry
    def stats(self) -> SyncStats:
        d = np.asarray(self._delays) if self._delays else np.zeros(1)
        span = (self._bins[-1][1] - self._bins[0][1]) / NS_PER_S if self._bins else 0.0
        x = self._last_dev
        # stamps need no epoch (the fit maps device time since the first sample onto arrival
        # time); the offset does: device time 0 sits at stack time epoch_ns
        offset = (self._y0 + self._line(x) - self.min_latency_ns - (self._x0 or 0.0) - x
                  - self.epoch_ns)
        return SyncStats(
            samples=self.samples,
            offset_ms=offset / 1e6,
            drift_ppm=(1.0 / self._b - 1.0) * 1e6 if self._b > 0 else math.nan,
            jitter_ms=float(np.std(d)) / 1e6,
            latency_ms=(float(np.mean(d)) + self.min_latency_ns) / 1e6,
            wraps=self.unwrap.wraps,
            resets=self.resets,
            rejected=self.rejected,
            window_s=span,
        )
