"""``python -m controller_service``: the controller service (the 2 ms loop)."""

from __future__ import annotations

import argparse
import sys

from controller_service import service
from controller_service.realtime import run_realtime
from schemas.keys import Keys
from services.builder import load_service_config
from services.handler import ServiceHandler
from services.process import base_parser, service_main
from services.world import world_from


def make(ns: argparse.Namespace, keys: Keys) -> ServiceHandler:
    """Build the controller for the chosen profile (file and --set override it)."""
    cfg = load_service_config(service.CONFIG, service.base_config(ns.profile),
                              ns.service_config, ns.set)
    return service.build(world_from(ns), cfg, keys)


def main(argv: list[str] | None = None) -> int:
    """Parse flags (plus ``--stats-out``) and serve."""
    p = base_parser(service.NAME)
    p.add_argument("--stats-out", default=None, help="real time: write loop statistics (JSON)")
    return service_main(service.NAME, make, argv, parser=p, realtime=run_realtime)


if __name__ == "__main__":
    sys.exit(main())
