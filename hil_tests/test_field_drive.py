"""`agrihil drive --twist V,W --seconds S --emulate`: the strawberry robot's Roboteq drive,
emulated on the lockstep CAN bus, moves as the config's limits allow and its odometry shows it."""

from __future__ import annotations

import json
import math

from hil_tests.field_fixtures import run_cli

CONFIG = "configs/strawberry_robot.yaml"


def _drive(*args):
    r = run_cli("drive", CONFIG, "--emulate", "--json", *args)
    assert r.exit_code == 0, r.output
    return json.loads(r.stdout.strip().splitlines()[-1])


def test_scripted_move_is_speed_limited_and_odometry_follows():
    from agrihil.config import load_vehicle

    d = load_vehicle(CONFIG).drive
    fig = _drive("--twist", "2.0,0", "--seconds", "3")["figures"]
    # 2 m/s asked, the config allows 0.8: ramp up at max_accel, hold, ramp down
    v, a, hold = d.max_speed_mps, d.max_accel_mps2, 3.0
    t_up = v / a
    expected_x = v * v / (2 * a) + v * (hold - t_up) + v * v / (2 * a)
    assert fig["max_speed_mps"] <= v * 1.02
    assert fig["max_speed_mps"] >= v * 0.95
    assert abs(fig["x_m"] - expected_x) < 0.1 * expected_x
    assert abs(fig["y_m"]) < 0.01 and abs(fig["yaw_deg"]) < 0.5 and abs(fig["final_speed_mps"]) < 0.02
    assert fig["drives_count"] == 2


def test_turn_on_the_spot_is_counter_clockwise_for_positive_yaw_rate():
    fig = _drive("--twist", "0,0.4", "--seconds", "2")["figures"]
    assert fig["yaw_deg"] > 20 and math.hypot(fig["x_m"], fig["y_m"]) < 0.02


def test_drive_without_a_drive_section_is_one_line(tmp_path):
    import yaml

    cfg = yaml.safe_load(open(CONFIG))
    del cfg["drive"], cfg["control"]
    (tmp_path / "v.yaml").write_text(yaml.safe_dump(cfg))
    r = run_cli("drive", str(tmp_path / "v.yaml"), "--twist", "0.1,0", "--emulate")
    assert r.exit_code != 0 and "no drive section" in str(r.exception)
