"""Shared fixtures. Real third-party data lives in ../shared/realdata, read by relative path.

``make test`` runs the suite in two phases: the lockstep tests on two workers (pytest-xdist,
one file per worker so module fixtures are built once), then the tests on the wall clock alone
(``-m realtime``): pseudo-terminals, sockets, CAN buses, Ray, sleeps and rate checks must not
share the two cores with a busy worker, or they measure the load instead of the code. A new
test that runs on the wall clock goes into ``REALTIME_FILES`` (whole file) or carries
``@pytest.mark.realtime``.
"""

from __future__ import annotations

from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
REALDATA = ROOT.parent / "shared" / "realdata"

REALTIME_FILES = frozenset({
    "test_batch.py", "test_camera_depthai.py", "test_camera_realsense.py",
    "test_canopen_bridges.py", "test_canopen_faults.py", "test_canopen_motor.py",
    "test_closed_loop_realtime.py", "test_decode_cli.py", "test_device_health.py",
    "test_emulate_cli.py", "test_emulator_clocks.py", "test_field_devices.py", "test_field_doctor.py",
    "test_field_install.py", "test_field_ntrip.py", "test_gnss.py", "test_hokuyo.py",
    "test_logging_commands.py", "test_logging_faults.py", "test_logging_recorder.py",
    "test_logging_replay.py", "test_run_cmd.py", "test_runtime.py", "test_secrets.py",
    "test_serial_cli.py", "test_serial_lockstep.py", "test_stopping.py", "test_teleop.py",
    "test_transport.py", "test_view_cli.py", "test_xsens.py",
})


def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    for item in items:
        if item.path.name in REALTIME_FILES:
            item.add_marker(pytest.mark.realtime)


@pytest.fixture(scope="session")
def realdata() -> Path:
    if not REALDATA.is_dir():
        pytest.skip(f"real-data folder {REALDATA} is not beside the project")
    return REALDATA


@pytest.fixture(scope="session")
def configs_dir() -> Path:
    return ROOT / "configs"
