"""Lockstep runs with fusion on repeat byte for byte (DESIGN.md: same scenario and seed,
same output), the stereo ground plane included."""

from __future__ import annotations

import pytest

from agrihil.commands.sim_cmd import run_recorded
from agrihil.logging import bagio


@pytest.mark.slow
def test_two_demo_runs_with_fusion_write_identical_recordings(tmp_path):
    runs = []
    for k in range(2):
        out = tmp_path / f"run{k}"
        run_recorded("rice-paddy", None, 3.0, out, motion="motors", seed=None, render_scale=0.05,
                     command="demo", rrd=False, view=False, progress=False, fusion=True)
        runs.append((out / "run.mcap").read_bytes())
    a, b = runs
    topics = {m.topic for m in bagio.iter_messages(tmp_path / "run0" / "run.mcap",
                                                    ["/fusion/ground_cloud", "/fusion/pose"])}
    assert topics == {"/fusion/ground_cloud", "/fusion/pose"}
    assert a == b
