"""The controller's builder (see :mod:`services.builder`)."""

from __future__ import annotations

from controller_service.config import ControllerConfig, best_config, paper_config
from controller_service.core import Kinematics
from controller_service.handler import ControllerHandler
from schemas.keys import Keys
from services.robot.kinematics import RobotKinematics
from services.world import WorldConfig

NAME = "controller"
CONFIG = ControllerConfig
HANDLER = ControllerHandler


def base_config(profile: str) -> ControllerConfig:
    """:func:`~controller_service.config.paper_config` or :func:`best_config`."""
    return paper_config() if profile == "paper" else best_config()


def build(world: WorldConfig, cfg: ControllerConfig, keys: Keys,
          kin: Kinematics | None = None) -> ControllerHandler:
    """The controller of ``world`` (``kin``: the robot model, default the Smart-Six's)."""
    return ControllerHandler(cfg, keys, kin if kin is not None else RobotKinematics(world.robot),
                             world=world)
