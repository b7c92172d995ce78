"""Buffers, slerp/linear pose interpolation, and approximate-time matching with drop accounting."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import pytest

from agrihil.fusion.buffers import ApproximateTimeMatcher, PoseBuffer, TimeBuffer, slerp
from agrihil.messages import Pose, quat_from_rpy


def test_pose_interpolation_slerp_and_linear():
    pb = PoseBuffer(max_extrapolate_s=0.01)
    pb.add_pose(0, Pose(0, 0, 0, 0.0, 0.0, math.radians(170)))
    pb.add_pose(1_000_000_000, Pose(2, 4, 0, 0.0, 0.0, math.radians(-170)))  # across ±180°
    p = pb.pose_at(250_000_000)
    assert (p.x, p.y) == pytest.approx((0.5, 1.0))
    assert math.degrees(p.yaw) == pytest.approx(175.0, abs=1e-6)  # the short way round
    mid = pb.pose_at(500_000_000)
    assert abs(abs(math.degrees(mid.yaw)) - 180.0) < 1e-6
    pos, rot, valid = pb.interpolate(np.array([-5_000_000, 500_000_000, 2_000_000_000]))
    assert valid.tolist() == [True, True, False]  # 5 ms clamp allowed, 1 s is not
    assert pb.clamped == 2
    assert np.allclose(rot[1] @ rot[1].T, np.eye(3))


def test_slerp_roll_pitch_is_constant_rate():
    q0 = np.array([quat_from_rpy(0.0, 0.0, 0.0)])
    q1 = np.array([quat_from_rpy(math.radians(10), 0.0, 0.0)])
    q = slerp(np.repeat(q0, 3, 0), np.repeat(q1, 3, 0), np.array([0.0, 0.3, 1.0]))
    rolls = 2 * np.degrees(np.arctan2(q[:, 0], q[:, 3]))
    assert rolls == pytest.approx([0.0, 3.0, 10.0])


@dataclass(frozen=True)
class Msg:
    stamp_ns: int
    tag: str = ""


def test_time_buffer_orders_and_trims():
    b = TimeBuffer(max_age_s=1.0)
    for t in (0, 200, 100, 1_500_000_000):
        b.add(Msg(t))
    assert b.times == [1_500_000_000]  # everything older than 1 s trimmed
    b.add(Msg(1_400_000_000))
    assert b.out_of_order == 2 and b.times == [1_400_000_000, 1_500_000_000]
    assert b.nearest(1_460_000_000).stamp_ns == 1_500_000_000
    lo, hi = b.bracket(1_450_000_000)
    assert (lo.stamp_ns, hi.stamp_ns) == (1_400_000_000, 1_500_000_000)


def test_matcher_accounts_for_every_message():
    rng = np.random.default_rng(5)
    m = ApproximateTimeMatcher(["/a", "/b"], slop_s=0.01, queue_size=5)
    sent = {"/a": 0, "/b": 0}
    events = []
    for k in range(300):  # /a at 30 Hz, /b at 10 Hz with jitter and 10 % losses
        events.append((k * 33_333_333, "/a"))
    for k in range(100):
        if rng.random() > 0.1:
            events.append((k * 100_000_000 + int(rng.normal(0, 3e6)), "/b"))
    events.append((5_000_000_000, "/b"))
    events.append((4_000_000_000, "/b"))  # out of order
    events.sort(key=lambda e: e[0] if e[0] != 4_000_000_000 else 1e18)  # delivered late
    matched = []
    for t, topic in events:
        sent[topic] += 1
        matched += m.add(topic, Msg(max(t, 0), topic))
    for a, b in matched:
        assert abs(a.stamp_ns - b.stamp_ns) <= 10_000_000
    total_dropped = sum(m.drops.values())
    assert len(matched) * 2 + total_dropped + m.pending() == sum(sent.values())
    assert m.drops[("/a", "no_partner")] > 150  # /a is 3× faster: most /a have no partner
    assert m.drops[("/b", "too_old")] + m.drops[("/b", "out_of_order")] == 1
    assert 60 < len(matched) <= 91
    assert set(m.drop_counts()) >= {"/a:no_partner"}


def test_matcher_queue_full_is_counted():
    m = ApproximateTimeMatcher(["/a", "/b"], slop_s=0.001, queue_size=3)
    for k in range(10):
        m.add("/a", Msg(k * 1_000_000_000))  # /b never speaks
    assert m.drops[("/a", "queue_full")] == 7
    assert m.pending() == 3
