"""How a service is built: one ``service.py`` per service package, the same for every runner.

Each service package has a module ``<package>/service.py`` with

- ``NAME``: the service's name (its Zenoh identity and key prefix);
- ``CONFIG``: its frozen config model; ``base_config(profile)``: the config a profile starts
  from (``best`` or ``paper``; most services have one config for both);
- ``HANDLER``: its handler class, whose ``rounds`` are the lockstep rounds it runs in (declared
  there once; the launcher and the simulator's participant list are derived from them);
- ``build(world, cfg, keys, ...)``: the handler, given the world and the config.

``python -m <package>`` (:func:`services.process.service_main`), the in-process campaign and
the launcher all build through it, and all read a config the same way
(:func:`load_service_config`): the profile's base, then a JSON5 file, then ``field=value``
overrides.
"""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import TypeVar

from pydantic import BaseModel

from services.config_io import load_config

C = TypeVar("C", bound=BaseModel)

PROFILES = ("best", "paper")
"""The tunings: ``best`` (this project's) and ``paper`` (the paper's, docs/paper_profile.md)."""


def load_service_config(cls: type[C], base: C, path: Path | None = None,
                        overrides: list[str] | None = None) -> C:
    """``base`` (a profile's config), then a JSON5 file, then ``field=value`` overrides.

    Raises:
        ConfigError: unreadable file, unknown field or value out of range (named).
    """
    return load_config(cls, path, overrides, base=base.model_dump(mode="json"))


def add_profile_flag(p: argparse.ArgumentParser) -> None:
    """``--profile best|paper`` (the services without a paper variant ignore it)."""
    p.add_argument("--profile", choices=PROFILES, default="best",
                   help="tuning: best (default) or paper (the paper's gains and estimator)")
