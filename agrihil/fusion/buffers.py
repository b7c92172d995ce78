"""Time-ordered buffers, pose interpolation, and approximate-time matching that counts drops.

- :class:`TimeBuffer`: messages of one topic ordered by ``stamp_ns``, bounded by age and size.
- :class:`PoseBuffer`: poses (position + unit quaternion) with vectorised interpolation at
  many times at once (linear for position, slerp for attitude), which deskewing a 682-step
  scan needs; written on numpy because scipy's ``Slerp`` rebuilds its key set per call and
  cannot extend a rolling buffer cheaply.
- :class:`ApproximateTimeMatcher`: groups one message from each of several topics whose
  stamps lie within ``slop``. Unlike the ROS synchroniser, every message that leaves the
  matcher unmatched is counted under its topic and a reason (``too_old``, ``no_partner``,
  ``queue_full``, ``out_of_order``), and the counts are available for Diagnostics.
"""

from __future__ import annotations

import bisect
from collections import Counter, deque
from collections.abc import Callable, Sequence
from typing import Any

import numpy as np

from agrihil.clock import NS_PER_S
from agrihil.messages import Pose, PoseEstimate, rpy_from_quat


class TimeBuffer:
    """Messages of one stream ordered by stamp; old ones fall out after ``max_age_s``."""

    def __init__(self, max_age_s: float = 10.0, max_len: int = 100_000,
                 stamp: Callable[[Any], int] = lambda m: m.stamp_ns) -> None:
        self.max_age_ns = int(max_age_s * NS_PER_S)
        self.max_len = max_len
        self._stamp = stamp
        self.times: list[int] = []
        self.items: list[Any] = []
        self.out_of_order = 0

    def __len__(self) -> int:
        return len(self.items)

    def add(self, msg: Any) -> None:
        t = int(self._stamp(msg))
        if self.times and t < self.times[-1]:
            self.out_of_order += 1  # inserted in place: still usable
            i = bisect.bisect_right(self.times, t)
            self.times.insert(i, t)
            self.items.insert(i, msg)
        else:
            self.times.append(t)
            self.items.append(msg)
        self._trim()

    def _trim(self) -> None:
        cut = bisect.bisect_left(self.times, self.times[-1] - self.max_age_ns)
        cut = max(cut, len(self.times) - self.max_len)
        if cut > 0:
            del self.times[:cut]
            del self.items[:cut]

    def bracket(self, t_ns: int) -> tuple[Any, Any] | None:
        """The messages just before and after ``t_ns`` (or None outside the buffer)."""
        i = bisect.bisect_left(self.times, t_ns)
        if i == len(self.times) or (i == 0 and self.times[0] != t_ns):
            return None
        if self.times[i] == t_ns:
            return self.items[i], self.items[i]
        return self.items[i - 1], self.items[i]

    def nearest(self, t_ns: int) -> Any | None:
        if not self.items:
            return None
        i = bisect.bisect_left(self.times, t_ns)
        cands = [j for j in (i - 1, i) if 0 <= j < len(self.times)]
        return self.items[min(cands, key=lambda j: abs(self.times[j] - t_ns))]

    def span(self) -> tuple[int, int] | None:
        return (self.times[0], self.times[-1]) if self.times else None


# --------------------------------------------------------------------------- quaternions


def quat_to_matrix(q: np.ndarray) -> np.ndarray:
    """(N, 4) xyzw unit quaternions → (N, 3, 3) rotation matrices."""
    x, y, z, w = q[:, 0], q[:, 1], q[:, 2], q[:, 3]
    m = np.empty((len(q), 3, 3))
    m[:, 0, 0] = 1 - 2 * (y * y + z * z)
    m[:, 0, 1] = 2 * (x * y - z * w)
    m[:, 0, 2] = 2 * (x * z + y * w)
    m[:, 1, 0] = 2 * (x * y + z * w)
    m[:, 1, 1] = 1 - 2 * (x * x + z * z)
    m[:, 1, 2] = 2 * (y * z - x * w)
    m[:, 2, 0] = 2 * (x * z - y * w)
    m[:, 2, 1] = 2 * (y * z + x * w)
    m[:, 2, 2] = 1 - 2 * (x * x + y * y)
    return m


def slerp(q0: np.ndarray, q1: np.ndarray, u: np.ndarray) -> np.ndarray:
    """Spherical interpolation, row by row, of (N, 4) quaternions at fractions u (N,)."""
    dot = np.sum(q0 * q1, axis=1)
    q1 = np.where(dot[:, None] < 0, -q1, q1)  # the short way round
    dot = np.abs(dot)
    theta = np.arccos(np.clip(dot, -1.0, 1.0))
    small = theta < 1e-6
    s = np.sin(theta)
    s = np.where(small, 1.0, s)
    w0 = np.where(small, 1 - u, np.sin((1 - u) * theta) / s)
    w1 = np.where(small, u, np.sin(u * theta) / s)
    q = w0[:, None] * q0 + w1[:, None] * q1
    return q / np.linalg.norm(q, axis=1, keepdims=True)


class PoseBuffer:
    """Poses over time; ``interpolate(times)`` gives positions (N,3) and rotations (N,3,3).

    Times outside the buffer are clamped to its ends up to ``max_extrapolate_s`` (counted in
    ``clamped``); beyond that they are reported invalid, never silently extrapolated.
    """

    def __init__(self, max_age_s: float = 30.0, max_extrapolate_s: float = 0.05) -> None:
        self.max_age_ns = int(max_age_s * NS_PER_S)
        self.max_extra_ns = int(max_extrapolate_s * NS_PER_S)
        # rows [_lo, _hi) of storage that grows by doubling and is compacted when full: an
        # add costs O(1), not a copy of the whole buffer (500 poses at 50 Hz for 10 s)
        self._tb = np.zeros(64, dtype=np.int64)
        self._pb = np.zeros((64, 3))
        self._qb = np.zeros((64, 4))
        self._lo = self._hi = 0
        self._views()
        self.clamped = 0
        self.out_of_order = 0

    def _views(self) -> None:
        lo, hi = self._lo, self._hi
        self._t, self._p, self._q = self._tb[lo:hi], self._pb[lo:hi], self._qb[lo:hi]

    def __len__(self) -> int:
        return self._hi - self._lo

    def add(self, t_ns: int, position: Sequence[float], quat_xyzw: Sequence[float]) -> None:
        lo, hi = self._lo, self._hi
        if hi > lo and t_ns <= self._tb[hi - 1]:
            self.out_of_order += 1  # a pose buffer is fed by one estimator: drop, count
            return
        qx, qy, qz, qw = (float(v) for v in quat_xyzw)
        if hi > lo:
            last = self._qb[hi - 1]
            if qx * last[0] + qy * last[1] + qz * last[2] + qw * last[3] < 0:
                qx, qy, qz, qw = -qx, -qy, -qz, -qw  # keep neighbours in one hemisphere
        if hi == len(self._tb):
            self._make_room()
            lo, hi = self._lo, self._hi
        self._tb[hi] = t_ns
        self._pb[hi] = position
        self._qb[hi] = (qx, qy, qz, qw)
        hi = self._hi = hi + 1
        if t_ns - self._tb[lo] > self.max_age_ns:
            self._lo = lo + int(np.searchsorted(self._tb[lo:hi], t_ns - self.max_age_ns))
        self._views()

    def _make_room(self) -> None:
        lo, hi = self._lo, self._hi
        n = hi - lo
        cap = len(self._tb) * 2 if n > len(self._tb) // 2 else len(self._tb)
        for name in ("_tb", "_pb", "_qb"):
            old = getattr(self, name)
            new = np.zeros((cap,) + old.shape[1:], old.dtype) if cap != len(old) else old
            new[:n] = old[lo:hi]
            setattr(self, name, new)
        self._lo, self._hi = 0, n

    def add_estimate(self, est: PoseEstimate) -> None:
        self.add(est.stamp_ns, est.position, est.orientation)

    def add_pose(self, t_ns: int, pose: Pose) -> None:
        self.add(t_ns, (pose.x, pose.y, pose.z), pose.quaternion())

    def span(self) -> tuple[int, int] | None:
        return (int(self._t[0]), int(self._t[-1])) if len(self._t) else None

    def covers(self, t_ns: int) -> bool:
        return bool(len(self._t)) and self._t[0] - self.max_extra_ns <= t_ns <= \
            self._t[-1] + self.max_extra_ns

    def interpolate(self, times_ns: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(positions (N,3), rotations (N,3,3), valid (N,) bool) at ``times_ns``."""
        t = np.asarray(times_ns, dtype=np.int64)
        if len(self._t) == 0:
            return np.zeros((len(t), 3)), np.tile(np.eye(3), (len(t), 1, 1)), np.zeros(len(t), bool)
        valid = (t >= self._t[0] - self.max_extra_ns) & (t <= self._t[-1] + self.max_extra_ns)
        tc = np.clip(t, self._t[0], self._t[-1])
        self.clamped += int(np.count_nonzero(tc != t))
        if len(self._t) == 1:
            n = len(t)
            return np.tile(self._p[0], (n, 1)), np.tile(quat_to_matrix(self._q[:1])[0], (n, 1, 1)), valid
        i = np.clip(np.searchsorted(self._t, tc, side="right") - 1, 0, len(self._t) - 2)
        dt = (self._t[i + 1] - self._t[i]).astype(float)
        u = (tc - self._t[i]).astype(float) / dt
        pos = self._p[i] + u[:, None] * (self._p[i + 1] - self._p[i])
        q = slerp(self._q[i], self._q[i + 1], u)
        return pos, quat_to_matrix(q), valid

    def pose_at(self, t_ns: int) -> Pose | None:
        pos, _, valid = self.interpolate(np.array([t_ns]))
        if not valid[0]:
            return None
        tc = np.clip(np.int64(t_ns), self._t[0], self._t[-1])
        i = int(np.clip(np.searchsorted(self._t, tc, side="right") - 1, 0, max(len(self._t) - 2, 0)))
        if len(self._t) == 1:
            q = self._q[0]
        else:
            u = float(tc - self._t[i]) / float(self._t[i + 1] - self._t[i])
            q = slerp(self._q[i:i + 1], self._q[i + 1:i + 2], np.array([u]))[0]
        r, p, y = rpy_from_quat(tuple(q))
        return Pose(float(pos[0, 0]), float(pos[0, 1]), float(pos[0, 2]), r, p, y)


# --------------------------------------------------------------------------- matching


class ApproximateTimeMatcher:
    """Match one message per topic whose stamps lie within ``slop_s`` of each other.

    ``add(topic, msg)`` returns the matched tuples (in ``topics`` order) that the message
    completed. The policy is the ROS one (earliest complete set wins; the set's oldest message
    defines its time) with every discard counted in ``drops[(topic, reason)]``:

    - ``too_old``: stamp not newer than the last emitted set on that topic;
    - ``out_of_order``: stamp older than that topic's newest queued message;
    - ``no_partner``: pruned because no set within slop could contain it any more;
    - ``queue_full``: evicted by the per-topic queue bound.
    """

    def __init__(self, topics: Sequence[str], slop_s: float, queue_size: int = 20) -> None:
        if len(topics) < 2:
            raise ValueError("approximate-time matching needs at least two topics")
        self.topics = list(topics)
        self.slop_ns = int(slop_s * NS_PER_S)
        self.queue_size = queue_size
        self._q: dict[str, deque[Any]] = {t: deque() for t in topics}
        self._last: dict[str, int] = {t: -(1 << 62) for t in topics}
        self.drops: Counter[tuple[str, str]] = Counter()
        self.matched = 0

    def add(self, topic: str, msg: Any) -> list[tuple[Any, ...]]:
        q = self._q[topic]
        t = msg.stamp_ns
        if t <= self._last[topic]:
            self.drops[(topic, "too_old")] += 1
            return []
        if q and t < q[-1].stamp_ns:
            self.drops[(topic, "out_of_order")] += 1
            return []
        q.append(msg)
        if len(q) > self.queue_size:
            q.popleft()
            self.drops[(topic, "queue_full")] += 1
        out = []
        while (m := self._try_match()) is not None:
            out.append(m)
        return out

    def _try_match(self) -> tuple[Any, ...] | None:
        if any(not q for q in self._q.values()):
            return None
        heads = {t: q[0].stamp_ns for t, q in self._q.items()}
        oldest_topic = min(heads, key=lambda k: heads[k])
        t0 = heads[oldest_topic]
        # for each other topic, the message closest to the oldest head within slop
        picks: dict[str, int] = {oldest_topic: 0}
        for topic, q in self._q.items():
            if topic == oldest_topic:
                continue
            best = min(range(len(q)), key=lambda j: abs(q[j].stamp_ns - t0))
            if abs(q[best].stamp_ns - t0) > self.slop_ns:
                if q[-1].stamp_ns - t0 > self.slop_ns:
                    # newer messages already exceed slop: the oldest head can never match
                    self._q[oldest_topic].popleft()
                    self.drops[(oldest_topic, "no_partner")] += 1
                    return self._try_match()
                return None  # wait: a partner may still arrive
            if best == len(q) - 1 and q[best].stamp_ns < t0:
                return None  # a closer partner may still arrive
            picks[topic] = best
        out = []
        for topic in self.topics:
            q = self._q[topic]
            j = picks[topic]
            for _ in range(j):  # older messages on this topic lost their chance
                q.popleft()
                self.drops[(topic, "no_partner")] += 1
            m = q.popleft()
            self._last[topic] = m.stamp_ns
            out.append(m)
        self.matched += 1
        return tuple(out)

    def drop_counts(self) -> dict[str, int]:
        """``{"<topic>:<reason>": n}`` for Diagnostics."""
        return {f"{t}:{r}": n for (t, r), n in sorted(self.drops.items())}

    def pending(self) -> int:
        return sum(len(q) for q in self._q.values())
