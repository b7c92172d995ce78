"""Every usage mistake, on every subcommand, is one error line plus a usage hint and exit 2.

The subcommands are enumerated from the app itself, so a new one is covered without editing
this file. Usage errors are raised while arguments are parsed, before a command body runs, so
the commands are called in-process (fast) through the same ``main()`` the console script uses.
"""

from __future__ import annotations

import sys
from collections.abc import Iterator

import pytest
import typer.main

from agrihil import cli


def _leaves(cmd, path: tuple[str, ...] = ()) -> Iterator[tuple[tuple[str, ...], object]]:
    subs = getattr(cmd, "commands", None)
    if subs:
        yield path, cmd
        for name, sub in subs.items():
            yield from _leaves(sub, path + (name,))
    else:
        yield path, cmd


COMMANDS = list(_leaves(typer.main.get_command(cli.app)))


def _annotation(param) -> object:
    td = getattr(param, "type_descriptor", None)
    return getattr(td, "annotation", None)


def _value_option(cmd):
    return next((p for p in cmd.params if p.param_type_name == "option" and not p.is_flag
                 and not p.name.startswith("help")), None)


def _cases(path, cmd) -> Iterator[tuple[str, list[str]]]:
    if getattr(cmd, "commands", None):
        yield "missing", list(path)                       # a group without its subcommand
        yield "bad", [*path, "nosuchcmd"]
        return
    if any(p.required for p in cmd.params):
        yield "missing", list(path)
    elif (opt := _value_option(cmd)) is not None:
        yield "missing", [*path, opt.opts[0]]             # an option without its value
    numeric = next((p for p in cmd.params if p.param_type_name == "option"
                    and _annotation(p) in (int, float)), None)
    if numeric is not None:
        yield "bad", [*path, numeric.opts[0], "abc"]
    yield "bad", [*path, "--no-such-option"]


CASES = [(f"{' '.join(path) or 'agrihil'}:{kind}:{' '.join(argv)}", argv)
         for path, cmd in COMMANDS for kind, argv in _cases(path, cmd)]


@pytest.mark.parametrize("argv", [a for _, a in CASES], ids=[i for i, _ in CASES])
def test_usage_mistake_is_one_line_and_exit_2(argv, monkeypatch, capsys):
    monkeypatch.setattr(sys, "argv", ["agrihil", *argv])
    with pytest.raises(SystemExit) as exc:
        cli.main()
    err = capsys.readouterr().err
    assert exc.value.code == 2, err
    assert "Traceback" not in err
    lines = err.strip().splitlines()
    assert len(lines) == 2, err
    assert lines[0].startswith("error: agrihil")
    assert "--help" in lines[1]


def test_every_subcommand_is_covered():
    names = {" ".join(p) for p, _ in COMMANDS}
    assert {"info", "decode nmea", "emulate motor", "config check", "sim"} <= names
    assert len(CASES) >= 2 * len(COMMANDS)


def test_unknown_command_as_a_user_types_it():
    import subprocess

    r = subprocess.run([sys.executable, "-m", "agrihil", "nosuchcmd"], capture_output=True,
                       text=True)
    assert r.returncode == 2
    assert r.stderr.splitlines()[0] == "error: agrihil: No such command 'nosuchcmd'."


@pytest.mark.parametrize("argv", [["demo", "--render-scale", "0"],
                                  ["sim", "maize", "--out", "unused", "--render-scale", "1.5"]])
def test_a_render_scale_outside_0_to_1_is_one_line_and_exit_2(argv, tmp_path, monkeypatch,
                                                              capsys):
    monkeypatch.chdir(tmp_path)
    monkeypatch.setattr(sys, "argv", ["agrihil", *argv])
    with pytest.raises(SystemExit) as exc:
        cli.main()
    err = capsys.readouterr().err
    assert exc.value.code == 2, err
    assert err.strip().splitlines()[0].startswith("error: --render-scale")
    assert not (tmp_path / "runs").exists() and not (tmp_path / "unused").exists()
