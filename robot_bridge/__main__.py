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

from robot_bridge import service
from robot_bridge.handler import BridgeHandler
from schemas.errors import ConfigError
from schemas.keys import Keys
from services.builder import load_service_config
from services.handler import ServiceHandler
from services.node import ZenohNode
from services.process import service_main
from services.timesync import serve_time
from services.world import world_from


def make(ns: argparse.Namespace, keys: Keys) -> ServiceHandler:
    """Build the bridge for the configured backend."""
    cfg = load_service_config(service.CONFIG, service.base_config(ns.profile),
                              ns.service_config, ns.set)
    if cfg.backend == "c4g" and ns.clock == "wall" and ns.time_scale != 1.0:
        raise ConfigError("BridgeConfig.backend: c4g runs the robot in real time; "
                          f"--time-scale {ns.time_scale} is for the simulator only")
    return service.build(world_from(ns), cfg, keys, lockstep=ns.clock == "lockstep")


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
    sys.exit(service_main(service.NAME, make, setup=setup, realtime=realtime))
