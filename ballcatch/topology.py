"""What runs where: the services by name, the roles of a lab's hosts, the default router.

A leaf of ``ballcatch`` (it imports nothing of the app): the launcher starts these services,
the security module makes their credentials, the CLI and ``ballcatch topics`` connect to the
default router.
"""

from __future__ import annotations

from schemas.streams import VISION_PC

SERVICE_MODULES: dict[str, str] = {
    "sim": "sim_service",
    "bridge": "robot_bridge",
    "vision": "vision_service",
    "estimator": "estimator_service",
    "controller": "controller_service",
    "dashboard": "ballcatch.dashboard",
    "c4g_emulator": "robot_bridge.c4g",
}
"""Service name -> the module ``python -m`` runs."""

ROLES: dict[str, tuple[str, ...]] = {
    "all": ("sim", "bridge", "vision", "estimator", "controller", "dashboard"),
    "vision-pc": VISION_PC,
    "control-pc": ("sim", "bridge", "estimator", "controller", "dashboard"),
    "control-pc-nosim": ("bridge", "estimator", "controller", "dashboard"),
    "sim-host": ("sim",),
}
"""Role of a host (``ballcatch up --role``) -> the services it runs."""

DEFAULT_ROUTER = "tcp/127.0.0.1:7447"  # the router `ballcatch up` starts on this machine
