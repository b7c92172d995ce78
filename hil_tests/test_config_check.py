"""`config check` refuses what `record` would refuse: driver options, URLs, pipelines, control
modes, devices sharing a wire, files that are not UTF-8 — each as one line with its YAML path."""

from __future__ import annotations

import sys
from pathlib import Path

import pytest

from agrihil import cli

RICE = Path(__file__).resolve().parents[1] / "configs" / "rice_weeder.yaml"


def _check(path: Path, monkeypatch, capsys) -> tuple[int, str, str]:
    monkeypatch.setattr(sys, "argv", ["agrihil", "config", "check", str(path)])
    with pytest.raises(SystemExit) as exc:
        cli.main()
        raise SystemExit(0)
    out = capsys.readouterr()
    return exc.value.code, out.out, out.err


def _variant(tmp_path: Path, old: str, new: str) -> Path:
    text = RICE.read_text()
    assert old in text
    p = tmp_path / "v.yaml"
    p.write_text(text.replace(old, new, 1))
    return p


def _refused(tmp_path: Path, old: str, new: str, monkeypatch, capsys) -> tuple[Path, str]:
    p = _variant(tmp_path, old, new)
    rc, _, err = _check(p, monkeypatch, capsys)
    assert rc == 2 and "Traceback" not in err, err
    return p, err


def _line_of(path: Path, needle: str) -> int:
    return next(i for i, ln in enumerate(path.read_text().splitlines(), 1) if needle in ln)


def test_option_typo_is_refused_with_path_and_line(tmp_path, monkeypatch, capsys):
    p, err = _refused(tmp_path, "options: {model: URG-04LX", "options: {modle: URG-04LX",
                      monkeypatch, capsys)
    line = _line_of(p, "modle")
    assert f"devices.front_lidar.options.modle (line {line})" in err
    assert "unknown field" in err


def test_option_out_of_range_is_refused(tmp_path, monkeypatch, capsys):
    p, err = _refused(tmp_path, "options: {rate_hz: 100}", "options: {rate_hz: 100000}",
                      monkeypatch, capsys)
    assert "devices.ahrs.options.rate_hz" in err


def test_non_numeric_baud_rate_is_refused_at_check_time(tmp_path, monkeypatch, capsys):
    p, err = _refused(tmp_path, "ttyUSB1?baudrate=115200", "ttyUSB1?baudrate=11520O",
                      monkeypatch, capsys)
    assert f"devices.gnss.url (line {_line_of(p, '11520O')})" in err
    assert "baudrate='11520O' is not a number" in err


@pytest.mark.parametrize("url, why", [
    ("tcp://192.168.0.10:99999", "port"),
    ("tcp://192.168.0.10", "host and port"),
    ("can://socketcan/can0", "needs one of"),
])
def test_bad_stream_urls_are_refused(tmp_path, monkeypatch, capsys, url, why):
    p, err = _refused(tmp_path, "serial:///dev/ttyUSB1?baudrate=115200", url,
                      monkeypatch, capsys)
    assert "devices.gnss.url" in err and why in err


def test_unknown_pipeline_is_an_error_with_a_suggestion(tmp_path, monkeypatch, capsys):
    p, err = _refused(tmp_path, "pipelines: [lidar_cloud,", "pipelines: [lidar_clod,",
                      monkeypatch, capsys)
    assert f"pipelines.0 (line {_line_of(p, 'lidar_clod')})" in err
    assert "did you mean 'lidar_cloud'" in err
    registered = _variant(tmp_path, "pipelines: [lidar_cloud,", "pipelines: [fusion,")
    rc, out, _ = _check(registered, monkeypatch, capsys)
    assert rc == 0 and "'fusion'" not in out


def test_planned_pipeline_and_control_mode_are_not_available_in_this_build(monkeypatch, capsys):
    from agrihil.stack import PIPELINES

    rc, out, _ = _check(RICE, monkeypatch, capsys)
    assert rc == 0 and "OK" in out
    for name in ("lidar_cloud", "rows_lidar", "rows_camera"):
        assert (f"'{name}'; not available in this build" in out) == (name not in PIPELINES)


def test_control_mode_needs_its_pipeline(tmp_path, monkeypatch, capsys):
    p = _variant(tmp_path, "pipelines: [lidar_cloud, rows_lidar, rows_camera]",
                 "pipelines: [lidar_cloud, rows_camera]")
    rc, _, err = _check(p, monkeypatch, capsys)
    assert rc == 2 and "control.mode" in err and "rows_lidar" in err


def test_two_drives_with_one_node_id_on_one_bus(tmp_path, monkeypatch, capsys):
    p, err = _refused(tmp_path, "options: {node_id: 3,", "options: {node_id: 2,",
                      monkeypatch, capsys)
    assert "devices.right_drive.options.node_id" in err and "left_drive" in err
    # the same ID on another bus is no conflict
    other = tmp_path / "other.yaml"
    other.write_text(p.read_text().replace(
        "can0?bitrate=500000\n    options: {node_id: 2, eds: agrihil_cia402_servo.eds, gear_ratio: 50.0, "
        "encoder_cpr: 4096}\ndrive", "can1?bitrate=500000\n    options: {node_id: 2, eds: "
        "agrihil_cia402_servo.eds, gear_ratio: 50.0, encoder_cpr: 4096}\ndrive"))
    assert "can1" in other.read_text()
    rc, _, err = _check(other, monkeypatch, capsys)
    assert rc == 0, err


def test_latin1_file_is_refused_in_one_line(tmp_path, monkeypatch, capsys):
    p = tmp_path / "v.yaml"
    p.write_bytes(RICE.read_bytes().replace(b"# Rice weeding robot", "# Reisjäter".encode("latin-1")))
    rc, _, err = _check(p, monkeypatch, capsys)
    assert rc == 2 and "Traceback" not in err
    assert "(encoding) (line 1): byte 0xe4 is not UTF-8" in err


def test_record_refuses_what_config_check_refuses(tmp_path):
    from hil_tests.inproc_cli import agrihil  # in-process: refused before anything opens

    p = _variant(tmp_path, "ttyUSB1?baudrate=115200", "ttyUSB1?baudrate=11520O")
    r = agrihil("record", "--config", str(p), "--out", str(tmp_path / "run"), "--duration", "1")
    assert r.returncode == 2 and "Traceback" not in r.stderr
    assert "devices.gnss.url" in r.stderr and "is not a number" in r.stderr
    assert not (tmp_path / "run").exists()
