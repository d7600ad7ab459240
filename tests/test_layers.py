"""The house's layers: imports point one way, and a world fact is written once.

``schemas`` (contracts) -> ``services`` (runtime, shared models) -> the five service packages
(none imports another) -> ``ballcatch`` (the app). Imports are read with ``ast``
(:mod:`tests.levels`), lazy ones inside functions included.
"""

from __future__ import annotations

import re
from pathlib import Path

from tests.levels import ROOT, module_name, project_imports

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
