"""The shape of ``sim_fleet``: dependencies pointing one way, no facades (no cycles: tests/test_import_cycles.py).

Read from the source by ``import_graph`` (every ``import``, module level or inside a function;
``TYPE_CHECKING`` blocks aside), so a lazy import inside a function cannot hide a wrong arrow.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest
from import_graph import import_graph, module_files

ROOT = Path(__file__).resolve().parents[2]
PACKAGE = ROOT / "sim_fleet"

RANK = {
    "robots": 0, "terrains": 0, "report": 0, "sensors": 0, "truth_kernel": 0,
    "world": 1, "control": 1, "truth": 1, "plots": 1,
    "scout": 2, "evaluate": 2, "settings": 2,
    "fleet": 3, "tune": 3,
    "acceptance": 4, "experiments": 4, "slip_tuning": 4,
    "cli": 5,
}
"""Layers inside sim_fleet: a module imports only from lower layers or from its own subpackage."""


MODULES = module_files(packages=("sim_fleet",))
GRAPH = {name: {t for t in targets if MODULES[t].name != "__init__.py"}
         for name, targets in import_graph(MODULES).items()}
"""sim_fleet's modules and the sim_fleet modules (files, not package inits) each one imports."""


def _top(name: str) -> str:
    return name.split(".")[1]


def test_every_module_has_a_layer() -> None:
    assert {_top(n) for n in MODULES if n != "sim_fleet"} <= set(RANK)


@pytest.mark.parametrize("name", sorted(n for n in MODULES if n != "sim_fleet" and not n.endswith("__main__")))
def test_dependencies_point_down(name: str) -> None:
    """robots / terrains <- world / control / truth <- scout <- fleet <- the programs."""
    for target in GRAPH[name]:
        same_package = _top(target) == _top(name) and "." in name.removeprefix("sim_fleet.")
        assert same_package or RANK[_top(target)] < RANK[_top(name)], f"{name} imports {target}"


def test_nothing_imports_an_entry_point() -> None:
    for name, targets in GRAPH.items():
        assert not any(t.endswith("__main__") for t in targets), name


def test_package_inits_hold_no_code() -> None:
    """A package ``__init__`` is a docstring: names live in exactly one module (no re-exports)."""
    for path in PACKAGE.rglob("__init__.py"):
        body = ast.parse(path.read_text()).body
        assert all(isinstance(s, ast.Expr) and isinstance(s.value, ast.Constant) for s in body), path


def test_agent_and_schemas_never_import_sim_fleet() -> None:
    graph = import_graph(module_files())
    for name, targets in graph.items():
        if name.split(".")[0] in ("agent", "schemas"):
            assert not any(t.startswith("sim_fleet") for t in targets), f"{name} imports {targets}"
