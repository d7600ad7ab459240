"""The C4G emulator's builder (``c4g_emulator``, see :mod:`services.builder`)."""

from __future__ import annotations

from robot_bridge.c4g.config import EmulatorConfig
from robot_bridge.c4g.emulator import SIM_FOLLOWING_ERROR, EmulatorHandler
from schemas.keys import Keys
from services.world import WorldConfig

NAME = "c4g_emulator"
CONFIG = EmulatorConfig
HANDLER = EmulatorHandler


def base_config(profile: str) -> EmulatorConfig:
    """Following-error bounds of the simulator's servo lag (``SIM_FOLLOWING_ERROR``)."""
    return EmulatorConfig(following_error=SIM_FOLLOWING_ERROR)


def build(world: WorldConfig, cfg: EmulatorConfig, keys: Keys,
          address: tuple[str, int] | None = None,
          track_m_per_rev: float | None = None) -> EmulatorHandler:
    """The emulator, talking to the bridge's C4G server at ``address`` (default: the config's)."""
    return EmulatorHandler(cfg, keys, address or (cfg.server_host, cfg.server_port),
                           cfg.track_m_per_rev if track_m_per_rev is None else track_m_per_rev)
