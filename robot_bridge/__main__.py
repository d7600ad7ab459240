"""``python -m robot_bridge``: the robot bridge service.

``--set backend=c4g`` drives the robot over C4G Open: the bridge starts a
:class:`~robot_bridge.c4g.server.C4gServer` on ``c4g.host``:``c4g.port`` (``--set
c4g.port=...``). In lockstep it waits in every step (round 0) for the C4G cycle of the
step, at most ``cycle_timeout_s``, and the server's wall-clock late-cycle check is off. In
real time (``--clock wall``, the real robot) every answered C4G cycle runs the bridge once
(:func:`robot_bridge.realtime.run_c4g_loop`) and a cycle later than ``c4g.late_cycle_ms``
drives the robot off.
"""

from __future__ import annotations

import argparse
import sys
import threading

from robot_bridge.backend import RobotBackend
from robot_bridge.config import BridgeConfig
from robot_bridge.handler import BridgeHandler
from robot_bridge.limits import JointLimits
from robot_bridge.mujoco_backend import MujocoBackend
from schemas.errors import ConfigError
from schemas.keys import Keys
from services.config_io import load_config
from services.handler import ServiceHandler
from services.node import ZenohNode
from services.process import service_main
from services.robot.kinematics import RobotKinematics
from services.timesync import serve_time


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
        raise ConfigError(f"BridgeConfig.c4g: cannot bind UDP {c4g.host}:{c4g.port}: {exc}") \
            from exc
    return C4gBackend(server, keys, cycle_timeout_s=cfg.cycle_timeout_s)


def make(ns: argparse.Namespace, keys: Keys) -> ServiceHandler:
    """Build the bridge for the configured backend."""
    cfg = load_config(BridgeConfig, ns.service_config, ns.set)
    if cfg.backend == "c4g" and ns.clock == "wall" and ns.time_scale != 1.0:
        raise ConfigError("BridgeConfig.backend: c4g runs the robot in real time; "
                          f"--time-scale {ns.time_scale} is for the simulator only")
    kin = RobotKinematics()
    limits = JointLimits.of(kin)
    backend = make_backend(cfg, keys, lockstep=ns.clock == "lockstep", limits=limits)
    return BridgeHandler(cfg, keys, limits, kin.home_q, backend)


def setup(node: ZenohNode, handler: ServiceHandler, stop: threading.Event,
          ns: argparse.Namespace) -> None:
    """The bridge's clock is the control PC's time base: serve it to the vision PC."""
    node.keep(serve_time(node.session, node.keys.time_sync("bridge"), source="bridge"))


def realtime(node: ZenohNode, handler: ServiceHandler, stop: threading.Event,
             ns: argparse.Namespace) -> None:
    """``--clock wall``: paced by the C4G's cycles, or event-driven on the simulator's."""
    from robot_bridge.c4g.backend import C4gBackend
    from robot_bridge.realtime import run_c4g_loop
    from services.process import ScaledWallClock, run_event_loop

    node.now = ScaledWallClock(ns.time_scale).now
    if isinstance(handler, BridgeHandler) and isinstance(handler.backend, C4gBackend):
        run_c4g_loop(node, handler, stop, node.now)
    else:
        run_event_loop(node, handler, stop, node.now)


if __name__ == "__main__":
    sys.exit(service_main("bridge", make, setup=setup, realtime=realtime))
