"""Each fact is declared once: a stream, a service, a world constant, the local router.

- a stream: :data:`schemas.streams.STREAMS` holds each key tail once, and the tables read
  from it (message types, QoS, access control, key helpers) hold nothing it lacks;
- a service: :data:`ballcatch.topology.SERVICES` holds each name once, and the launcher's,
  the builders', the roles', the config reference's and the command line's lists of
  services, roles and profiles are the registry's (or :data:`services.builder.PROFILES`);
- a world constant (the ball's radius and drag constant, gravity: ``tests/test_layers.py``)
  is written in :mod:`services.world` only;
- the local router's port and the local credentials' folder are written once
  (:data:`services.zenoh_config.DEFAULT_PORT`, :data:`ballcatch.topology.LOCAL_SECRETS`).

The source scans are pure (``ast``, nothing imported); each has a probe that shows it can
fail.
"""

from __future__ import annotations

import ast
from collections import Counter
from pathlib import Path

from tests.levels import ROOT

PACKAGES = ("schemas", "services", "vision_service", "estimator_service",
            "controller_service", "robot_bridge", "sim_service", "ballcatch", "scripts")


def _files() -> list[Path]:
    return sorted(f for pkg in PACKAGES for f in (ROOT / pkg).rglob("*.py"))


def _twice(items: list[str]) -> list[str]:
    return sorted(k for k, n in Counter(items).items() if n > 1)


# ---------------------------------------------------------------------------- streams
def test_every_stream_is_declared_once():
    """No key tail twice; one message type per family; the derived tables are the table's."""
    from ballcatch.topics import MESSAGE_TYPES
    from schemas.streams import STREAMS

    assert _twice([s.tail for s in STREAMS]) == []
    types: dict[str, set[type]] = {}
    for s in STREAMS:
        if s.message is not None:
            types.setdefault(s.pattern, set()).add(s.message)
    assert {p: next(iter(t)) for p, t in types.items() if len(t) == 1} == MESSAGE_TYPES


def test_a_stream_declared_twice_is_seen():
    """The check can fail: a table with a tail twice."""
    from schemas.streams import STREAMS

    assert _twice([s.tail for s in (*STREAMS, STREAMS[3])]) == [STREAMS[3].tail]


# --------------------------------------------------------------------------- services
def test_every_service_is_declared_once():
    """No name twice; the launcher, the builders, the roles and the reference read it."""
    from ballcatch.builders import BUILDERS
    from ballcatch.config_reference import SERVICES as DOCUMENTED
    from ballcatch.topology import ROLES, SERVICE_MODULES, SERVICES
    from schemas.streams import IDENTITIES, VISION_PC

    names = [s.name for s in SERVICES]
    assert _twice(names) == []
    assert set(names) <= set(IDENTITIES)
    assert {s.name: s.module for s in SERVICES} == SERVICE_MODULES
    assert {s.name: s.builder for s in SERVICES if s.builder is not None} == BUILDERS
    assert list(BUILDERS) == [s.name for s in sorted(
        (s for s in SERVICES if s.lockstep is not None), key=lambda s: s.lockstep or 0)]
    assert ROLES["vision-pc"] == VISION_PC  # the host fact's home is the stream table's
    assert all(set(members) <= set(names) for members in ROLES.values())
    documented = {row[0]: f"{row[1]}.{row[2]}" for row in DOCUMENTED}
    assert {s.name: s.config for s in SERVICES if s.config} == {
        n: c for n, c in documented.items() if n not in ("world", "conditions")}


def test_the_command_line_reads_the_registries():
    """``--role``, ``--profile`` and ``--backend`` offer the registries' names, every time."""
    import argparse

    from ballcatch.cli import build_parser
    from ballcatch.launcher import BACKENDS
    from ballcatch.topology import ROLES
    from services.builder import PROFILES

    def actions(p: argparse.ArgumentParser, path: str = "") -> list[tuple[str, argparse.Action]]:
        out = []
        for a in p._actions:
            if isinstance(a, argparse._SubParsersAction):
                for name, sub in a.choices.items():
                    out += actions(sub, f"{path}{name} ")
            else:
                out.append((path, a))
        return out

    seen = Counter()
    for path, a in actions(build_parser()):
        if "--profile" in a.option_strings:
            assert tuple(a.choices or ()) == PROFILES, path
            seen["profile"] += 1
        if "--role" in a.option_strings:
            assert tuple(a.choices or ()) == tuple(ROLES), path
            seen["role"] += 1
        if path == "up " and "--backend" in a.option_strings:
            assert tuple(a.choices or ()) == BACKENDS
    assert seen["profile"] >= 5 and seen["role"] == 1, seen


# ------------------------------------------------------------------ literal constants
def _docstrings(tree: ast.AST) -> set[int]:
    """``id`` of every docstring constant of a module (text, not a fact)."""
    out: set[int] = set()
    for node in ast.walk(tree):
        body = getattr(node, "body", None)
        if isinstance(body, list):
            for st in body:
                if isinstance(st, ast.Expr) and isinstance(st.value, ast.Constant) \
                        and isinstance(st.value.value, str):
                    out.add(id(st.value))
    return out


def _named_value(node: ast.AST) -> list[tuple[str, ast.AST]]:
    """(name, value) of assignments, keyword arguments and argument defaults."""
    out: list[tuple[str, ast.AST]] = []
    if isinstance(node, ast.AnnAssign) and isinstance(node.target, ast.Name) and node.value:
        out.append((node.target.id, node.value))
    elif isinstance(node, ast.Assign):
        out += [(t.id, node.value) for t in node.targets if isinstance(t, ast.Name)]
    elif isinstance(node, ast.keyword) and node.arg:
        out.append((node.arg, node.value))
    elif isinstance(node, ast.arguments):
        pos = node.posonlyargs + node.args
        out += [(a.arg, d) for a, d in zip(pos[len(pos) - len(node.defaults):], node.defaults,
                                           strict=True)]
        out += [(a.arg, d) for a, d in zip(node.kwonlyargs, node.kw_defaults, strict=True)
                if d is not None]
    return out


def _number_in(value: ast.AST) -> float | None:
    """The number a default is written as (``Field(0.06)``/``Field(default=0.06)`` too)."""
    if isinstance(value, ast.Constant) and isinstance(value.value, int | float) \
            and not isinstance(value.value, bool):
        return float(value.value)
    return None


def _ball() -> tuple[float, float]:
    from services.world import Ball

    return float(Ball().radius_m), float(Ball().drag_k)


WORLD_NAMES = ("radius_m", "ball_radius", "ball_radius_m", "drag_k")
"""Names the ball's constants go by: given the standard ball's number, a second declaration."""
WORLD_NUMBERS = (_ball()[1],)
"""Numbers that are a world constant wherever they are written (the drag constant)."""
LOCAL_STRINGS = ("127.0.0.1:7447", "runs/secrets")
"""The local router's endpoint and the local credentials, inside any string of the code."""


def findings(path: Path, source: str) -> list[str]:
    """The facts ``source`` writes that have their one home elsewhere."""
    tree = ast.parse(source)
    docs = _docstrings(tree)
    rel = path.relative_to(ROOT).as_posix() if path.is_relative_to(ROOT) else path.name
    out = []
    for node in ast.walk(tree):
        for name, value in _named_value(node):
            if name in WORLD_NAMES and _number_in(value) in _ball():
                out.append(f"{rel}:{value.lineno}: {name} = {_number_in(value):g}")
        if isinstance(node, ast.Constant) and id(node) not in docs:
            v = node.value
            if isinstance(v, float) and v in WORLD_NUMBERS:
                out.append(f"{rel}:{node.lineno}: {v:g}")
            if isinstance(v, int) and not isinstance(v, bool) and v == 7447:
                out.append(f"{rel}:{node.lineno}: port 7447")
            if isinstance(v, str) and any(s in v for s in LOCAL_STRINGS):
                out.append(f"{rel}:{node.lineno}: {v!r}")
    return out


HOMES = {
    "services/world.py": ("radius_m = 0.06", "drag_k = 0.0213", ": 0.0213"),
    "services/zenoh_config.py": ("port 7447",),
}
"""Where each fact may be written: its one home (and one checked copy)."""


def _stray(found: list[str]) -> list[str]:
    return [f for f in found if not any(
        f.startswith(f"{home}:") and f.endswith(facts) for home, facts in HOMES.items())]


def test_world_constants_and_the_local_router_are_written_once():
    """The ball's radius and drag, port 7447 and the credentials' folder: in their homes."""
    found = [f for p in _files() for f in findings(p, p.read_text(encoding="utf-8"))]
    assert _stray(found) == [], _stray(found)
    homes = {f.split(":")[0] for f in found}
    assert homes == set(HOMES), homes  # each home still holds its fact (the scan sees it)


def test_a_throw_record_carries_its_ball_radius():
    """No copy in the schema: a throw's conditions name the ball radius drawn for it.

    (The world's unless the conditions draw another.)
    """
    from schemas.throw import ThrowConditions

    assert ThrowConditions.model_fields["ball_radius_m"].is_required()


def test_the_scan_sees_a_second_declaration(tmp_path: Path):
    """The check can fail: the ball's radius and drag, the port, the secrets path, again."""
    probe = tmp_path / "probe.py"
    src = ('"""Docs may say 7447 and runs/secrets/all."""\n'
           "def f(ball_radius: float = 0.06, port=7447):\n"
           "    k = 0.0213\n"
           "    return Ball(radius_m=0.06), 'runs/secrets/all', 'tcp/127.0.0.1:7447', k\n")
    assert sorted(_stray(findings(probe, src))) == [
        "probe.py:2: ball_radius = 0.06", "probe.py:2: port 7447", "probe.py:3: 0.0213",
        "probe.py:4: 'runs/secrets/all'", "probe.py:4: 'tcp/127.0.0.1:7447'",
        "probe.py:4: radius_m = 0.06",
    ]
