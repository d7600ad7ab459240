"""What a run changes beyond its profile: the world and each service's config, checked.

:class:`Overrides` is the run's ``--world``, ``--world-set``, ``--service-config`` and
``--set`` flags (:func:`add_override_flags`), loaded and checked once by
:func:`overrides_from` before anything starts; :func:`check_conditions` does the same for
``--conditions``. Used by ``ballcatch up`` and ``ballcatch campaign`` alike.
"""

from __future__ import annotations

import argparse
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from ballcatch.builders import BUILDERS
from services.world import WorldConfig, load_world


@dataclass(frozen=True)
class Overrides:
    """What a run changes beyond its profile: the world and each service's config.

    The same for every way a campaign runs: in process, in workers, on Ray (it is pickled)
    and as processes (it becomes the services' ``--world``, ``--service-config`` and ``--set``
    flags).
    """

    world_file: Path | None = None  # --world (None: the standard world)
    world_set: tuple[str, ...] = ()  # --world-set FIELD=VALUE
    configs: tuple[tuple[str, Path], ...] = ()  # --service-config NAME=FILE
    sets: tuple[tuple[str, str], ...] = ()  # --set NAME.FIELD=VALUE, as (NAME, FIELD=VALUE)

    def world(self) -> WorldConfig:
        """The world (raises ConfigError, naming the field, when it is bad)."""
        return load_world(self.world_file, list(self.world_set))

    def config(self, name: str, profile: str) -> Any:
        """Service ``name``'s config: the profile's base, its file, its ``--set`` items."""
        from ballcatch.builders import service_config

        path = dict(self.configs).get(name)
        return service_config(name, profile, path, [v for n, v in self.sets if n == name])

    def sim_sets(self) -> list[str]:
        """The ``--set`` items of the simulator."""
        return self.sets_by_service().get("sim", [])

    def sets_by_service(self) -> dict[str, list[str]]:
        """The ``--set`` items per service (each service's own ``--set FIELD=VALUE``)."""
        out: dict[str, list[str]] = {}
        for n, v in self.sets:
            out.setdefault(n, []).append(v)
        return out


def service_configs(items: list[str]) -> dict[str, Path]:
    """``NAME=FILE`` flags as a mapping; a bad name or a missing file fails at start.

    Raises:
        ConfigError: naming the flag at fault.
    """
    from ballcatch.topology import SERVICE_MODULES
    from schemas.errors import ConfigError

    out: dict[str, Path] = {}
    for item in items:
        name, sep, file = item.partition("=")
        if not sep or name not in SERVICE_MODULES:
            raise ConfigError(f"--service-config {item!r}: expected NAME=FILE with NAME one "
                              f"of {', '.join(SERVICE_MODULES)}")
        if not Path(file).is_file():
            raise ConfigError(f"--service-config {item!r}: no such file {file}")
        out[name] = Path(file)
    return out


def _configurable() -> tuple[str, ...]:
    from ballcatch.topology import SERVICES

    unbuilt = tuple(s.name for s in SERVICES if s.config is not None and s.name not in BUILDERS)
    return (*unbuilt, *BUILDERS)


CONFIGURABLE = _configurable()
"""The services that read a config (``--service-config NAME=FILE``, ``--set NAME.F=V``): the
registry's with a config model, those without a builder (the simulator) first."""


def add_override_flags(p: argparse.ArgumentParser, service_config: bool = True) -> None:
    """``--world``, ``--world-set``, ``--set NAME.FIELD=VALUE`` (and ``--service-config``)."""
    from services.world import add_world_flags

    add_world_flags(p)
    p.add_argument("--set", action="append", default=[], metavar="NAME.FIELD=VALUE",
                   help="override one field of a service's config, e.g. estimator.drag=off "
                   f"(NAME: {', '.join(CONFIGURABLE)}; fields: docs/config.md)")
    if service_config:
        p.add_argument("--service-config", action="append", default=[], metavar="NAME=FILE",
                       help="a service's JSON5 config, e.g. bridge=deploy/bridge-c4g.json5")


def overrides_from(ns: argparse.Namespace, profile: str) -> Any:
    """The run's :class:`Overrides`, every part loaded once here.

    A bad world, file or field fails here, before anything starts, with the flag named (the
    services would each fail the same way, but only in their own logs).

    Raises:
        ConfigError: the first bad flag, named.
    """
    from ballcatch.builders import split_overrides
    from schemas.errors import ConfigError
    from services.config_io import load_config
    from sim_service.config import SimConfig

    # (a Namespace built by a caller, not by the parser, may lack the flags: none given)
    files = service_configs(list(getattr(ns, "service_config", None) or []))
    sets = split_overrides(list(getattr(ns, "set", None) or []), CONFIGURABLE)
    sim_set = list(getattr(ns, "sim_set", None) or [])
    ov = Overrides(world_file=getattr(ns, "world", None),
                   world_set=tuple(getattr(ns, "world_set", None) or ()),
                   configs=tuple(sorted(files.items())),
                   sets=tuple((n, v) for n in sorted(sets) for v in sets[n]))
    try:
        ov.world()
    except ConfigError as exc:
        raise ConfigError(f"--world/--world-set: {exc}") from exc
    for name in sorted(set(files) | set(sets) | ({"sim"} if sim_set else set())):
        if name not in CONFIGURABLE:
            continue
        flags = ([f"--service-config {name}={files[name]}"] if name in files else []) + \
            ([f"--set {name}.*"] if name in sets else []) + \
            (["--sim-set"] if name == "sim" and sim_set else [])
        try:
            if name == "sim":
                load_config(SimConfig, files.get("sim"), [*sim_set, *sets.get("sim", [])])
            else:
                ov.config(name, profile)
        except ConfigError as exc:
            raise ConfigError(f"{' '.join(flags)}: {exc}") from exc
    return ov


def check_conditions(path: Path | None) -> None:
    """Load a ``--conditions`` file here, before anything starts (None: nothing to check).

    Raises:
        ConfigError: unreadable, an unknown field or a value out of range, the flag named.
    """
    from schemas.errors import ConfigError
    from sim_service.conditions import load_conditions

    if path is None:
        return
    try:
        load_conditions(path)
    except ConfigError as exc:
        raise ConfigError(f"--conditions {path}: {exc}") from exc
