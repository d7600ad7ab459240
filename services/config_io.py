"""Load a service's frozen config model from a JSON5 file plus ``key=value`` overrides."""

from __future__ import annotations

from pathlib import Path
from typing import Any, TypeVar

import json5
from pydantic import BaseModel, ValidationError

from schemas.errors import ConfigError

C = TypeVar("C", bound=BaseModel)


def _set_path(d: dict[str, Any], dotted: str, value: Any) -> None:
    parts = dotted.split(".")
    for p in parts[:-1]:
        d = d.setdefault(p, {})
    d[parts[-1]] = value


def load_config(
    cls: type[C], path: Path | None = None, overrides: list[str] | None = None,
    base: dict[str, Any] | None = None,
) -> C:
    """Validate ``cls`` from ``base``, then an optional JSON5 file, then ``field=value`` flags.

    Raises:
        ConfigError: the file is unreadable, or a field is unknown or out of range; the
            message names the model and the field.
    """
    data: dict[str, Any] = dict(base or {})
    if path is not None:
        try:
            loaded = json5.loads(Path(path).read_text())
        except (OSError, ValueError) as exc:
            raise ConfigError(f"{cls.__name__}: cannot read {path}: {exc}") from exc
        if not isinstance(loaded, dict):
            raise ConfigError(f"{cls.__name__}: {path} must hold an object")
        data.update(loaded)
    for item in overrides or []:
        key, sep, raw = item.partition("=")
        if not sep:
            raise ConfigError(f"{cls.__name__}: override {item!r} must look like field=value")
        try:
            value = json5.loads(raw)
        except ValueError:
            value = raw
        _set_path(data, key.strip(), value)
    try:
        return cls.model_validate(data)
    except ValidationError as exc:
        problems = "; ".join(
            f"{'.'.join(str(p) for p in e['loc']) or '<root>'}: {e['msg']}" for e in exc.errors()
        )
        raise ConfigError(f"{cls.__name__}: {problems}") from exc
