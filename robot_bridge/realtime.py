"""The bridge in real time on the C4G: every robot cycle paces the bridge.

With ``--clock wall`` and the MuJoCo backend the bridge is event-driven: the simulator's
joint samples arrive over Zenoh and each wakes it. The C4G's samples arrive over its own
UDP link instead, so nothing on the bus would wake the bridge. This loop waits for each
answered C4G cycle (the server's thread answers the packet at once with the reference set
last, one cycle of transport latency as on the robot), then hands the bridge the commands
waiting on the bus and runs it once (``rnd == -1``): it publishes the cycle's joint state,
runs the limit core and its watchdog, and stores the next reference.

A C4G that stops sending is not a fault the PC can act on (the controller drives off by
itself when the PC stops answering; here the PC keeps answering, the robot is silent): the
loop logs the silence once with its length, keeps serving the bus, and picks the link up
again when cycles come back (a new handshake, after the C4G was restarted, included).

No exception leaves a cycle: one raised by the bridge (a bug, a value the schemas refuse)
latches ``internal_error`` on the link (505 on every axis: a defined stop), is counted
(``cycle_errors``) and logged (rate-limited), and the loop goes on answering.
"""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Callable

from robot_bridge.c4g.backend import C4gBackend
from robot_bridge.c4g.packets import C4gTimeoutError
from robot_bridge.c4g.server import C4gServer, RateLimitedLog
from robot_bridge.handler import BridgeHandler
from services.lockstep import deliver
from services.log import log_event
from services.node import ZenohNode
from services.rtloop import try_realtime

SILENCE_LOG_S = 0.5  # [s] a C4G silent this long is logged (once per silence)


def run_c4g_loop(node: ZenohNode, handler: BridgeHandler, stop: threading.Event,
                 now: Callable[[], float], wait_s: float = 0.05) -> None:
    """Serve until ``stop``: one bridge cycle per answered C4G cycle.

    Args:
        node: the bridge's Zenoh node (subscriptions are declared here).
        handler: a bridge whose backend is a :class:`C4gBackend`.
        stop: set by SIGTERM / SIGINT.
        now: the service clock (stamps of what the bridge emits besides joint states).
        wait_s: [s] longest wait for a cycle before looking at ``stop`` again.
    """
    backend = handler.backend
    if not isinstance(backend, C4gBackend):
        raise TypeError("run_c4g_loop needs the C4G backend")
    server = backend.server
    if server.cfg.realtime_priority is not None:
        try_realtime(node.log, priority=server.cfg.realtime_priority)
    for sub in handler.subscriptions():
        node.subscribe(sub)
    node.announce()
    seen = server.session_cycles()
    errors = RateLimitedLog(node.log)
    silent_since: float | None = None
    logged = False
    step = 0
    while not stop.is_set():
        try:
            server.wait_cycles(seen + 1, wait_s)
        except C4gTimeoutError:
            t = now()
            if silent_since is None:
                silent_since = t
            if not logged and t - silent_since >= SILENCE_LOG_S:
                logged = True
                node.counters["c4g_silences"] = node.counters.get("c4g_silences", 0) + 1
                log_event(node.log, logging.WARNING, "C4G silent: no cycle",
                          silent_s=round(t - silent_since, 3), cycles=seen)
            deliver(node, handler)  # keep the inbox short: the core keeps the newest command
            continue
        if logged and silent_since is not None:
            log_event(node.log, logging.INFO, "C4G cycles again",
                      silent_s=round(now() - silent_since, 3))
        silent_since, logged = None, False
        seen = server.session_cycles()
        try:
            deliver(node, handler)
            handler.on_tick(step, now(), -1, node.emitter)
        except Exception as exc:  # a bug or a bad value must stop the robot, not the bridge
            _stop_on_error(node, server, step, exc, errors)
        step += 1


def _stop_on_error(node: ZenohNode, server: C4gServer, step: int, exc: Exception,
                   errors: RateLimitedLog) -> None:
    """A defined stop for an exception in the 2 ms path: drive off (505), count, log."""
    node.counters["cycle_errors"] = node.counters.get("cycle_errors", 0) + 1
    detail = f"step {step}: {type(exc).__name__}: {exc}"
    if server.fault() is None:
        server.raise_fault("internal_error", detail)
    errors.emit("bridge cycle error", f"{detail}: drive off", time.monotonic(), logging.ERROR)
