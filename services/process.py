"""The one entry point shape shared by every service process.

``python -m <service> [zenoh flags] --robot NAME --clock lockstep|wall --set field=value``.
SIGINT/SIGTERM set a stop event; the run loop returns, the node closes its session in
order (subscribers, queryables, token, session) and the process exits with 0.

Real time (``--clock wall``) has two helpers shared by every service:

- ``--time-scale S`` (default: the ``BALLCATCH_TIME_SCALE`` environment variable, else 1):
  the common time base is ``S * time.time()`` (:class:`ScaledWallClock`), so with S < 1 the
  whole system (simulator, 2 ms loop, timeouts) runs S times slower than real time. Every
  process on the host must use the same S. S = 1 is true real time; a smaller S is the
  documented way to run the real-time paths on a machine too slow for them (the simulator
  reports in its health how far behind its clock it is).
- :class:`EpisodeWatch`: in real time the simulator publishes a ``ClockTick`` (no watermarks)
  when it starts a new throw and every few steps after; a service resets its handler when
  the episode changes, as it does on the lockstep ticks.
"""

from __future__ import annotations

import argparse
import logging
import os
import signal
import threading
import time
from collections.abc import Callable
from pathlib import Path

from schemas.clock import ClockTick
from schemas.errors import BallCatchError
from schemas.keys import Keys
from services.builder import add_profile_flag
from services.clock import Clock
from services.handler import ServiceHandler, Sub
from services.lockstep import deliver, run_participant
from services.log import log_event, setup_logging
from services.node import Inbox, ZenohNode
from services.world import add_world_flags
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
    add_world_flags(p)
    add_profile_flag(p)
    p.add_argument("--log-level", default="INFO")
    p.add_argument("--time-scale", type=parse_time_scale, default=parse_time_scale(
                   os.environ.get(TIME_SCALE_ENV, "1.0")),
                   help="wall clock only: simulated seconds per real second (1 = real time, "
                   f"0.25 = four times slower); default ${TIME_SCALE_ENV} or 1")
    return p


TIME_SCALE_ENV = "BALLCATCH_TIME_SCALE"


def parse_time_scale(text: str) -> float:
    """A ``--time-scale`` value: a number in [0.01, 1] (argparse's type)."""
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"time scale {text!r} is not a number") from None
    if not 0.01 <= v <= 1.0:
        raise argparse.ArgumentTypeError(f"time scale {v} outside [0.01, 1]")
    return v


class ScaledWallClock(Clock):
    """The real-time time base: ``scale * time.time()`` [s] (``time.time()`` when scale = 1).

    Processes on one host agree on it without any exchange. With ``scale`` < 1 every
    duration in the common time base (periods, timeouts, flight times) lasts ``1 / scale``
    times longer on the wall.
    """

    def __init__(self, scale: float = 1.0) -> None:
        """Use ``scale`` simulated seconds per wall-clock second."""
        self.scale = scale

    def now(self) -> float:
        """Current time in the common time base [s]."""
        t = time.time()
        return t if self.scale == 1.0 else t * self.scale


class EpisodeWatch:
    """Resets a handler when the simulator's real-time episode marker changes."""

    def __init__(self, node: ZenohNode, handler: ServiceHandler) -> None:
        """Subscribe (internally) to the simulator's ticks."""
        self.node = node
        self.handler = handler
        self.episode = -1
        self.resets = 0
        self._ticks: Inbox = node.subscribe_internal(Sub(node.keys.clock_tick, ClockTick))

    def poll(self) -> bool:
        """Reset the handler if a tick announced a new episode; True when it did."""
        changed = False
        while True:
            tick = self.node.take(self._ticks, 0.0)
            if tick is None:
                return changed
            if isinstance(tick, ClockTick) and tick.episode != self.episode:
                self.episode = tick.episode
                # messages already waiting belong to the old episode: drop them first
                self.node.drain()
                self.handler.reset(tick.episode)
                self.resets += 1
                self.node.counters["episode_resets"] = self.resets
                changed = True


LAUNCHER_PID_ENV = "BALLCATCH_LAUNCHER_PID"
"""Set by ``ballcatch up`` (:class:`ballcatch.launcher.Launch`) in each process it starts."""


def install_stop() -> threading.Event:
    """An event set by SIGINT or SIGTERM, or when the launcher that started us is gone.

    A process started by ``ballcatch up`` (``BALLCATCH_LAUNCHER_PID`` in its environment)
    stops as on SIGTERM once that process is no longer its parent: a launcher killed
    outright (SIGKILL, a crash) leaves no service running on its own, driving the robot.
    """
    stop = threading.Event()

    def handler(signum: int, _frame: object) -> None:
        stop.set()

    signal.signal(signal.SIGINT, handler)
    signal.signal(signal.SIGTERM, handler)
    launcher = os.environ.get(LAUNCHER_PID_ENV, "")
    if launcher.isdigit():
        threading.Thread(target=_watch_launcher, args=(int(launcher), stop),
                         name="launcher-watch", daemon=True).start()
    return stop


def _watch_launcher(pid: int, stop: threading.Event, period_s: float = 0.5) -> None:
    """Set ``stop`` once ``pid`` is no longer this process's parent (checked each period)."""
    while not stop.wait(period_s):
        if os.getppid() != pid:
            stop.set()


def run_event_loop(node: ZenohNode, handler: ServiceHandler, stop: threading.Event,
                   now: Callable[[], float]) -> None:
    """Real time, event-driven: run the handler whenever messages arrived."""
    for sub in handler.subscriptions():
        node.subscribe(sub)
    episodes = EpisodeWatch(node, handler)
    node.announce()
    step = 0
    while not stop.is_set():
        if not node.wait_any(0.1):
            episodes.poll()
            continue
        episodes.poll()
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
    setup: Callable[[ZenohNode, ServiceHandler, threading.Event, argparse.Namespace], None]
    | None = None,
) -> int:
    """Parse flags, build the handler, serve until stopped; return the exit code.

    ``setup`` runs once the session is open (e.g. to declare a time server or start a
    camera pump); ``realtime`` replaces the event loop when ``--clock wall``.
    """
    parser = parser or base_parser(name)
    ns = parser.parse_args(argv)
    log = setup_logging(name, ns.log_level)
    stop = install_stop()
    keys = Keys(ns.robot)
    try:
        handler = make(ns, keys)
        node = ZenohNode(name, zenoh_args_from(ns), keys, log, table_sources=True)
    except BallCatchError as exc:
        log_event(log, logging.ERROR, "cannot start", error=str(exc))
        return 2
    if setup is not None:
        try:
            setup(node, handler, stop, ns)
        except BallCatchError as exc:
            log_event(log, logging.ERROR, "cannot start", error=str(exc))
            node.close()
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
            node.now = ScaledWallClock(ns.time_scale).now
            run_event_loop(node, handler, stop, node.now)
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
