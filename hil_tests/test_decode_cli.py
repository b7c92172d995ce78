"""`agrihil decode` on garbage: errors counted and summarised (the first few shown, escaped),
exit 1 when nothing decoded; a good capture with some garbage still decodes, exit 0."""

from __future__ import annotations

import random
import sys

import pytest

from agrihil import cli
from agrihil.drivers.gnss import nmea


def _decode(monkeypatch, capsys, *args: str) -> tuple[int, str, str]:
    monkeypatch.setattr(sys, "argv", ["agrihil", "decode", *args])
    with pytest.raises(SystemExit) as exc:
        cli.main()
        raise SystemExit(0)
    out = capsys.readouterr()
    return exc.value.code, out.out, out.err


@pytest.mark.parametrize("kind", ["nmea", "ubx", "scip", "xbus"])
def test_random_bytes_are_summarised_and_exit_1(kind, tmp_path, monkeypatch, capsys):
    f = tmp_path / "random.bin"
    f.write_bytes(random.Random(7).randbytes(200_000).replace(b"\n", b"$\n"))
    rc, out, err = _decode(monkeypatch, capsys, kind, str(f))
    assert rc == 1, err
    lines = out.splitlines()
    assert len(lines) <= 5 and all(ln.startswith("error") for ln in lines)
    assert all(32 <= ord(c) < 127 for c in out.replace("\n", ""))  # binary is escaped
    assert "nothing decoded" in err and "byte(s) skipped" in err


def test_many_errors_counted_first_few_shown(tmp_path, monkeypatch, capsys):
    good = nmea.with_checksum("GPGGA,120000.00,4807.0380,N,01131.0000,E,4,12,0.9,545.4,M,46.9,M,1.0,0031")
    bad = good.replace(b"4807", b"4808")
    f = tmp_path / "mixed.nmea"
    f.write_bytes(bad * 300 + good + b"\x00\x01\xff" * 100)
    rc, out, err = _decode(monkeypatch, capsys, "nmea", str(f), "--json", "--errors", "3")
    assert rc == 0
    kinds = [ln.split('"kind":"')[1].split('"')[0] for ln in out.splitlines()]
    assert kinds == ["error"] * 3 + ["fix"]
    assert "fix=1; 300 error(s), first 3 shown" in err


def test_empty_file_exits_1(tmp_path, monkeypatch, capsys):
    f = tmp_path / "empty.log"
    f.write_bytes(b"")
    rc, _, err = _decode(monkeypatch, capsys, "xbus", str(f))
    assert rc == 1 and "nothing decoded" in err
