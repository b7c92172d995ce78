"""Measured figures, printed as a table for people and as one JSON object for machines.

DESIGN.md "Figures": every command that measures something (eval, bench, demo, replay,
calibrate) prints a table and, with ``--json`` or in its ``summary.json``, one object
``{"command", "inputs", "figures": {name_unit: value}, "by_method": {method: {...}}}``.
Names are snake_case and end in their unit (``_m``, ``_ms``, ``_hz``, ``_count``, ...).
"""

from __future__ import annotations

import json
import math
import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

UNITS = ("_m", "_mm", "_cm", "_deg", "_rad", "_s", "_ms", "_us", "_ns", "_fps", "_hz", "_pct",
         "_count", "_ratio", "_mps", "_mps2", "_px", "_ppm", "_mb", "_mbps", "_bytes", "_x")
_NAME = re.compile(r"^[a-z][a-z0-9_]*$")


def check_name(name: str) -> str:
    if not _NAME.match(name) or not name.endswith(UNITS):
        raise ValueError(f"figure name {name!r} must be snake_case and end in a unit "
                         f"({', '.join(UNITS)})")
    return name


def _clean(value: Any) -> Any:
    if isinstance(value, float) and not math.isfinite(value):
        return None  # JSON has no NaN; null means "not measured"
    return value


@dataclass
class Figures:
    command: str
    inputs: dict[str, Any] = field(default_factory=dict)
    figures: dict[str, Any] = field(default_factory=dict)
    by_method: dict[str, dict[str, Any]] = field(default_factory=dict)

    def add(self, name: str, value: float | int, method: str | None = None) -> None:
        check_name(name)
        if method is None:
            self.figures[name] = value
        else:
            self.by_method.setdefault(method, {})[name] = value

    def to_dict(self) -> dict[str, Any]:
        return {
            "command": self.command,
            "inputs": self.inputs,
            "figures": {k: _clean(v) for k, v in self.figures.items()},
            "by_method": {m: {k: _clean(v) for k, v in f.items()} for m, f in self.by_method.items()},
        }

    def to_json(self) -> str:
        return json.dumps(self.to_dict(), sort_keys=False)

    def write(self, path: str | Path) -> None:
        Path(path).write_text(json.dumps(self.to_dict(), indent=2) + "\n")

    def table(self) -> Any:
        """A rich Table: one row per figure, and one column per method when there are methods;
        figures of the whole run then have their own column, never a method's."""
        from rich.table import Table

        t = Table(title=self.command)
        if self.by_method:
            names = sorted({n for f in self.by_method.values() for n in f})
            t.add_column("figure")
            if self.figures:
                t.add_column("whole run", justify="right")
            for m in self.by_method:
                t.add_column(m, justify="right")
            run = [""] if self.figures else []
            for n, v in self.figures.items():
                t.add_row(n, _fmt(v), *([""] * len(self.by_method)))
            for n in names:
                t.add_row(n, *run, *(_fmt(self.by_method[m].get(n)) for m in self.by_method))
        else:
            t.add_column("figure")
            t.add_column("value", justify="right")
            for n, v in self.figures.items():
                t.add_row(n, _fmt(v))
        return t

    def print(self, as_json: bool = False) -> None:
        if as_json:
            print(self.to_json())
            return
        console().print(self.table())


def console(stderr: bool = False) -> Any:
    """A rich Console for tables and reports: the terminal's width on a terminal; piped into a
    file or CI log there is no width to cut to, so names and URLs are printed whole."""
    import sys

    from rich.console import Console

    stream = sys.stderr if stderr else sys.stdout
    return Console(stderr=stderr, width=None if stream.isatty() else 100_000)


def _fmt(v: Any) -> str:
    if v is None:
        return "—"
    if isinstance(v, float):
        if not math.isfinite(v):
            return "—"
        return f"{v:.4g}" if abs(v) < 1e5 else f"{v:,.0f}"
    return str(v)
