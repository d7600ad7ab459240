"""The config reference ``docs/config.md``, generated from the pydantic config models.

``python -m ballcatch.config_reference > docs/config.md`` regenerates it;
``tests/app/test_config_reference.py`` fails when the file is not current.

Each field's row: dotted name (as in a JSON5 file's nesting and ``--sim-set``), type (the
annotation as written), default, allowed range (the ``Field`` bounds), and the field's
comment from the source, where its unit is (``# [m] ...``): the comment at the end of the
field's line, else the comment lines right above it. Nothing is written by hand, so a
field without a comment shows none.
"""

from __future__ import annotations

import ast
import inspect
import io
import sys
import tokenize
import typing
from functools import cache
from typing import Any

from pydantic import BaseModel

from ballcatch import topology


def _rows_of_registry() -> tuple[tuple[str, str, str, str], ...]:
    out = []
    for svc in topology.SERVICES:
        if svc.config is not None:
            module, _, model = svc.config.rpartition(".")
            out.append((svc.name, module, model, svc.config_doc))
    return tuple(out)


SERVICES: tuple[tuple[str, str, str, str], ...] = (
    ("world", "services.world", "WorldConfig", "all services (`--world FILE`, "
     "`--world-set FIELD=VALUE`; the same for every process of a run)"),
    *_rows_of_registry(),
    ("conditions", "sim_service.conditions", "Conditions", "campaign's throws and scene "
     "(`ballcatch campaign --conditions FILE`, `ballcatch up --conditions FILE`; each field "
     "a number or `[lo, hi]`, drawn per throw from its seed; deploy/conditions/)"),
)
"""(service, module, model, where it is set) of every documented config: the world, each
service of the registry (:data:`ballcatch.topology.SERVICES`) with a config, the conditions."""


def config_models() -> dict[str, type[BaseModel]]:
    """The model of every documented config, by service (as :data:`SERVICES` names them).

    Each import is written out (``tests/app/test_config_reference.py`` checks each is the
    model its row names).
    """
    from controller_service.config import ControllerConfig
    from estimator_service.config import EstimatorConfig
    from robot_bridge.c4g.config import EmulatorConfig
    from robot_bridge.config import BridgeConfig
    from services.world import WorldConfig
    from sim_service.conditions import Conditions
    from sim_service.config import SimConfig
    from vision_service.config import VisionConfig

    return {"world": WorldConfig, "sim": SimConfig, "bridge": BridgeConfig,
            "c4g_emulator": EmulatorConfig, "vision": VisionConfig,
            "estimator": EstimatorConfig, "controller": ControllerConfig,
            "conditions": Conditions}


@cache
def _class_comments(cls: type) -> dict[str, str]:
    """Field name -> its source comment, for the fields ``cls`` itself declares.

    A field's comment is the one at the end of its line; a field without one gets the
    comment lines right below it (where the class puts its comments below the fields: its
    last field has some) or right above it, section headings (``# --- ...``) left out;
    when that side has none, the other side, if the neighbour there has its own comment.
    """
    try:
        src = inspect.getsource(sys.modules[cls.__module__])
    except (OSError, TypeError):
        return {}
    comments: dict[int, str] = {}
    for tok in tokenize.generate_tokens(io.StringIO(src).readline):
        if tok.type == tokenize.COMMENT:
            comments[tok.start[0]] = tok.string.lstrip("#").strip()
    lines = src.splitlines()
    only = {n for n in comments if lines[n - 1].lstrip().startswith("#")}
    for node in ast.walk(ast.parse(src)):
        if isinstance(node, ast.ClassDef) and node.name == cls.__name__:
            return _assign(node, comments, only)
    return {}


def _first_line(stmt: ast.stmt) -> int:
    decorators = getattr(stmt, "decorator_list", [])
    return min([stmt.lineno, *(d.lineno for d in decorators)])


def _assign(node: ast.ClassDef, comments: dict[int, str], only: set[int]) -> dict[str, str]:
    body = node.body
    fields = [(i, st) for i, st in enumerate(body)
              if isinstance(st, ast.AnnAssign) and isinstance(st.target, ast.Name)]

    def end(st: ast.stmt) -> int:
        return st.end_lineno or st.lineno

    def trailing(st: ast.stmt) -> str:
        return next((comments[n] for n in range(st.lineno, end(st) + 1)
                     if n in comments and n not in only), "")

    def above(i: int) -> list[str]:  # the comment-only lines right above body[i]
        out: list[str] = []
        n = _first_line(body[i]) - 1
        while n in only and not comments[n].startswith("---"):
            out.insert(0, comments[n])
            n -= 1
        return out

    def below(i: int) -> list[str]:  # the comment-only lines right below body[i]
        out: list[str] = []
        n = end(body[i]) + 1
        while n in only and not comments[n].startswith("---"):
            out.append(comments[n])
            n += 1
        return out

    def is_commented_field(i: int) -> bool:
        return 0 <= i < len(body) and isinstance(body[i], ast.AnnAssign) \
            and bool(trailing(body[i]))

    # the class's habit: comments below their fields when its last field has one below
    below_style = bool(fields) and bool(below(fields[-1][0]))
    out: dict[str, str] = {}
    for i, st in fields:
        name = st.target.id if isinstance(st.target, ast.Name) else ""
        if trailing(st):
            out[name] = trailing(st)
            continue
        first, other = (below, above) if below_style else (above, below)
        text = first(i)
        if not text:  # the other side, when its neighbour has its own comment on its line
            side = i - 1 if below_style else i + 1
            text = other(i) if is_commented_field(side) else []
        out[name] = " ".join(text)
    return out


def _annotation(cls: type, name: str) -> str:
    for klass in cls.__mro__:
        try:
            src = inspect.getsource(klass)
        except (OSError, TypeError):
            continue
        tree = ast.parse(inspect.cleandoc("\n" + src) if src.startswith(" ") else src)
        for node in ast.walk(tree):
            if (isinstance(node, ast.AnnAssign) and isinstance(node.target, ast.Name)
                    and node.target.id == name):
                return ast.unparse(node.annotation)
    return "?"


def comment_of(cls: type, name: str) -> str:
    """The source comment of field ``name`` of ``cls`` (inherited fields included)."""
    for klass in cls.__mro__:
        if name in _class_comments(klass):
            return _class_comments(klass)[name]
    return ""


def _constraints(info: Any) -> list[tuple[str, Any]]:
    """``(prefix, constraint)`` of a field.

    Its own constraints, an optional ``Annotated[...] | None``'s, and a tuple's elements'
    (prefix ``each``).
    """
    out: list[tuple[str, Any]] = [("", m) for m in info.metadata]
    ann = info.annotation
    each = "each " if typing.get_origin(ann) is tuple else ""
    for arg in typing.get_args(ann):
        if typing.get_origin(arg) is typing.Annotated:
            for m in typing.get_args(arg)[1:]:
                out += [(each, c) for c in getattr(m, "metadata", [m])]
    return out


def _bounds(info: Any) -> str:
    extra = info.json_schema_extra  # limits a validator checks (sim_service.conditions)
    if isinstance(extra, dict) and "lo" in extra and "hi" in extra:
        return f"{_fmt(extra['lo'])} to {_fmt(extra['hi'])}"
    parts = []
    for prefix, m in _constraints(info):
        for attr, sym in (("ge", ">="), ("gt", ">"), ("le", "<="), ("lt", "<"),
                          ("min_length", "len >="), ("max_length", "len <=")):
            v = getattr(m, attr, None)
            if v is not None:
                parts.append(f"{prefix}{sym} {_fmt(v)}")
    return ", ".join(parts)


def _fmt(v: Any) -> str:
    if isinstance(v, float):
        return f"{v:.6g}"
    if isinstance(v, tuple | list):
        return "(" + ", ".join(_fmt(x) for x in v) + ")"
    if isinstance(v, str):
        return f'"{v}"'
    return repr(v)


def _default(info: Any) -> Any:
    if info.default_factory is not None:
        return info.default_factory()
    return info.default


def rows(cls: type[BaseModel], prefix: str = "") -> list[tuple[str, str, str, str, str]]:
    """``(name, type, default, range, comment)`` of every field, nested models flattened."""
    out: list[tuple[str, str, str, str, str]] = []
    for name, info in cls.model_fields.items():
        ann = info.annotation
        default = _default(info)
        if isinstance(ann, type) and issubclass(ann, BaseModel):
            out += rows(ann, f"{prefix}{name}.")
            continue
        shown = "(required)" if info.is_required() else _fmt(default)
        out.append((f"{prefix}{name}", _annotation(cls, name), shown, _bounds(info),
                    comment_of(cls, name)))
    return out


def _cell(text: str) -> str:
    return text.replace("|", "\\|").replace("\n", " ")


def render() -> str:
    """The whole of ``docs/config.md``."""
    out = [
        "# Config reference",
        "",
        "Generated from the pydantic config models by `python -m ballcatch.config_reference "
        "> docs/config.md`; do not edit by hand (`tests/app/test_config_reference.py` "
        "checks it is current). Units are in each field's comment (`[m]`, `[s]`, ...; SI "
        "where none is given, see docs/conventions.md). A service reads its config from a "
        "JSON5 file (`ballcatch up --service-config NAME=FILE`), nested fields as nested "
        "objects; unknown fields and values out of range are refused at start.",
        "",
    ]
    models = config_models()
    for service, module, model, where in SERVICES:
        cls = models[service]
        doc = (inspect.getdoc(cls) or "").split("\n\n")[0].replace("\n", " ")
        out += [f"## {service}: `{module}.{model}`", "", f"Set for the {where}. {doc}", "",
                "| field | type | default | range | description |",
                "| --- | --- | --- | --- | --- |"]
        for name, typ, default, rng, comment in rows(cls):
            out.append(f"| `{name}` | `{_cell(typ)}` | `{_cell(default)}` | {_cell(rng)} | "
                       f"{_cell(comment)} |")
        out.append("")
    return "\n".join(out)


def main() -> int:
    """Print the reference (``python -m ballcatch.config_reference > docs/config.md``)."""
    sys.stdout.write(render())
    return 0


if __name__ == "__main__":
    sys.exit(main())
