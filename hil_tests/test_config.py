import subprocess
import sys
from pathlib import Path

import pytest
from inproc_cli import agrihil

from agrihil.config import ConfigError, Vehicle, load_vehicle

EXAMPLES = sorted((Path(__file__).resolve().parents[1] / "configs").glob("*.yaml"))


def test_three_examples_ship():
    names = {p.stem for p in EXAMPLES}
    assert {"strawberry_robot", "rice_weeder", "follower_tractor"} <= names


@pytest.mark.parametrize("path", EXAMPLES, ids=lambda p: p.stem)
def test_examples_validate(path):
    v = load_vehicle(path)
    assert isinstance(v, Vehicle) and v.devices


def test_rice_weeder_lidar_mount_is_seed_001():
    v = load_vehicle(Path(__file__).resolve().parents[1] / "configs" / "rice_weeder.yaml")
    m = v.devices["front_lidar"].mount
    assert m.z_m == pytest.approx(1.220)
    assert m.pitch_deg == pytest.approx(54.5)  # rotation axis alpha from vertical = scan-plane dip
    pose = m.pose()
    # the centre beam meets flat ground 1.22 / tan(54.5°) = 0.871 m ahead of the sensor
    beam = pose.rotation()[:, 0]
    assert -pose.z / beam[2] * beam[0] == pytest.approx(1.22 / 1.40195, rel=1e-3)


def _broken(tmp_path: Path) -> Path:
    text = (Path(__file__).resolve().parents[1] / "configs" / "rice_weeder.yaml").read_text()
    text = text.replace("pitch_deg: 54.5}", "pitch_deg: ninety}")
    text = text.replace("driver: xsens", "driver: xsense")
    text = text.replace("  track_m: 0.9\n", "  track_m: -0.9\n")
    p = tmp_path / "broken.yaml"
    p.write_text(text)
    return p


def test_three_mistakes_reported_with_paths(tmp_path):
    with pytest.raises(ConfigError) as exc:
        load_vehicle(_broken(tmp_path))
    paths = {p.path for p in exc.value.problems}
    assert paths == {"devices.front_lidar.mount.pitch_deg", "devices.ahrs.driver",
                     "dimensions.track_m"}
    lines = {p.path: p.line for p in exc.value.problems}
    assert lines["dimensions.track_m"] == 10


def test_unknown_field_and_bad_drive_reference(tmp_path):
    p = tmp_path / "v.yaml"
    p.write_text("name: x\nkind: differential\ndimensions: {length_m: 1, width_m: 1, track_m: 1,"
                 " wheel_radius_m: 0.1, colour: red}\ndevices:\n  lidar: {driver: hokuyo, url: "
                 "'mem://lidar'}\ndrive: {left: nowhere}\n")
    with pytest.raises(ConfigError) as exc:
        load_vehicle(p)
    text = str(exc.value)
    assert "dimensions.colour" in text and "unknown field" in text


def test_bad_url_scheme(tmp_path):
    p = tmp_path / "v.yaml"
    p.write_text("name: x\nkind: differential\ndimensions: {length_m: 1, width_m: 1, track_m: 1,"
                 " wheel_radius_m: 0.1}\ndevices:\n  lidar: {driver: hokuyo, url: 'com3'}\n")
    with pytest.raises(ConfigError, match="devices.lidar.url"):
        load_vehicle(p)


def _cli(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "agrihil", *args], capture_output=True, text=True)


def test_cli_config_check_ok_and_broken(tmp_path):
    ok = agrihil("config", "check", str(EXAMPLES[0]))  # in-process; --help/--version below: not
    assert ok.returncode == 0, ok.stderr
    assert "device" in ok.stdout and "OK" in ok.stdout
    bad = agrihil("config", "check", str(_broken(tmp_path)))
    assert bad.returncode == 2
    assert "Traceback" not in bad.stderr
    for path in ("devices.front_lidar.mount.pitch_deg", "devices.ahrs.driver", "dimensions.track_m"):
        assert path in bad.stderr


def test_cli_help_and_version():
    h = _cli("--help")
    assert h.returncode == 0 and "config" in h.stdout
    v = _cli("--version")
    assert v.returncode == 0 and v.stdout.startswith("agrihil ")
