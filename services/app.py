"""The one entry point shape shared by every service process.

``python -m <service> [zenoh flags] --robot NAME --clock lockstep|wall --set field=value``.
SIGINT/SIGTERM set a stop event; the run loop returns, the node closes its session in
order (subscribers, queryables, token, session) and the process exits with 0.
"""

from __future__ import annotations

import argparse
import logging
import signal
import threading
from collections.abc import Callable
from pathlib import Path

from schemas.keys import Keys
from services.errors import BallCatchError
from services.handler import ServiceHandler
from services.lockstep import deliver, run_participant
from services.log import log_event, setup_logging
from services.node import ZenohNode
from services.zenoh_config import add_zenoh_flags, zenoh_args_from


def base_parser(name: str) -> argparse.ArgumentParser:
    """The flags every service takes."""
    p = argparse.ArgumentParser(prog=f"ballcatch-{name}", description=f"ballcatch {name} service")
    add_zenoh_flags(p)
    p.add_argument("--robot", default="smartsix", help="robot name (key namespace bc/<robot>)")
    p.add_argument("--clock", choices=("lockstep", "wall"), default="lockstep",
                   help="lockstep: the simulator owns time; wall: real time")
    p.add_argument("--service-config", type=Path, default=None, help="JSON5 config file")
    p.add_argument("--set", action="append", default=[], metavar="FIELD=VALUE",
                   help="override one config field")
    p.add_argument("--log-level", default="INFO")
    return p


def install_stop() -> threading.Event:
    """An event set by SIGINT or SIGTERM."""
    stop = threading.Event()

    def handler(signum: int, _frame: object) -> None:
        stop.set()

    signal.signal(signal.SIGINT, handler)
    signal.signal(signal.SIGTERM, handler)
    return stop


def run_event_loop(node: ZenohNode, handler: ServiceHandler, stop: threading.Event,
                   now: Callable[[], float]) -> None:
    """Real time, event-driven: run the handler whenever messages arrived."""
    for sub in handler.subscriptions():
        node.subscribe(sub)
    node.announce()
    step = 0
    while not stop.is_set():
        if not node.wait_any(0.1):
            continue
        if deliver(node, handler):
            handler.on_tick(step, now(), -1, node.emitter)
            step += 1


def service_main(
    name: str,
    make: Callable[[argparse.Namespace, Keys], ServiceHandler],
    argv: list[str] | None = None,
    parser: argparse.ArgumentParser | None = None,
    realtime: Callable[[ZenohNode, ServiceHandler, threading.Event, argparse.Namespace], None]
    | None = None,
) -> int:
    """Parse flags, build the handler, serve until stopped; return the exit code."""
    parser = parser or base_parser(name)
    ns = parser.parse_args(argv)
    log = setup_logging(name, ns.log_level)
    stop = install_stop()
    keys = Keys(ns.robot)
    try:
        handler = make(ns, keys)
        node = ZenohNode(name, zenoh_args_from(ns), keys, log)
    except BallCatchError as exc:
        log_event(log, logging.ERROR, "cannot start", error=str(exc))
        return 2
    log_event(log, logging.INFO, "started", clock=ns.clock, robot=ns.robot)
    health = threading.Thread(target=_health_loop, args=(node, handler, stop), daemon=True)
    health.start()
    try:
        if ns.clock == "lockstep":
            run_participant(node, handler, stop)
        elif realtime is not None:
            realtime(node, handler, stop, ns)
        else:
            from services.clock import WallClock

            run_event_loop(node, handler, stop, WallClock().now)
    except BallCatchError as exc:
        log_event(log, logging.ERROR, "stopped on error", error=str(exc))
        return 1
    finally:
        stop.set()
        node.close()
        log_event(log, logging.INFO, "stopped")
    return 0


def _health_loop(node: ZenohNode, handler: ServiceHandler, stop: threading.Event) -> None:
    import time

    while not stop.wait(1.0):
        try:
            node.publish_health(time.time(), "running", handler.counters())
        except Exception:  # the session may be closing under us at shutdown
            return
