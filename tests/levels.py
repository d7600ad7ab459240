"""What a module imports, read with ``ast`` (no import is executed).

Used by the layer test (which package may import which) and by ``conftest`` (a test module is
a unit test when nothing it reaches, through the project's own modules, imports Zenoh or
MuJoCo). Every ``import`` statement counts, also those inside functions, and every dynamic
import whose target is a string literal (``importlib.import_module("a.b")``,
``__import__("a.b")``); :func:`dynamic_imports` lists them all, those without a literal too.
"""

from __future__ import annotations

import ast
from functools import cache
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
PROJECT = ("schemas", "services", "vision_service", "estimator_service", "controller_service",
           "robot_bridge", "sim_service", "ballcatch", "tests")
HEAVY = frozenset({"zenoh", "mujoco", "subprocess", "multiprocessing"})
"""What makes a test a system test: Zenoh, MuJoCo, or other processes."""


@cache
def module_file(name: str) -> Path | None:
    """The file of a project module (``a.b`` -> a/b.py or a/b/__init__.py), else None."""
    base = ROOT.joinpath(*name.split("."))
    for p in (base.with_suffix(".py"), base / "__init__.py"):
        if p.is_file():
            return p
    return None


def module_name(path: Path) -> str:
    """The dotted name of a project file."""
    rel = path.resolve().relative_to(ROOT).with_suffix("")
    parts = rel.parts[:-1] if rel.name == "__init__" else rel.parts
    return ".".join(parts)


DYNAMIC_IMPORTERS = frozenset({"import_module", "__import__"})
"""Functions that import a module named by a string (``importlib.import_module``)."""


def _dynamic_target(node: ast.AST) -> tuple[bool, str | None]:
    """(is a dynamic import, its target when a string literal, else None)."""
    if not isinstance(node, ast.Call):
        return False, None
    f = node.func
    name = f.attr if isinstance(f, ast.Attribute) else f.id if isinstance(f, ast.Name) else ""
    if name not in DYNAMIC_IMPORTERS:
        return False, None
    arg = node.args[0] if node.args else None
    if isinstance(arg, ast.Constant) and isinstance(arg.value, str):
        return True, arg.value
    return True, None


@cache
def dynamic_imports(path: Path) -> tuple[tuple[int, str | None], ...]:
    """Each dynamic import of the file: (line, target; None where it is not a literal)."""
    tree = ast.parse(path.read_text(), str(path))
    out = []
    for node in ast.walk(tree):
        dynamic, target = _dynamic_target(node)
        if dynamic:
            out.append((node.lineno, target))
    return tuple(sorted(out, key=lambda t: (t[0], t[1] or "")))


@cache
def imports_of(path: Path) -> frozenset[str]:
    """Absolute names imported by the file (``from a import b`` gives ``a`` and ``a.b``)."""
    tree = ast.parse(path.read_text(), str(path))
    try:
        me = module_name(path)
    except ValueError:  # a file outside the project (a probe of the layer test)
        me = ""
    pkg = me if path.name == "__init__.py" else me.rsplit(".", 1)[0]
    out: set[str] = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            out.update(a.name for a in node.names)
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = pkg.split(".")
                base = base[: len(base) - node.level + 1]
                mod = ".".join([*base, node.module] if node.module else base)
            else:
                mod = node.module or ""
            out.add(mod)
            out.update(f"{mod}.{a.name}" for a in node.names)
        elif (isinstance(node, ast.Call) and isinstance(node.func, ast.Attribute)
              and node.func.attr == "importorskip" and node.args
              and isinstance(node.args[0], ast.Constant) and isinstance(node.args[0].value, str)):
            out.add(node.args[0].value)  # pytest.importorskip("name")
        else:
            _, target = _dynamic_target(node)
            if target is not None:  # importlib.import_module("a.b"), __import__("a.b")
                out.add(target)
    return frozenset(out)


def project_imports(path: Path) -> set[str]:
    """The project modules (existing files) the file imports."""
    return {n for n in imports_of(path) if n.split(".")[0] in PROJECT and module_file(n)}


@cache
def _edges(path: Path) -> tuple[frozenset[Path], frozenset[str]]:
    """(project files the file makes run, top-level third-party names it imports itself).

    The project files include each package's ``__init__`` on the way to a module.
    """
    files: set[Path] = set()
    third: set[str] = set()
    for name in imports_of(path):
        top = name.split(".")[0]
        if top in PROJECT:
            parts = name.split(".")
            for i in range(1, len(parts) + 1):  # the module, and each package's __init__
                f = module_file(".".join(parts[:i]))
                if f is not None:
                    files.add(f.resolve())
        else:
            third.add(top)
    return frozenset(files), frozenset(third)


@cache
def third_party_closure(path: Path) -> frozenset[str]:
    """Top-level third-party names reached from the file through project modules."""
    seen: set[Path] = set()
    todo = [path.resolve()]
    out: set[str] = set()
    while todo:
        p = todo.pop()
        if p in seen:
            continue
        seen.add(p)
        files, third = _edges(p)
        out |= third
        todo.extend(files - seen)
    return frozenset(out)


def is_unit_module(path: Path) -> bool:
    """True when nothing the test module reaches imports Zenoh, MuJoCo or processes."""
    return not (third_party_closure(path.resolve()) & HEAVY)
