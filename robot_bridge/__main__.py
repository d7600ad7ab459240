"""``python -m robot_bridge``: the robot bridge service."""

from __future__ import annotations

import argparse
import sys
import threading

from robot_bridge.config import BridgeConfig
from robot_bridge.handler import BridgeHandler
from robot_bridge.limits import JointLimits
from robot_bridge.mujoco_backend import MujocoBackend
from schemas.keys import Keys
from services.app import service_main
from services.config_io import load_config
from services.errors import ConfigError
from services.handler import ServiceHandler
from services.node import ZenohNode
from services.robot.kinematics import RobotKinematics
from services.timesync import serve_time


def make(ns: argparse.Namespace, keys: Keys) -> ServiceHandler:
    """Build the bridge for the configured backend."""
    cfg = load_config(BridgeConfig, ns.service_config, ns.set)
    kin = RobotKinematics()
    limits = JointLimits(kin.q_min, kin.q_max, kin.qd_max, kin.qdd_max)
    if cfg.backend != "mujoco":
        raise ConfigError(f"BridgeConfig.backend: {cfg.backend!r} is not available yet")
    return BridgeHandler(cfg, keys, limits, kin.home_q, MujocoBackend(keys))


def setup(node: ZenohNode, handler: ServiceHandler, stop: threading.Event,
          ns: argparse.Namespace) -> None:
    """The bridge's clock is the control PC's time base: serve it to the vision PC."""
    node.keep(serve_time(node.session, node.keys.time_sync("bridge"), source="bridge"))


if __name__ == "__main__":
    sys.exit(service_main("bridge", make, setup=setup))
