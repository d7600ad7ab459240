"""The vision service's builder (see :mod:`services.builder`)."""

from __future__ import annotations

from schemas.keys import Keys
from services.robot.kinematics import CameraPoseModel
from services.world import WorldConfig
from vision_service.config import VisionConfig
from vision_service.handler import VisionHandler

NAME = "vision"
CONFIG = VisionConfig
HANDLER = VisionHandler


def base_config(profile: str) -> VisionConfig:
    """One config for both profiles."""
    return VisionConfig()


def build(world: WorldConfig, cfg: VisionConfig, keys: Keys, latest_only: bool = False,
          kin: CameraPoseModel | None = None) -> VisionHandler:
    """The vision handler (``latest_only``: real time keeps only the newest frame)."""
    return VisionHandler(cfg, keys, latest_only=latest_only, kin=kin, world=world)
