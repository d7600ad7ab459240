"""``python -m estimator_service``: the trajectory estimator service."""

from __future__ import annotations

import argparse
import sys

from estimator_service.config import EstimatorConfig
from estimator_service.handler import EstimatorHandler
from schemas.keys import Keys
from services.config_io import load_config
from services.handler import ServiceHandler
from services.process import service_main
from services.robot.kinematics import RobotKinematics


def make(ns: argparse.Namespace, keys: Keys) -> ServiceHandler:
    """Build the estimator from its config."""
    return EstimatorHandler(load_config(EstimatorConfig, ns.service_config, ns.set), keys,
                            RobotKinematics())


if __name__ == "__main__":
    sys.exit(service_main("estimator", make))
