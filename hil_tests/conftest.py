"""Shared fixtures. Real third-party data lives in ../shared/realdata, read by relative path."""

from __future__ import annotations

from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
REALDATA = ROOT.parent / "shared" / "realdata"


@pytest.fixture(scope="session")
def realdata() -> Path:
    if not REALDATA.is_dir():
        pytest.skip(f"real-data folder {REALDATA} is not beside the project")
    return REALDATA


@pytest.fixture(scope="session")
def configs_dir() -> Path:
    return ROOT / "configs"
