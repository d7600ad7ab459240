"""The bridge's builder (see :mod:`services.builder`), with its robot backend."""

from __future__ import annotations

import errno

from robot_bridge.backend import RobotBackend
from robot_bridge.config import BridgeConfig
from robot_bridge.handler import BridgeHandler
from robot_bridge.limits import JointLimits
from robot_bridge.mujoco_backend import MujocoBackend
from schemas.errors import ConfigError
from schemas.keys import Keys
from services.robot.kinematics import RobotKinematics
from services.world import WorldConfig

NAME = "bridge"
CONFIG = BridgeConfig
HANDLER = BridgeHandler


def base_config(profile: str) -> BridgeConfig:
    """One config for both profiles."""
    return BridgeConfig()


def make_backend(cfg: BridgeConfig, keys: Keys, lockstep: bool,
                 limits: JointLimits | None = None) -> RobotBackend:
    """The configured backend; for ``c4g`` its server is started (port bound) here.

    ``limits``: the joints' limits of the C4G session's slew gate and sample check (the
    robot's by default).

    Raises:
        ConfigError: the C4G server's port cannot be bound.
    """
    if cfg.backend == "mujoco":
        return MujocoBackend(keys)
    from robot_bridge.c4g.backend import C4gBackend
    from robot_bridge.c4g.server import C4gServer

    c4g = cfg.c4g.model_copy(update={"late_cycle_ms": None}) if lockstep else cfg.c4g
    server = C4gServer(c4g, lim=limits)
    try:
        server.start(realtime=not lockstep)
    except OSError as exc:
        if exc.errno == errno.EADDRINUSE:
            raise ConfigError(
                f"BridgeConfig.c4g: UDP port {c4g.port} on {c4g.host} is held by another "
                f"process (an earlier bridge still stopping? `ss -ulpn 'sport = :{c4g.port}'` "
                "names it)") from exc
        raise ConfigError(f"BridgeConfig.c4g: cannot bind UDP {c4g.host}:{c4g.port}: {exc}") \
            from exc
    return C4gBackend(server, keys, cycle_timeout_s=cfg.cycle_timeout_s)


def build(world: WorldConfig, cfg: BridgeConfig, keys: Keys, lockstep: bool = True,
          backend: RobotBackend | None = None) -> BridgeHandler:
    """The bridge (``backend``: given, else the configured one, started here)."""
    kin = RobotKinematics(world.robot)
    limits = JointLimits.of(kin)
    robot = backend if backend is not None else make_backend(cfg, keys, lockstep, limits)
    return BridgeHandler(cfg, keys, limits, kin.home_q, robot)
