import json

import pytest

from agrihil.figures import Figures, check_name


def test_names_need_units():
    assert check_name("lateral_offset_p95_m")
    for bad in ("lateralOffset_m", "offset", "offset_meters", "_m"):
        with pytest.raises(ValueError):
            check_name(bad)


def test_json_shape_and_nan_is_null(capsys):
    f = Figures("bench", inputs={"n": 3})
    f.add("decode_rate_hz", 1200.5)
    f.add("decode_rate_hz", 900.0, method="pynmea2")
    f.add("error_m", float("nan"))
    f.print(as_json=True)
    d = json.loads(capsys.readouterr().out)
    assert d == {"command": "bench", "inputs": {"n": 3},
                 "figures": {"decode_rate_hz": 1200.5, "error_m": None},
                 "by_method": {"pynmea2": {"decode_rate_hz": 900.0}}}


def _cells(text: str, name: str) -> list[str]:
    line = next(ln for ln in text.splitlines() if f" {name} " in ln)
    return [c.strip() for c in line.split("│")[1:-1]]


def test_whole_run_figures_have_their_own_column(capsys):
    f = Figures("demo")
    f.add("wall_time_s", 12.5)
    f.add("frames_count", 100, method="front_lidar")
    f.add("frames_count", 400, method="ahrs")
    f.print()
    out = capsys.readouterr().out
    header = _cells(out.replace("┃", "│"), "figure")
    assert header == ["figure", "whole run", "front_lidar", "ahrs"]
    assert _cells(out, "wall_time_s") == ["wall_time_s", "12.5", "", ""]
    assert _cells(out, "frames_count") == ["frames_count", "", "100", "400"]


def test_tables_print_whole_when_not_on_a_terminal(capsys):
    f = Figures("replay")
    devices = [f"device_with_a_long_name_{i}" for i in range(10)]
    for d in devices:
        f.add("timestamp_error_against_truth_p95_ms", 1.25, method=d)
    f.print()
    out = capsys.readouterr().out
    assert all(d in out for d in devices)
    assert "timestamp_error_against_truth_p95_ms" in out and "…" not in out


def test_config_check_prints_long_urls_whole(tmp_path):
    from hil_tests.inproc_cli import agrihil

    url = ("serial:///dev/serial/by-id/usb-Hokuyo_Data_Flex_for_USB_URG-Series_USB_Driver-if00"
           "?baudrate=115200")
    cfg = tmp_path / "v.yaml"
    cfg.write_text("name: x\nkind: differential\ndimensions: {length_m: 1, width_m: 1, "
                   f"track_m: 1, wheel_radius_m: 0.1}}\ndevices:\n  front_lidar_scanner: "
                   f"{{driver: hokuyo, url: '{url}'}}\n")
    r = agrihil("config", "check", str(cfg))  # as piped: not a terminal, rich's default width
    assert r.returncode == 0, r.stderr
    assert url in r.stdout and "front_lidar_scanner" in r.stdout
