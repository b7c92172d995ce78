"""The package stands alone: the demo, the example vehicles and the emulated drives run from a
copy of the repository with no ``../shared`` beside it, on the object dictionaries shipped in
the package; tests that need the real vendor files skip with a reason."""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
from pathlib import Path

import canopen
import pytest

from agrihil.config import load_vehicle
from agrihil.drivers.canopen_motor import cia402, roboteq
from agrihil.drivers.canopen_motor.options import ROBOTEQ_EDS, SERVO_EDS, SHIPPED_EDS_DIR, find_eds
from agrihil.logging.bagio import iter_messages

ROOT = Path(__file__).resolve().parents[1]


def _copy_alone(tmp_path: Path) -> Path:
    """The package, its example vehicles and its tests in a folder with no ``shared`` beside it."""
    repo = tmp_path / "alone" / "agrihil"
    ignore = shutil.ignore_patterns("__pycache__", "*.pyc", "runs")
    for part in ("agrihil", "configs", "hil_tests"):
        shutil.copytree(ROOT / part, repo / part, ignore=ignore)
    shutil.copy(ROOT / "pyproject.toml", repo)
    assert not (repo.parent / "shared").exists()
    return repo


def _run(repo: Path, *args: str, timeout: float = 120) -> subprocess.CompletedProcess:
    env = {**os.environ, "PYTHONPATH": str(repo)}
    env.pop("AGRIHIL_EDS_PATH", None)
    return subprocess.run([sys.executable, *args], cwd=repo, env=env, capture_output=True,
                          text=True, timeout=timeout)


@pytest.mark.slow
def test_demo_runs_from_a_copy_without_shared(tmp_path):
    """...and, with no option, renders the camera at the perception resolution (issue 14: the
    stereo pair's 640x400, not a fraction of it)."""
    repo = _copy_alone(tmp_path)
    r = _run(repo, "-m", "agrihil", "demo", "--duration", "1")
    assert r.returncode == 0, r.stdout[-2000:] + r.stderr[-2000:]
    assert "not found" not in r.stderr
    frames = [m.msg for m in iter_messages(repo / "runs" / "demo", ["/camera/rgbd/color",
                                                                    "/camera/rgbd/depth"])]
    assert frames and {(f.width, f.height) for f in frames} == {(640, 400)}


def test_realdata_tests_skip_with_a_reason_without_shared(tmp_path):
    """Tests of the vendor files skip; a drive test runs on the shipped EDS (before: EDS file
    'e35.eds' not found)."""
    repo = _copy_alone(tmp_path)
    r = _run(repo, "-m", "pytest", "-q", "-p", "no:cacheprovider", "-rs",
             "hil_tests/test_hokuyo.py::test_spec_vectors",
             "hil_tests/test_canopen_sdo_eds.py::test_e35_eds_is_a_cia402_servo",
             "hil_tests/test_canopen_motor.py::test_cia402_with_the_eds_own_pdo_mapping",
             "hil_tests/test_canopen_motor.py::test_cia402_boots_enables_and_follows_a_velocity_profile")
    assert r.returncode == 0, r.stdout[-2000:]
    assert "1 passed, 3 skipped" in r.stdout
    assert "real-data folder" in r.stdout and "is not beside the project" in r.stdout


def test_every_example_vehicle_finds_its_eds_in_the_package(configs_dir, monkeypatch, tmp_path):
    monkeypatch.chdir(tmp_path)  # not the working directory either
    monkeypatch.delenv("AGRIHIL_EDS_PATH", raising=False)
    seen = set()
    for cfg in sorted(configs_dir.glob("*.yaml")):
        for name, dev in load_vehicle(cfg).devices.items():
            if dev.driver in ("cia402", "roboteq"):
                path = find_eds(dev.options["eds"], name)
                assert path.parent == SHIPPED_EDS_DIR, (cfg.name, name)
                seen.add(path.name)
    assert seen == {SERVO_EDS, ROBOTEQ_EDS}


def test_shipped_servo_eds_has_the_cia402_objects_driver_and_emulator_use():
    od = canopen.objectdictionary.import_od(str(SHIPPED_EDS_DIR / SERVO_EDS), 5)
    assert od[0x1000].default & 0xFFFF == 402  # device profile CiA 402
    for index in (cia402.CONTROLWORD, cia402.STATUSWORD, cia402.MODES_OF_OPERATION,
                  cia402.MODES_DISPLAY, cia402.POSITION_ACTUAL, cia402.VELOCITY_ACTUAL,
                  cia402.TARGET_POSITION, cia402.TARGET_VELOCITY, cia402.VL_TARGET_VELOCITY,
                  cia402.VL_VELOCITY_ACTUAL, cia402.PROFILE_VELOCITY, cia402.PROFILE_ACCEL,
                  cia402.PROFILE_DECEL, cia402.ERROR_CODE, cia402.ERROR_REGISTER,
                  cia402.HEARTBEAT_PRODUCER, 0x6062, 0x6063, 0x6069, 0x606B):
        assert index in od, hex(index)
    assert od[0x1400][1].default == 0x205 and od[0x1800][1].default == 0x185  # pre-defined set
    assert 5 in od[0x1800]  # event timer: the driver's timer-triggered TPDOs
    rpdo1 = [od[0x1600][k].default for k in range(1, od[0x1600][0].default + 1)]
    assert rpdo1 == [0x60400010, 0x60FF0020]  # controlword, target velocity


def test_shipped_roboteq_style_eds_has_two_channels_of_the_objects_used():
    od = canopen.objectdictionary.import_od(str(SHIPPED_EDS_DIR / ROBOTEQ_EDS), 1)
    for e in [*roboteq.rpdo_layout(2)[1], *(e for es in roboteq.tpdo_layout(2).values() for e in es)]:
        var = od[e.index] if e.subindex == 0 else od[e.index][e.subindex]
        assert var.pdo_mappable and len(var) == e.bits, (hex(e.index), e.subindex)
    for index in (roboteq.CMD_ESTOP, roboteq.CMD_MGO, roboteq.QRY_TEMP, roboteq.HEARTBEAT_PRODUCER):
        assert index in od


def test_emulate_motor_says_which_eds_file_it_resolved():
    r = subprocess.run(
        [sys.executable, "-c", "from agrihil.commands.emulate_motor import motor; import typer;"
         "typer.run(motor)", "--eds", ROBOTEQ_EDS, "--profile", "roboteq", "--node-id", "3",
         "--slcan", "--seconds", "0.2"], capture_output=True, text=True, timeout=60,
        env={**os.environ, "PYTHONPATH": str(ROOT)})
    assert r.returncode == 0, r.stderr
    assert f"EDS {SHIPPED_EDS_DIR / ROBOTEQ_EDS}:" in r.stdout


def _pdo_wire(kind: str, eds: str, mapping: str, values: dict[int, float]) -> tuple[list, list]:
    """(PDO frames on the wire, last MotorState per channel) of a drive held at ``values``."""
    from agrihil.config import Device
    from agrihil.drivers.registry import build_driver, build_emulator
    from agrihil.messages import MotorCommand, MotorMode
    from agrihil.runtime import Runtime

    dev = Device(driver=kind, url="can://lockstep/can0", options=dict(
        node_id=2, eds=eds, gear_ratio=30.0, encoder_cpr=4096, pdo_mapping=mapping))
    rt = Runtime("lockstep", strict=True)
    raw, states = [], {}
    rt.bus.subscribe("/can0/raw", raw.append)
    rt.bus.subscribe("/m/state", lambda s: states.__setitem__(s.channel, s))
    rt.add(build_emulator("m_emu", dev, None))
    rt.add(build_driver("m", dev))
    for _ in range(40):
        for ch, v in values.items():
            rt.bus.publish("/m/command", MotorCommand(rt.clock.now_ns(), "m", ch, MotorMode.VELOCITY, v))
        rt.run_for(0.02)
    rt.stop()
    pdos = [(f.arbitration_id, bytes(f.data)) for f in raw if 0x180 <= f.arbitration_id < 0x580]
    return pdos, [states[ch] for ch in sorted(states)]


@pytest.mark.parametrize("kind,eds,values", [("cia402", SERVO_EDS, {1: 2.0}),
                                             ("roboteq", ROBOTEQ_EDS, {1: 1.0, 2: -1.5})])
def test_shipped_eds_own_pdo_mapping_is_the_drivers_layout(kind, eds, values):
    """``pdo_mapping: eds`` on a shipped file drives the motor with the very frames of the
    driver's own layout: the files' PDO defaults are that layout."""
    own, own_states = _pdo_wire(kind, eds, "eds", values)
    ours, our_states = _pdo_wire(kind, eds, "driver", values)
    assert own == ours and len(own) > 50
    for s in own_states:
        assert s.velocity_rad_s == pytest.approx(values[s.channel], abs=0.02)
