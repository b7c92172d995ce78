"""What the demo's run.rrd holds: the stack's path and detected rows drawn over the truth
(rows, plants and path in the world), the camera at its decimated rate, and the layout the
viewer opens with — and what it no longer holds (the clock-synced copy of every camera frame,
the truth's rows in base_link, the whole path redrawn at every pose)."""

from __future__ import annotations

import pytest

DURATION_S = 3.0


@pytest.fixture(scope="module")
def demo_rrd(tmp_path_factory):
    from rerun.chunk import RrdReader

    from agrihil.commands.sim_cmd import run_recorded

    out = tmp_path_factory.mktemp("demo")
    figs = run_recorded("strawberry", None, DURATION_S, out, motion="auto", seed=None,
                        render_scale=0.05, command="demo", rrd=True, view=False, progress=False,
                        fusion=True, control=True, camera_fps=5.0)
    reader = RrdReader(out / "run.rrd")
    rows: dict[str, int] = {}
    for chunk in reader.stream():
        rows[chunk.entity_path] = rows.get(chunk.entity_path, 0) + chunk.num_rows
    return figs, rows, reader


def test_the_demo_rrd_draws_the_stack_over_the_truth(demo_rrd):
    figs, rows, _ = demo_rrd
    assert figs.figures["handler_errors_count"] == 0
    # the truth's field, once and static; the true path and the stack's path apart
    assert rows["/world/truth/rows"] == 1 and rows["/world/truth/plants"] == 1
    assert 2 <= rows["/world/truth/path"] <= DURATION_S + 2  # once a second, and at the end
    assert 2 <= rows["/world/path"] <= DURATION_S + 2
    # the fused pose at 5 Hz, alone (not the truth, not the pose predicted 0.15 s ahead)
    assert 5 * (DURATION_S - 1) <= rows["/world/vehicle"] <= 5 * DURATION_S + 1
    assert rows["/world/vehicle/rows/gridmap"] >= 5
    assert rows["/plots/rows/gridmap/lateral_offset_m"] >= 5
    assert rows["/world/clouds/fusion/ground_cloud"] <= DURATION_S + 1
    # camera frames at 2 Hz, once: the clock-synced copy is not drawn again
    assert 2 * (DURATION_S - 1) <= rows["/world/vehicle/camera/image/rgb"] <= 2 * DURATION_S + 1
    assert not any(e.startswith("/world/vehicle/fusion") for e in rows)
    assert "/world/vehicle/rows/truth" not in rows


def test_the_demo_rrd_opens_with_its_layout(demo_rrd):
    _, _, reader = demo_rrd
    assert len(reader.blueprints()) == 1


def test_the_live_bus_bridge_draws_the_path_up_to_its_last_pose():
    # paths are redrawn once a second; a bridge that stopped without drawing them again lost
    # up to the last second of the vehicle's path (record --view, run --view)
    from agrihil.logging.view import bus_bridge
    from agrihil.messages import Odometry
    from agrihil.runtime import Runtime

    class Rec:
        def __init__(self) -> None:
            self.strips: list = []

        def log(self, entity, archetype, static=False):
            if entity == "world/path":
                self.strips.append(archetype)

        def set_time(self, *a, **k):
            pass

    rec = Rec()
    rt = Runtime()
    rt.add(bus_bridge(rec))
    rt.start()
    for i in range(15):  # 1.4 s of odometry at 10 Hz: drawn at 0 and 1.0 s, then on stop
        rt.scheduler.call_at(i * 100_000_000, rt.bus.publish, "/odom",
                             Odometry(i * 100_000_000, 0.1 * i, 0.0, 0.0, 1.0, 0.0))
    rt.run_until(2_000_000_000)
    rt.stop()
    last = rec.strips[-1].strips.as_arrow_array()
    assert len(rec.strips) == 3 and len(last[0]) == 15


def test_the_viewer_draws_a_full_size_frame_at_half_size_with_matching_intrinsics():
    import numpy as np

    from agrihil.commands.sim_cmd import viewer_frame
    from agrihil.messages import CameraIntrinsics, RgbdFrame

    intr = CameraIntrinsics(640, 360, 465.6, 465.6, 319.5, 179.5)
    rgb = np.arange(360 * 640 * 3, dtype=np.uint32).reshape(360, 640, 3).astype(np.uint8)
    depth = np.random.default_rng(3).uniform(0.5, 9.0, (360, 640)).astype(np.float32)
    frame = RgbdFrame(1, 1, "camera_optical_frame", rgb, depth, intr)
    small = viewer_frame(frame, 320)
    assert small.rgb.shape == (180, 320, 3) and small.depth.shape == (180, 320)
    k = small.intrinsics
    assert (k.width, k.height) == (320, 180)
    # a point in view lands on the small image's pixel that was sampled from its full pixel
    p = np.array([0.4, -0.2, 3.0])
    u, v = intr.fx * p[0] / p[2] + intr.cx, intr.fy * p[1] / p[2] + intr.cy
    us, vs = k.fx * p[0] / p[2] + k.cx, k.fy * p[1] / p[2] + k.cy
    assert np.allclose([us, vs], [u / 2, v / 2])
    assert small.depth[90, 160] == depth[180, 320] and (small.rgb[90, 160] == rgb[180, 320]).all()
    assert viewer_frame(small, 320) is small  # already small enough: the same frame
