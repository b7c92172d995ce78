"""`agrihil camera check` on the simulated twin, and its one-line user errors."""

from __future__ import annotations

import json

from typer.testing import CliRunner

from agrihil.cli import app


def test_camera_check_emulated_prints_figures(configs_dir):
    r = CliRunner().invoke(app, ["camera", "check", str(configs_dir / "strawberry_robot.yaml"),
                                 "--emulate", "--seconds", "0.5", "--json"])
    assert r.exit_code == 0, r.output
    out = json.loads(r.stdout.strip().splitlines()[-1])
    f = out["figures"]
    assert out["command"] == "camera check" and f["frames_count"] == 15
    assert abs(f["frame_rate_fps"] - 30.0) < 1e-6 and f["valid_depth_pct"] == 100.0
    assert f["cloud_points_median_count"] > 100 and f["errors_count"] == 0


def test_camera_check_names_a_wrong_device(configs_dir):
    from agrihil.errors import UserError

    r = CliRunner().invoke(app, ["camera", "check", str(configs_dir / "strawberry_robot.yaml"),
                                 "--device", "drive_controller", "--emulate"])
    assert isinstance(r.exception, UserError) and "not a camera" in str(r.exception)
    r = CliRunner().invoke(app, ["camera", "check", str(configs_dir / "strawberry_robot.yaml"),
                                 "--device", "nope", "--emulate"])
    assert isinstance(r.exception, UserError) and "no device 'nope'" in str(r.exception)
