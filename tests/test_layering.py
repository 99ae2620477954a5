"""The package's layers: the mission model and the wire layer load without the planner, and no module
imports another that imports it back (at the top or inside a function)."""

from __future__ import annotations

import ast
import subprocess
import sys
from pathlib import Path

PKG = Path(__file__).resolve().parents[1] / "gcs_planner"
PLANNER = {"coordinate", "search", "assign", "contraction", "sssp", "network", "mission", "trajectory",
           "export", "scenario"}
HEAVY = ("scipy", "shapely", "pyproj", "numba")


def _module_name(path: Path) -> str:
    rel = path.relative_to(PKG.parent).with_suffix("")
    parts = list(rel.parts)
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join(parts)


def _imports(path: Path) -> set[str]:
    """Every gcs_planner module ``path`` imports, anywhere in the file."""
    name = _module_name(path)
    return _imports_in(path.read_text(), name if path.name == "__init__.py" else name.rsplit(".", 1)[0])


def _imports_in(text: str, package: str) -> set[str]:
    found = set()
    for node in ast.walk(ast.parse(text)):
        if isinstance(node, ast.Import):
            found.update(a.name for a in node.names if a.name.startswith("gcs_planner"))
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.split(".")
                base = base[: len(base) - (node.level - 1)]
                mod = ".".join(base + ([node.module] if node.module else []))
            else:
                mod = node.module or ""
            if not mod.startswith("gcs_planner"):
                continue
            for a in node.names:  # "from . import sssp" names a module
                sub = f"{mod}.{a.name}"
                found.add(sub if (PKG.parent / (sub.replace(".", "/") + ".py")).exists()
                          or (PKG.parent / sub.replace(".", "/")).is_dir() else mod)
    return found


def _cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """Import cycles between modules; a package's __init__ importing its own submodules is not one."""
    state: dict[str, int] = {}
    cycles = []

    def related(a, b):
        return a.startswith(b + ".") or b.startswith(a + ".")

    def visit(m, stack):
        state[m] = 1
        for n in sorted(graph.get(m, ())):
            if n not in graph or n == m or related(m, n):
                continue
            if state.get(n) == 1:
                cycles.append(stack[stack.index(n):] + [n])
            elif not state.get(n):
                visit(n, stack + [n])
        state[m] = 2

    for m in sorted(graph):
        if not state.get(m):
            visit(m, [m])
    return cycles


def test_no_import_cycle_even_inside_functions():
    graph = {_module_name(p): _imports(p) for p in PKG.rglob("*.py")}
    assert not _cycles(graph), _cycles(graph)


def test_the_cycle_check_sees_imports_inside_functions():
    inner = "import numpy\n\ndef f():\n    from . import sssp\n    from .arrays import read_only\n"
    assert _imports_in(inner, "gcs_planner") == {"gcs_planner.sssp", "gcs_planner.arrays"}
    graph = {"gcs_planner.a": {"gcs_planner.b"}, "gcs_planner.b": {"gcs_planner.c"},
             "gcs_planner.c": {"gcs_planner.a"}, "gcs_planner.p": {"gcs_planner.p.q"}, "gcs_planner.p.q": set()}
    assert _cycles(graph) == [["gcs_planner.a", "gcs_planner.b", "gcs_planner.c", "gcs_planner.a"]]


def _loaded_by(statement: str) -> set[str]:
    code = f"import sys; {statement}; print('\\n'.join(sorted(sys.modules)))"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    return set(out.split())


def test_wire_layer_loads_no_planner_and_no_heavy_library():
    loaded = _loaded_by("import gcs_planner.mavlink.encode")
    ours = {m.split(".")[1] for m in loaded if m.startswith("gcs_planner.")}
    assert not ours & PLANNER, sorted(ours & PLANNER)
    assert not [m for m in loaded if m.split(".")[0] in HEAVY]
    assert "gcs_planner.items" in loaded  # the check looks at the right process


def test_mission_model_is_dependency_free():
    loaded = _loaded_by("import gcs_planner.items")
    assert not [m for m in loaded if m.split(".")[0] in HEAVY + ("numpy", "pymavlink")]
    assert {m for m in loaded if m.startswith("gcs_planner.")} <= {"gcs_planner.items", "gcs_planner.errors",
                                                                 "gcs_planner.outcome"}


def test_live_control_does_not_reach_into_planning():
    for mod in ("fly", "mavlink/follow"):
        imported = _imports(PKG / f"{mod}.py")
        assert not {m for m in imported if m.split(".")[1] in PLANNER - {"scenario"}}, (mod, imported)
