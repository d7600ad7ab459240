"""The services the app builds in process or launches, by name (see :mod:`services.builder`).

:data:`BUILDERS`, from the registry (:data:`ballcatch.topology.SERVICES`), in lockstep order:
within a round the services run in this order (the C4G emulator sends the step's C4G packet
before the bridge waits for it). The lockstep rounds are derived from each handler's
``rounds`` (:func:`lockstep_rounds`).
"""

from __future__ import annotations

from functools import cache
from pathlib import Path
from types import ModuleType
from typing import Any

from ballcatch.topology import BUILT
from services.builder import load_service_config

BUILDERS: dict[str, str] = {s.name: s.builder for s in BUILT if s.builder is not None}
"""Service name -> its builder module, in the order of the lockstep rounds."""


def builder(name: str) -> ModuleType:
    """The builder module of service ``name`` (imported here, when first asked for).

    Each import is written out (a module named at run time is one no import check can
    follow); ``tests/app/test_builders.py`` checks each is the registry's.

    Raises:
        KeyError: ``name`` is not one of :data:`BUILDERS`.
    """
    if name == "c4g_emulator":
        from robot_bridge.c4g import service as c4g_emulator

        return c4g_emulator
    if name == "bridge":
        from robot_bridge import service as bridge

        return bridge
    if name == "vision":
        from vision_service import service as vision

        return vision
    if name == "estimator":
        from estimator_service import service as estimator

        return estimator
    if name == "controller":
        from controller_service import service as controller

        return controller
    raise KeyError(name)


@cache
def lockstep_rounds() -> tuple[tuple[str, ...], ...]:
    """The participants of each lockstep round, from the handlers' ``rounds``."""
    rounds = {name: tuple(builder(name).HANDLER.rounds) for name in BUILDERS}
    n = 1 + max(r for rs in rounds.values() for r in rs)
    return tuple(tuple(name for name in BUILDERS if i in rounds[name]) for i in range(n))


def service_config(name: str, profile: str, path: Path | None = None,
                   overrides: list[str] | None = None) -> Any:
    """Service ``name``'s config: the profile's base, then a JSON5 file, then overrides."""
    b = builder(name)
    return load_service_config(b.CONFIG, b.base_config(profile), path, overrides)


def split_overrides(items: list[str], known: tuple[str, ...]) -> dict[str, list[str]]:
    """``NAME.FIELD=VALUE`` items per service: ``{"estimator": ["drag=off"], ...}``.

    Raises:
        ConfigError: an item without a known service name in front.
    """
    from schemas.errors import ConfigError

    out: dict[str, list[str]] = {}
    for item in items:
        name, dot, rest = item.partition(".")
        if not dot or name not in known or "=" not in rest:
            raise ConfigError(f"--set {item!r}: expected SERVICE.FIELD=VALUE with SERVICE one "
                              f"of {', '.join(known)}")
        out.setdefault(name, []).append(rest)
    return out
