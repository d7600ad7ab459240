"""``python -m estimator_service``: the trajectory estimator service."""

from __future__ import annotations

import argparse
import sys

from estimator_service import service
from schemas.keys import Keys
from services.builder import load_service_config
from services.handler import ServiceHandler
from services.process import service_main
from services.world import world_from


def make(ns: argparse.Namespace, keys: Keys) -> ServiceHandler:
    """Build the estimator of the world and config the flags name."""
    cfg = load_service_config(service.CONFIG, service.base_config(ns.profile),
                              ns.service_config, ns.set)
    return service.build(world_from(ns), cfg, keys)


if __name__ == "__main__":
    sys.exit(service_main(service.NAME, make))
