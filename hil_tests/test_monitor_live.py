"""The live ``monitoring`` pipeline agrees with the offline report where it can
(perception/monitoring/lagwindow.py): a plant the segmenter cuts in pieces is published once,
and a plant seen while fusion's pose sat on a float fix is placed where the precise fixes that
came after it put it (anchor.py on the poses seen so far)."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
from monitoring_scene import Disc, base_pose, render

from agrihil.messages import Odometry, PoseEstimate, RgbdFrame, quat_from_rpy
from agrihil.perception.monitoring.component import PLANTS_TOPIC, MonitoringComponent
from agrihil.perception.monitoring.measure import FilterConfig
from agrihil.perception.monitoring.segmenter import ClassicalSegmenter, Instance

ROW_DISCS = [Disc(1.0 + 0.3 * i, 0.1 * (-1) ** i, 0.05 + 0.01 * (i % 3), 0.2) for i in range(6)]
XS = np.arange(0.0, 2.6, 0.04)  # 4 cm a frame, 0.1 s apart: 0.4 m/s


class _Halving:
    """The classical segmenter, each plant cut in two at its centre column (as the stem split
    cuts a large strawberry at the row line): two touching pieces over the same frames."""

    name = "halving"

    def __init__(self) -> None:
        self.inner = ClassicalSegmenter()

    def segment(self, frame: RgbdFrame) -> list[Instance]:
        out = []
        for inst in self.inner.segment(frame):
            left = inst.u <= np.median(inst.u)
            out += [replace(inst, pixels=inst.pixels[left]),
                    replace(inst, pixels=inst.pixels[~left])]
        return out


@pytest.fixture(scope="module")
def frames() -> list[RgbdFrame]:
    return [render(base_pose(float(x)), ROW_DISCS, (n + 1) * 100_000_000)
            for n, x in enumerate(XS)]


def _run(frames: list[RgbdFrame], segmenter: object, sideways: dict[int, float],
         var_m2: dict[int, float]) -> np.ndarray:
    """The component over the drive with /odom; fusion's pose off ``sideways[n]`` metres at
    frame n, stating variance ``var_m2[n]``. Returns the published plant positions."""
    comp = MonitoringComponent("camera", segmenter=segmenter,  # type: ignore[arg-type]
                               filters=FilterConfig(max_depth_m=2.0))
    out: list = []
    comp.publish = lambda topic, msg: out.append((topic, msg))  # type: ignore[method-assign]
    comp.now_ns = lambda: 0  # type: ignore[method-assign]
    for n, (x, frame) in enumerate(zip(XS, frames)):
        t = frame.stamp_ns
        var = var_m2.get(n, 1e-4)
        cov = (var, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, var) + (0.0,) * 28
        comp._on_pose(PoseEstimate(t, "world", "base_link", (float(x), sideways.get(n, 0.0), 0.0),
                                   quat_from_rpy(0.0, 0.0, 0.0), cov))
        # odometry in its own frame: started 3 m east and 1 m north of the world origin
        comp._on_odom(Odometry(t, float(x) - 3.0, -1.0, 0.0, 0.4, 0.0))
        comp._on_frame(replace(frame, recv_ns=t))
    comp.on_stop()
    return np.concatenate([m.points for topic, m in out if topic == PLANTS_TOPIC])


def _errors(pts: np.ndarray) -> list[float]:
    return [float(np.min(np.hypot(pts[:, 0] - d.x, pts[:, 1] - d.y))) for d in ROW_DISCS]


def test_a_plant_cut_in_pieces_is_published_once(frames: list[RgbdFrame]) -> None:
    pts = _run(frames, _Halving(), {}, {})
    assert len(pts) == len(ROW_DISCS)
    assert max(_errors(pts)) < 0.03  # the longer piece's centre: within half a plant


def test_a_plant_seen_on_a_float_fix_is_placed_by_the_precise_fixes_after_it(
        frames: list[RgbdFrame]) -> None:
    # the first 1.6 s on an RTK float fix: 8 cm off sideways, stating σ = 10 cm; then fixed
    # (σ = 1 cm). The first plant is seen over frames 0–28, mostly on the float fix.
    float_frames = range(16)
    pts = _run(frames, ClassicalSegmenter(), {n: 0.08 for n in float_frames},
               {n: 0.01 for n in float_frames})
    assert len(pts) == len(ROW_DISCS)
    assert max(_errors(pts)) < 0.02


def test_a_plant_found_again_after_its_first_track_was_published_is_not_published_again(
) -> None:
    from test_monitor_splits import _track

    from agrihil.perception.monitoring.lagwindow import LagWindow

    window = LagWindow()
    first = _track(1, (40, 10, 60, 30), (1.25, 0.1), frames=range(12))
    assert window.release([first], 2_200_000_000) == [first]
    again = _track(2, (40, 10, 60, 30), (1.27, 0.1), frames=range(20, 32))  # 0.8 s later
    assert window.release([again], 4_200_000_000) == [] and window.merged == 1
