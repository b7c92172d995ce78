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
