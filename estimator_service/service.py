"""The estimator's builder (see :mod:`services.builder`)."""

from __future__ import annotations

from estimator_service.config import EstimatorConfig
from estimator_service.handler import EstimatorHandler
from schemas.keys import Keys
from services.robot.kinematics import CameraPoseModel, RobotKinematics
from services.world import WorldConfig

NAME = "estimator"
CONFIG = EstimatorConfig
HANDLER = EstimatorHandler


def base_config(profile: str) -> EstimatorConfig:
    """The paper's estimator (Eq. (8)-(11)) for ``paper``, the ray fit for ``best``."""
    return EstimatorConfig(method="paper" if profile == "paper" else "best")


def build(world: WorldConfig, cfg: EstimatorConfig, keys: Keys,
          kin: CameraPoseModel | None = None) -> EstimatorHandler:
    """The estimator of ``world`` (``kin``: the camera pose model, default the robot's)."""
    return EstimatorHandler(cfg, keys, kin if kin is not None else RobotKinematics(world.robot),
                            world=world)
