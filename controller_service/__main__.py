"""``python -m controller_service``: the controller service (the 2 ms loop)."""

from __future__ import annotations

import argparse
import sys

from controller_service.config import best_config, paper_config
from controller_service.handler import ControllerHandler, run_realtime
from schemas.keys import Keys
from services.config_io import load_config
from services.handler import ServiceHandler
from services.process import base_parser, service_main
from services.robot.kinematics import RobotKinematics


def make(ns: argparse.Namespace, keys: Keys) -> ServiceHandler:
    """Build the controller for the chosen profile (file and --set override it)."""
    from controller_service.config import ControllerConfig

    base = paper_config() if ns.profile == "paper" else best_config()
    cfg = load_config(ControllerConfig, ns.service_config, ns.set,
                      base=base.model_dump(mode="json"))
    return ControllerHandler(cfg, keys, RobotKinematics())


def main(argv: list[str] | None = None) -> int:
    """Parse flags (plus ``--profile``) and serve."""
    p = base_parser("controller")
    p.add_argument("--profile", choices=("paper", "best"), default="best")
    p.add_argument("--stats-out", default=None, help="real time: write loop statistics (JSON)")
    return service_main("controller", make, argv, parser=p, realtime=run_realtime)


if __name__ == "__main__":
    sys.exit(main())
