"""The simulator service: the lockstep master (or a real-time loop) around :class:`SimDriver`.

Throws arrive as Zenoh queries on ``bc/<robot>/sim/throw`` (a :class:`ThrowRequest`); each
is answered with its :class:`ThrowResult` once judged. In lockstep the simulator runs only
while a throw is in progress, so an idle system costs nothing.
"""

from __future__ import annotations

import argparse
import logging
import queue
import sys
import threading
import time

import zenoh

from schemas.keys import Keys
from schemas.throw import ThrowRequest, ThrowResult
from services.app import base_parser, install_stop
from services.codec import decode, encode
from services.config_io import load_config
from services.errors import BallCatchError, MessageError
from services.lockstep import DEFAULT_ROUNDS, LockstepMaster, deliver
from services.log import log_event, setup_logging
from services.node import ZenohNode
from services.zenoh_config import zenoh_args_from
from sim_service.config import SimConfig
from sim_service.driver import SimDriver
from sim_service.throws import ThrowDistribution, ThrowGenerator, ThrowSpec


def spec_for(request: ThrowRequest, gen: ThrowGenerator) -> ThrowSpec:
    """The throw a request asks for: a seeded draw or explicit parameters."""
    if request.seed is not None:
        return gen.sample(request.seed)
    e = request.explicit
    if e is None:  # pragma: no cover - the schema guarantees one of them
        raise MessageError("throw request without seed or parameters")
    return gen.explicit(e.distance, e.flight_time, e.arrival_y, e.arrival_z,
                        e.release_height, e.release_lateral)


class SimNode:
    """Zenoh side of the simulator."""

    def __init__(self, node: ZenohNode, driver: SimDriver, gen: ThrowGenerator,
                 rounds: tuple[tuple[str, ...], ...]) -> None:
        """Declare the throw queryable and the driver's subscriptions."""
        self.node = node
        self.driver = driver
        self.gen = gen
        self.rounds = rounds
        self.requests: queue.Queue[tuple[ThrowRequest, zenoh.Query]] = queue.Queue()
        for sub in driver.subscriptions():
            node.subscribe(sub)
        node.queryable(node.keys.throw, self._on_query)
        node.announce()

    def _on_query(self, query: zenoh.Query) -> None:
        try:
            payload = query.payload
            if payload is None:
                raise MessageError("throw query without payload")
            req = decode(ThrowRequest, payload.to_bytes())
        except MessageError as exc:
            self.node.counters["throw:rejected"] = self.node.counters.get("throw:rejected", 0) + 1
            query.reply_err(str(exc).encode())
            return
        self.requests.put((req, query))

    def serve_lockstep(self, stop: threading.Event) -> None:
        """Run each requested throw in lockstep with the participants."""
        master = LockstepMaster(self.node, self.rounds, dt=self.driver.cfg.control_period)
        master.wait_participants(stop)
        log_event(self.node.log, logging.INFO, "lockstep participants ready",
                  participants=master.participants)
        while not stop.is_set():
            try:
                req, query = self.requests.get(timeout=0.2)
            except queue.Empty:
                continue
            try:
                spec = spec_for(req, self.gen)
            except BallCatchError as exc:
                query.reply_err(str(exc).encode())
                continue
            result = self.run_throw(master, spec, stop)
            if result is not None:
                query.reply(self.node.keys.throw, encode(result))
            del query

    def run_throw(self, master: LockstepMaster, spec: ThrowSpec,
                  stop: threading.Event) -> ThrowResult | None:
        """One episode, step by step; None when stopped before the end."""
        d = self.driver
        d.begin(spec)
        while d.active:
            if stop.is_set():
                return None
            d.publish(self.node.emitter)
            master.run_step(d.step, d.core.time, d.episode)
            deliver(self.node, d, master.watermarks)  # type: ignore[arg-type]
            d.advance()
        d.publish(self.node.emitter)  # the final outputs, with the throw result
        log_event(self.node.log, logging.INFO, "throw done",
                  **(d.result.model_dump() if d.result else {}))
        return d.result

    def serve_realtime(self, stop: threading.Event) -> None:
        """Real time: physics paced by the wall clock; throws start when requested."""
        period = self.driver.cfg.control_period
        next_t = time.monotonic()
        # wall-clock stamps: simulated time t is published as t_offset + t; a simulator that
        # falls behind real time publishes stamps that lag, which the others see as stale
        self.driver.t_offset = time.time() - self.driver.core.time
        lagging = 0
        query: zenoh.Query | None = None
        reported = False
        while not stop.is_set():
            if query is None:
                try:
                    req, query = self.requests.get_nowait()
                    self.driver.begin(spec_for(req, self.gen))
                    reported = False
                except queue.Empty:
                    pass
                except BallCatchError as exc:
                    if query is not None:
                        query.reply_err(str(exc).encode())
                    query = None
            self.driver.publish(self.node.emitter)
            deliver(self.node, self.driver)  # type: ignore[arg-type]
            self.driver.advance()
            res = self.driver.result
            if query is not None and res is not None and not reported:
                query.reply(self.node.keys.throw, encode(res))
                query = None
                reported = True
            next_t += period
            delay = next_t - time.monotonic()
            if delay > 0:
                time.sleep(delay)
            elif delay < -0.05:  # more than 50 ms behind: resynchronise, count, keep going
                lagging += 1
                self.node.counters["realtime_resync"] = lagging
                next_t = time.monotonic()
                self.driver.t_offset = time.time() - self.driver.core.time


def main(argv: list[str] | None = None) -> int:
    """``python -m sim_service``."""
    p: argparse.ArgumentParser = base_parser("sim")
    p.add_argument("--participants", default="bridge,vision,estimator|controller|bridge",
                   help="lockstep rounds: names separated by ',' and rounds by '|'")
    ns = p.parse_args(argv)
    log = setup_logging("sim", ns.log_level)
    stop = install_stop()
    keys = Keys(ns.robot)
    try:
        cfg = load_config(SimConfig, ns.service_config, ns.set)
        rounds = tuple(tuple(n for n in r.split(",") if n) for r in ns.participants.split("|"))
        node = ZenohNode("sim", zenoh_args_from(ns), keys, log)
    except BallCatchError as exc:
        log_event(log, logging.ERROR, "cannot start", error=str(exc))
        return 2
    driver = SimDriver(cfg, keys)
    sim = SimNode(node, driver, ThrowGenerator(ThrowDistribution()), rounds or DEFAULT_ROUNDS)
    log_event(log, logging.INFO, "started", clock=ns.clock)
    try:
        if ns.clock == "lockstep":
            sim.serve_lockstep(stop)
        else:
            sim.serve_realtime(stop)
    except BallCatchError as exc:
        log_event(log, logging.ERROR, "stopped on error", error=str(exc))
        return 1
    finally:
        driver.core.close()
        node.close()
    return 0


if __name__ == "__main__":
    sys.exit(main())
