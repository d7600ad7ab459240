"""``python -m vision_service``: the vision service (simulated palm camera over Zenoh)."""

from __future__ import annotations

import argparse
import sys

from schemas.keys import Keys
from services.app import service_main
from services.config_io import load_config
from services.handler import ServiceHandler
from vision_service.config import VisionConfig
from vision_service.handler import VisionHandler


def make(ns: argparse.Namespace, keys: Keys) -> ServiceHandler:
    """Build the vision handler; in real time only the newest frame is kept."""
    cfg = load_config(VisionConfig, ns.service_config, ns.set)
    return VisionHandler(cfg, keys, latest_only=ns.clock == "wall")


if __name__ == "__main__":
    sys.exit(service_main("vision", make))
