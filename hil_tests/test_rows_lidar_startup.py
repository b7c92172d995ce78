"""The LiDAR rows at a rice-paddy start, closed loop in lockstep, against the simulator's truth.

The weeder stands for its first ~2 s (fusion settling, the supervisor arming) with a 7.8 cm weed
on its scan line 4 cm left of the lane centre, between the rows at ±15 cm. Seen in every scan it
gathered as much support as a row: the rows' phase (then a mean over all centre points) locked
onto it and the weed, reported as the left row at +3.5 cm, gave a −6 cm lateral offset until
3.2 s (6.7 s in one real-time run, the weeder 14.7 cm across a row by then). Once moving, a line
fitted to 0.3 m of travel and extrapolated ~1.3 m back to base_link crossed it 5 cm off."""

from __future__ import annotations

import pytest
from closed_loop_fixtures import paddy, paddy_weeder

from agrihil.fusion.components import fusion_components
from agrihil.messages import RowEstimate
from agrihil.runtime import Runtime
from agrihil.sim.closed_loop import AutoArm
from agrihil.sim.run import build_simulation
from agrihil.sim.scenario import load_scenario
from agrihil.sim.sensors import UNIX_AT_START_NS
from agrihil.sim.truth import TruthPublisher
from agrihil.stack import build_pipelines, control_components

# the weeder stands until ~2 s, then sets off: 3.5 s holds the weed lock (to 3.2 s) and a line
# fitted to 0.3 m of travel (from 2.7 s)
DURATION_S = 3.5


@pytest.fixture(scope="module")
def start(tmp_path_factory) -> tuple[list[RowEstimate], list[RowEstimate]]:
    """(/rows/lidar, /truth/rows) of the paddy weeder's first seconds, lockstep, mem wires."""
    tmp = tmp_path_factory.mktemp("start")
    sc = load_scenario(paddy(tmp))
    v = paddy_weeder()
    v = v.model_copy(update={"projection": v.projection.model_copy(update={
        "origin_lat_deg": sc.field.origin_lat_deg, "origin_lon_deg": sc.field.origin_lon_deg})})
    rt = Runtime("lockstep", seed=sc.seed)
    sim = build_simulation(sc, v, rt=rt, wire="mem", motion="motors", pilot=False, truth=False)
    sim.truth = rt.add(TruthPublisher(sim.world, sim.vehicle, pose_hz=10.0))
    fusion = lambda x: fusion_components(x, stack_unix_ns=UNIX_AT_START_NS)  # noqa: E731
    for c in [*build_pipelines(["fusion", "rows_lidar"], v, fusion=fusion),
              *control_components(v, drive=False), AutoArm()]:
        rt.add(c)
    rows: list[RowEstimate] = []
    truth: list[RowEstimate] = []
    rt.bus.subscribe("/rows/lidar", rows.append)
    rt.bus.subscribe("/truth/rows", truth.append)
    rt.run_for(DURATION_S)
    rt.stop()
    return rows, truth


def _truth_at(truth: list[RowEstimate], stamp_ns: int) -> RowEstimate:
    return min(truth, key=lambda t: abs(t.stamp_ns - stamp_ns))


def _lane(est: RowEstimate) -> tuple[float, float]:
    """The nearest rows left and right of base_link (y where they cross its y axis)."""
    ys = [r.point[1] for r in est.rows]
    return min(y for y in ys if y >= 0), max(y for y in ys if y < 0)


def test_the_first_valid_estimate_is_the_true_row_pair(start):
    rows, truth = start
    first = next(e for e in rows if e.valid)
    left, right = _lane(_truth_at(truth, first.stamp_ns))
    assert left == pytest.approx(0.15, abs=0.03) and right == pytest.approx(-0.15, abs=0.03)
    got = sorted(r.point[1] for r in first.rows)
    assert got == pytest.approx([right, left], abs=0.02), (first.stamp_ns, got, (right, left))


def test_the_lateral_offset_is_right_from_the_first_valid_estimate_on(start):
    rows, truth = start
    first = next(i for i, e in enumerate(rows) if e.valid)
    valid = rows[first:]
    assert valid[0].stamp_ns < 1.6e9  # the weeder still stands: it needs rows to set off
    assert all(e.valid for e in valid) and valid[-1].stamp_ns > (DURATION_S - 0.2) * 1e9
    errors = [e.lateral_offset_m - 0.5 * sum(_lane(_truth_at(truth, e.stamp_ns))) for e in valid]
    assert max(abs(x) for x in errors) <= 0.015, [round(x, 3) for x in errors]
