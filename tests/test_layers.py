"""The house's layers: imports point one way, and a world fact is written once.

``schemas`` (contracts) -> ``services`` (runtime, shared models) -> the five service packages
(none imports another) -> ``ballcatch`` (the app). Inside ``ballcatch`` the modules import each
other without a cycle. Imports are read with ``ast`` (:mod:`tests.levels`), lazy ones inside
functions included, and dynamic ones (``importlib.import_module``, ``__import__``) by their
string literal: a dynamic import without one is a violation of its own, since no test could
see where it points.
"""

from __future__ import annotations

import re
from pathlib import Path

from tests.levels import ROOT, dynamic_imports, module_file, module_name, project_imports

SERVICE_PACKAGES = ("vision_service", "estimator_service", "controller_service",
                    "robot_bridge", "sim_service")
LAYER = {"schemas": 0, "services": 1, **dict.fromkeys(SERVICE_PACKAGES, 2), "ballcatch": 3}


def _files(pkg: str) -> list[Path]:
    return sorted((ROOT / pkg).rglob("*.py"))


def _file_violations(pkg: str, f: Path, name: str) -> list[str]:
    """What the file ``f`` of package ``pkg`` (module ``name``) imports against the layers."""
    level, out = LAYER[pkg], []
    for imp in sorted(project_imports(f)):
        top = imp.split(".")[0]
        if top == "tests":
            out.append(f"{name} imports the tests ({imp})")
        elif top != pkg and LAYER[top] > level:
            out.append(f"{name} (layer {level}) imports {imp} (layer {LAYER[top]})")
        elif top != pkg and LAYER[top] == level == 2:
            out.append(f"{name} imports another service: {imp}")
    return out


def _violations() -> list[str]:
    return [v for pkg in LAYER for f in _files(pkg)
            for v in _file_violations(pkg, f, module_name(f))]


def test_imports_point_down_and_services_do_not_import_each_other() -> None:
    """No module imports from a higher layer, nor one service package another."""
    assert _violations() == []


def test_the_walker_sees_a_violation(tmp_path: Path) -> None:
    """The check can fail: an upward import, a lazy one too, and a sideways one are found."""
    probe = tmp_path / "probe.py"
    probe.write_text("import schemas.base\n\ndef f():\n    from ballcatch.cli import main\n"
                     "    from estimator_service.core import prior_estimate\n"
                     "    return main, prior_estimate\n")
    assert _file_violations("services", probe, "probe") == [
        "probe (layer 1) imports ballcatch.cli (layer 3)",
        "probe (layer 1) imports estimator_service.core (layer 2)",
    ]
    assert _file_violations("vision_service", probe, "probe") == [
        "probe (layer 2) imports ballcatch.cli (layer 3)",
        "probe imports another service: estimator_service.core",
    ]


def _unseen_imports(files: list[Path]) -> list[str]:
    """The dynamic imports of ``files`` whose target is not a string literal."""
    return [f"{module_name(f) if f.is_relative_to(ROOT) else f.name}:{line} imports a module "
            "named at run time" for f in files for line, target in dynamic_imports(f)
            if target is None]


def test_every_dynamic_import_names_its_module() -> None:
    """No ``importlib.import_module(x)`` / ``__import__(x)`` with ``x`` not a literal."""
    assert _unseen_imports([f for pkg in LAYER for f in _files(pkg)]) == []


def test_the_walker_sees_dynamic_imports(tmp_path: Path) -> None:
    """A literal dynamic import is an import like any other; one from a variable is refused."""
    probe = tmp_path / "probe.py"
    probe.write_text("import importlib\n\ndef f(name):\n"
                     "    a = importlib.import_module('ballcatch.cli')\n"
                     "    b = __import__('estimator_service.core')\n"
                     "    return a, b, importlib.import_module(name)\n")
    assert _file_violations("services", probe, "probe") == [
        "probe (layer 1) imports ballcatch.cli (layer 3)",
        "probe (layer 1) imports estimator_service.core (layer 2)",
    ]
    assert _unseen_imports([probe]) == ["probe.py:6 imports a module named at run time"]


def _app_graph(files: list[Path]) -> dict[str, set[str]]:
    """Module -> the modules of ``ballcatch`` it imports (packages' ``__init__`` left out)."""
    graph: dict[str, set[str]] = {}
    for f in files:
        me = module_name(f)
        deps = set()
        for imp in project_imports(f):
            target = module_file(imp)
            if imp.split(".")[0] == "ballcatch" and target is not None \
                    and target.name != "__init__.py":
                deps.add(module_name(target))
        graph[me] = deps - {me}
    return graph


def import_cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """The import cycles of ``graph``: each strongly connected part of two or more modules."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    cycles: list[list[str]] = []

    def visit(v: str) -> None:  # Tarjan's algorithm
        index[v] = low[v] = len(index)
        stack.append(v)
        for w in sorted(graph.get(v, ())):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            part = []
            while True:
                w = stack.pop()
                part.append(w)
                if w == v:
                    break
            if len(part) > 1:
                cycles.append(sorted(part))

    for v in sorted(graph):
        if v not in index:
            visit(v)
    return sorted(cycles)


def test_the_app_modules_import_each_other_without_a_cycle() -> None:
    """No module of ``ballcatch`` reaches itself through the others (lazy imports count)."""
    assert import_cycles(_app_graph(_files("ballcatch"))) == []


def test_the_cycle_check_sees_a_cycle() -> None:
    """The check can fail: a cycle of three through a lazy import, next to an acyclic part."""
    graph = {"a": {"b"}, "b": {"c"}, "c": {"a", "d"}, "d": set(), "e": {"d"}}
    assert import_cycles(graph) == [["a", "b", "c"]]
    assert import_cycles({"x": {"y"}, "y": {"x"}, "z": {"x"}}) == [["x", "y"]]


GRAVITY_LITERAL = re.compile(r"9\.8\d*")


def test_gravity_is_written_once_in_the_code() -> None:
    """The only gravity literal of the project's code is the WorldConfig's default."""
    hits = []
    for pkg in LAYER:
        for f in _files(pkg):
            for n, line in enumerate(f.read_text().splitlines(), 1):
                if GRAVITY_LITERAL.search(line):
                    hits.append(f"{f.relative_to(ROOT)}:{n}")
    assert hits == ["services/world.py:" + str(_world_gravity_line())], hits


def _world_gravity_line() -> int:
    lines = (ROOT / "services" / "world.py").read_text().splitlines()
    return next(i for i, line in enumerate(lines, 1) if line.lstrip().startswith("gravity:"))
