"""What runs where: the one registry of the services, the roles of a lab's hosts, the router.

A leaf of ``ballcatch`` (it imports nothing of the app). Each service is declared once, in
:data:`SERVICES` (name, the module ``python -m`` runs, its builder, its config model, the
roles that run it, its place in a lockstep round); what the rest of the app knows of the
services is derived from it: :data:`SERVICE_MODULES` (the launcher), :data:`ROLES` (the
launcher, the security module's credentials, ``ballcatch up --role``),
:data:`ballcatch.builders.BUILDERS` (in-process runs, ``--set``, ``--service-config``) and
the config reference (:mod:`ballcatch.config_reference`). Where a service lives on the
paper's two PCs is :data:`schemas.streams.VISION_PC` (the lab's delays read it too).

The default router endpoint and the local credentials' folder are here too (the port is
:data:`services.zenoh_config.DEFAULT_PORT`'s).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from services.zenoh_config import DEFAULT_HOST, DEFAULT_PORT, DEFAULT_ROUTER

__all__ = ["DEFAULT_HOST", "DEFAULT_PORT", "DEFAULT_ROUTER"]

ALL, VISION_PC_ROLE, CONTROL_PC, CONTROL_PC_NOSIM, SIM_HOST = (
    "all", "vision-pc", "control-pc", "control-pc-nosim", "sim-host")
ROLE_NAMES = (ALL, VISION_PC_ROLE, CONTROL_PC, CONTROL_PC_NOSIM, SIM_HOST)
"""The roles of a host (``ballcatch up --role``): ``all`` (one machine) or its part of a
two-PC lab (docs/two_pcs.md)."""


@dataclass(frozen=True)
class Service:
    """One service of the system.

    ``builder``: its builder module (:mod:`services.builder`; None: the simulator and the
    dashboard, built by their own packages). ``config``: its config model as
    ``module.Class`` (None: none); ``config_doc``: where that config is set
    (docs/config.md). ``roles``: the roles whose host runs it (none: the C4G emulator, added
    by ``--backend c4g``). ``lockstep``: its place within a lockstep round (the C4G emulator
    sends the step's C4G packet before the bridge waits for it); None: no builder.
    """

    name: str
    module: str
    builder: str | None = None
    config: str | None = None
    config_doc: str = ""
    roles: tuple[str, ...] = ()
    lockstep: int | None = None


_CONTROL = (ALL, CONTROL_PC, CONTROL_PC_NOSIM)  # the control PC, with or without simulator

SERVICES: tuple[Service, ...] = (
    Service("sim", "sim_service", None, "sim_service.config.SimConfig",
            "simulator (`--sim-set FIELD=VALUE`, `--service-config sim=FILE`)",
            (ALL, CONTROL_PC, SIM_HOST)),
    Service("bridge", "robot_bridge", "robot_bridge.service", "robot_bridge.config.BridgeConfig",
            "robot bridge (`--service-config bridge=FILE`; `c4g.*`: the C4G Open link, "
            "robot_bridge/c4g/config.py)", _CONTROL, 1),
    Service("c4g_emulator", "robot_bridge.c4g", "robot_bridge.c4g.service",
            "robot_bridge.c4g.config.EmulatorConfig", "C4G emulator (`--backend c4g`)", (), 0),
    Service("vision", "vision_service", "vision_service.service",
            "vision_service.config.VisionConfig", "vision (`--service-config vision=FILE`)",
            (ALL, VISION_PC_ROLE), 2),
    Service("estimator", "estimator_service", "estimator_service.service",
            "estimator_service.config.EstimatorConfig",
            "estimator (`--service-config estimator=FILE`)", _CONTROL, 3),
    Service("controller", "controller_service", "controller_service.service",
            "controller_service.config.ControllerConfig",
            "controller (`--service-config controller=FILE`)", _CONTROL, 4),
    Service("dashboard", "ballcatch.dashboard", roles=_CONTROL),
)
"""Every service, once (the config reference documents them in this order)."""

SERVICE_MODULES: dict[str, str] = {s.name: s.module for s in SERVICES}
"""Service name -> the module ``python -m`` runs."""

ROLES: dict[str, tuple[str, ...]] = {
    r: tuple(s.name for s in SERVICES if r in s.roles) for r in ROLE_NAMES}
"""Role of a host (``ballcatch up --role``) -> the services it runs (``vision-pc``: those of
:data:`schemas.streams.VISION_PC`; ``tests/test_declared_once.py`` checks it)."""

BUILT: tuple[Service, ...] = tuple(sorted((s for s in SERVICES if s.lockstep is not None),
                                          key=lambda s: s.lockstep or 0))
"""The services with a builder, in the order of the lockstep rounds."""

RUN_DIR = "runs"
"""Default parent folder of ``ballcatch up``'s run folders (``--run-dir``)."""
SECRETS_DIR = "secrets"
"""Folder of the one-machine credentials under ``--run-dir`` (:mod:`ballcatch.security`)."""
LOCAL_SECRETS = Path(RUN_DIR) / SECRETS_DIR / ALL
"""The credentials ``ballcatch up`` made on this machine (role ``all``), which ``ballcatch
throw`` and ``ballcatch topics`` log in with."""
