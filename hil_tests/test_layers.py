"""Imports point one way, down the layers of DESIGN.md, with no circles."""

from __future__ import annotations

import ast
from pathlib import Path

PKG = Path(__file__).resolve().parents[1] / "agrihil"
BOTTOM = {"messages", "clock", "config", "runtime", "figures", "errors", "geodesy",
          "calibration_file"}
MIDDLE = {"drivers", "fusion", "perception", "control"}
TOP = {"logging", "stack", "sim", "batch", "calibration", "commands", "cli", "__main__"}
RANK = {**{m: 0 for m in BOTTOM}, **{m: 1 for m in MIDDLE}, **{m: 2 for m in TOP}}
# DESIGN.md: perception sits above fusion and may use its geometry (never the reverse)
ABOVE = {("perception", "fusion")}


def _module_name(path: Path) -> str:
    rel = path.relative_to(PKG.parent).with_suffix("")
    parts = list(rel.parts)
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join(parts)


def _imports(path: Path) -> set[str]:
    tree = ast.parse(path.read_text())
    me = _module_name(path).split(".")
    is_pkg = path.name == "__init__.py"
    found: set[str] = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            found |= {a.name for a in node.names if a.name.startswith("agrihil")}
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = me if is_pkg else me[:-1]
                base = base[: len(base) - (node.level - 1)]
                mod = ".".join(base + ([node.module] if node.module else []))
            else:
                mod = node.module or ""
            if mod.startswith("agrihil"):
                found.add(mod)
                found |= {f"{mod}.{a.name}" for a in node.names}
    return found


def _modules() -> dict[str, set[str]]:
    mods = {_module_name(p): _imports(p) for p in PKG.rglob("*.py")}
    known = set(mods)
    return {m: {i for i in imps if i in known and i != m} for m, imps in mods.items()}


def _area(mod: str) -> str:
    parts = mod.split(".")
    return parts[1] if len(parts) > 1 else "agrihil"


def _violations(graph: dict[str, set[str]]) -> list[str]:
    bad = []
    for mod, imps in graph.items():
        a = _area(mod)
        if a not in RANK:
            continue
        for imp in imps:
            b = _area(imp)
            if b == a or b not in RANK or (a, b) in ABOVE:
                continue
            if RANK[b] > RANK[a] or (RANK[a] == RANK[b] == 1):
                bad.append(f"{mod} imports {imp}")
    return bad


def test_the_check_sees_a_wrong_import():
    graph = {"agrihil.drivers.x": {"agrihil.sim.world"}, "agrihil.fusion.y": {"agrihil.control.z"},
             "agrihil.sim.world": {"agrihil.drivers.x"}}
    graph["agrihil.fusion.w"] = {"agrihil.perception.rows"}
    assert _violations(graph) == ["agrihil.drivers.x imports agrihil.sim.world",
                                  "agrihil.fusion.y imports agrihil.control.z",
                                  "agrihil.fusion.w imports agrihil.perception.rows"]


def test_imports_point_down():
    bad = _violations(_modules())
    assert not bad, "imports that point up or sideways:\n" + "\n".join(sorted(bad))


def test_no_import_cycles():
    graph = _modules()
    state: dict[str, int] = {}
    stack: list[str] = []
    cycles: list[str] = []

    def visit(m: str) -> None:
        state[m] = 1
        stack.append(m)
        for n in sorted(graph.get(m, ())):
            # a package importing its own submodules (re-exports) is not a circle
            if n.startswith(m + "."):
                continue
            if state.get(n) == 1:
                cycles.append(" -> ".join(stack[stack.index(n):] + [n]))
            elif n not in state:
                visit(n)
        stack.pop()
        state[m] = 2

    for m in sorted(graph):
        if m not in state:
            visit(m)
    assert not cycles, "import circles:\n" + "\n".join(cycles)
