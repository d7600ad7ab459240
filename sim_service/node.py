"""The simulator service: the lockstep master (or a real-time loop) around :class:`SimDriver`.

Throws arrive as Zenoh queries on ``bc/<robot>/sim/throw`` (a :class:`ThrowRequest`); each
is answered with its :class:`ThrowResult` once judged. In lockstep the simulator runs only
while a throw is in progress, so an idle system costs nothing.
"""

from __future__ import annotations

import argparse
import contextlib
import logging
import queue
import sys
import threading
import time
from pathlib import Path

import zenoh

from schemas.clock import ClockTick
from schemas.errors import BallCatchError, ConfigError, MessageError
from schemas.health import ServiceHealth
from schemas.keys import Keys
from schemas.throw import ThrowRequest, ThrowResult
from services.codec import decode, encode
from services.config_io import load_config
from services.link_delay import LinkDelays
from services.lockstep import DEFAULT_ACK_TIMEOUT_S, LockstepMaster, deliver
from services.log import log_event, setup_logging
from services.node import ZenohNode
from services.process import ScaledWallClock, base_parser, install_stop
from services.world import world_from
from services.zenoh_config import zenoh_args_from
from sim_service.conditions import ConditionedThrows, load_conditions
from sim_service.config import SimConfig
from sim_service.driver import SimDriver
from sim_service.throws import ThrowGenerator, ThrowSpec


def spec_for(request: ThrowRequest, gen: ThrowGenerator | ConditionedThrows) -> ThrowSpec:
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

    def __init__(self, node: ZenohNode, driver: SimDriver,
                 gen: ThrowGenerator | ConditionedThrows,
                 rounds: tuple[tuple[str, ...], ...],
                 ack_timeout_s: float = DEFAULT_ACK_TIMEOUT_S) -> None:
        """Declare the throw queryable and the driver's subscriptions.

        ``ack_timeout_s`` [s, wall clock]: in lockstep, a participant that does not
        acknowledge a round within it is declared lost (logged, in the health report, in
        the throw's ``fault``) and the simulation goes on without it until it is back.
        """
        self.node = node
        self.driver = driver
        self.gen = gen
        self.rounds = rounds
        self.ack_timeout_s = ack_timeout_s
        self.master: LockstepMaster | None = None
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
        master = LockstepMaster(self.node, self.rounds, dt=self.driver.cfg.control_period,
                                timeout_s=self.ack_timeout_s)
        self.master = master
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
        master.begin_episode(d.episode + 1, LinkDelays.of_throw(
            spec.conditions, spec.seed, self.node.keys.robot, d.cfg.control_period))
        d.begin(spec)
        noted = 0
        while d.active:
            if stop.is_set():
                return None
            d.publish(self.node.emitter)
            master.run_step(d.step, d.core.time, d.episode)
            for fault in master.faults[noted:]:
                d.note_fault(fault)
            noted = len(master.faults)
            deliver(self.node, d, master.watermarks, not_after=d.core.time,
                    sessions=master.sessions)
            braking = d.servo_braking
            d.advance()
            if d.servo_braking and not braking:
                text = (f"servo watchdog: no reference for {d.servo_watchdog_periods} control "
                        f"periods at step {d.step - 1}; every joint decelerates at its "
                        "acceleration limit")
                log_event(self.node.log, logging.ERROR, "servo watchdog stop", step=d.step - 1,
                          episode=d.episode, periods=d.servo_watchdog_periods)
                d.note_fault(text)
                self.node.counters["servo_watchdog_stops"] = d.servo_watchdog_stops
        # nothing is published after the last step: frames rendered by it would reach the
        # participants at the first tick of the next episode, after their reset
        log_event(self.node.log, logging.INFO, "throw done",
                  **(d.result.model_dump() if d.result else {}))
        return d.result

    def serve_realtime(self, stop: threading.Event, time_scale: float = 1.0,
                       ready_timeout_s: float | None = None) -> None:
        """Real time: physics paced by the (scaled) wall clock; throws start when requested.

        Stamps are in the common real-time base ``time_scale * time.time()``
        (:class:`~services.process.ScaledWallClock`): simulated time t is published as
        ``t_offset + t``, with ``t_offset`` anchored when the loop starts and again at each
        throw (the world, and with it simulated time, restarts from 0 at every throw).

        A simulator that cannot keep up publishes stamps that lag its clock; when the lag
        exceeds ``RESYNC_S`` the offset is moved forward (simulated time skips; counted as
        ``realtime_resync``). The health report carries ``lag_ms`` (now), ``lag_max_ms`` (last
        second), ``rt_factor_permille`` (simulated seconds per clock second over the last
        second, x1000), ``time_scale_permille`` and ``step_ms_p50_us`` style figures, so a
        machine too slow for the chosen time scale shows as such instead of failing silently.
        Rendering is off between throws (nobody needs frames then), which frees the CPU.
        A throw starts once every participant is alive (:class:`_Readiness`; refused after
        ``ready_timeout_s``, default ``READY_WAIT_S``).
        """
        d = self.driver
        period = d.cfg.control_period
        # references travel through the OS scheduler here: tolerate its jitter (50 ms)
        d.servo_watchdog_periods = max(d.servo_watchdog_periods, round(0.05 / period))
        clock = ScaledWallClock(time_scale)
        d.core.render_full()  # build the renderer now: the first frame costs ~0.3 s
        d.core.render_enabled = False
        d.t_offset = clock.now() - d.core.time  # after it: that build is no lag
        query: zenoh.Query | None = None
        reported = False
        health = _RealtimeHealth(self.node, time_scale)
        ready = _Readiness(self.node, {p for r in self.rounds for p in r} - {self.node.name},
                           READY_WAIT_S if ready_timeout_s is None else ready_timeout_s)
        pending: tuple[ThrowRequest, zenoh.Query, float] | None = None
        while not stop.is_set():
            if query is None and pending is None:
                # no local name may keep the query: zenoh sends the query's end (which the
                # asker's consolidation waits for) only once the last reference is dropped
                with contextlib.suppress(queue.Empty):
                    pending = (*self.requests.get_nowait(), time.monotonic())
            verdict = ready.verdict(pending) if query is None and pending is not None else ""
            if verdict == "refused":
                pending = None
            elif verdict == "start" and pending is not None:
                req, query, _ = pending
                pending = None
                try:
                    d.begin(spec_for(req, self.gen))
                    d.core.render_enabled = True
                    d.t_offset = clock.now() - d.core.time  # simulated time restarted at 0
                    reported = False
                    self._publish_episode()
                    log_event(self.node.log, logging.INFO, "throw started",
                              throw_id=d.throw_id, seed=req.seed)
                except BallCatchError as exc:
                    query.reply_err(str(exc).encode())
                    query = None
            if d.step % EPISODE_EVERY == 0:
                self._publish_episode()
            t_work = time.monotonic()
            d.publish(self.node.emitter)
            deliver(self.node, d)
            d.advance()
            if not d.active and d.core.render_enabled:
                d.core.render_enabled = False  # the throw is over: stop rendering
            res = d.result
            if query is not None and res is not None and not reported:
                query.reply(self.node.keys.throw, encode(res))
                log_event(self.node.log, logging.INFO, "throw done", **res.model_dump())
                query = None
                reported = True
            work = time.monotonic() - t_work
            # the next step is due when the clock reaches its simulated time
            lag = clock.now() - (d.t_offset + d.core.time)
            if lag < 0.0:
                time.sleep(-lag / time_scale)
            elif lag > RESYNC_S:  # too far behind: skip simulated time, count, keep going
                self.node.counters["realtime_resync"] = (
                    self.node.counters.get("realtime_resync", 0) + 1)
                d.t_offset = clock.now() - d.core.time
            health.record(max(lag, 0.0), work, period)

    def _publish_episode(self) -> None:
        """The real-time episode marker (a tick without watermarks): services reset on it."""
        d = self.driver
        self.node.emitter.emit(self.node.keys.clock_tick, ClockTick,
                               stamp=d.core.time + d.t_offset, step=d.step, rnd=0,
                               episode=d.episode, dt=d.cfg.control_period)


RESYNC_S = 0.05  # [s] of the time base: a simulator further behind skips ahead
READY_WAIT_S = 60.0  # [s, wall] a throw waits this long for every service to be alive


class _Readiness:
    """Real time: a throw starts only once every service of the pipeline is alive.

    In lockstep the master waits for its participants before the first step; on the wall
    clock nobody waits for anyone, so a throw requested while a service is still starting
    (the estimator, last to come up on a loaded 2-core machine, 3-6 s after ``ballcatch
    up`` has started the processes) would fly without it: an estimator that joins in the
    middle of the flight fits its last few frames, publishes a handful of estimates, and
    the throw is missed with no fault named. Here the liveliness tokens of the simulator's
    participants (``--participants``, every service ``ballcatch up`` started) are watched;
    a requested throw waits for the missing ones (logged once, counted as
    ``throws_waited``) up to ``timeout_s`` (``--ready-timeout``, default ``READY_WAIT_S``)
    and is then refused with their names (counted as ``throws_refused``).
    """

    def __init__(self, node: ZenohNode, expected: set[str], timeout_s: float) -> None:
        self.node = node
        self.expected = expected
        self.timeout_s = timeout_s
        self._alive: set[str] = set()
        self._lock = threading.Lock()
        self._said: float | None = None  # the pending request whose wait was logged
        self._sub = node.session.liveliness().declare_subscriber(
            node.keys.alive_all, self._on_token, history=True) if expected else None

    def _on_token(self, sample: zenoh.Sample) -> None:
        name = str(sample.key_expr).rsplit("/", 1)[-1]
        with self._lock:
            if sample.kind == zenoh.SampleKind.DELETE:
                self._alive.discard(name)
            else:
                self._alive.add(name)

    def missing(self) -> list[str]:
        """The expected services whose token is not seen now."""
        with self._lock:
            return sorted(self.expected - self._alive)

    def verdict(self, pending: tuple[ThrowRequest, zenoh.Query, float]) -> str:
        """``start`` the throw now, ``wait``, or ``refused`` (its query answered with why)."""
        missing = self.missing()
        if not missing:
            return "start"
        req, query, since = pending
        c = self.node.counters
        if self._said != since:
            self._said = since
            c["throws_waited"] = c.get("throws_waited", 0) + 1
            log_event(self.node.log, logging.WARNING, "throw waits for services to be alive",
                      seed=req.seed, missing=missing, wait_s=self.timeout_s)
        if time.monotonic() - since < self.timeout_s:
            return "wait"
        c["throws_refused"] = c.get("throws_refused", 0) + 1
        text = (f"services not alive after {self.timeout_s:g} s: {missing}; the throw was not "
                "started")
        log_event(self.node.log, logging.ERROR, "throw refused", seed=req.seed, missing=missing)
        query.reply_err(text.encode())
        return "refused"
EPISODE_EVERY = 50  # steps between repeated episode markers (late joiners learn the episode)


class _RealtimeHealth:
    """The simulator's real-time figures, published once a second as its health report."""

    def __init__(self, node: ZenohNode, time_scale: float) -> None:
        self.node = node
        self.time_scale = time_scale
        self._t0 = time.monotonic()
        self._sim = 0.0
        self._lag_max = 0.0
        self._work: list[float] = []

    def record(self, lag: float, work: float, period: float) -> None:
        """One step: lag behind the clock [s], compute time [s] (wall), step length [s]."""
        self._sim += period
        self._lag_max = max(self._lag_max, lag)
        self._work.append(work)
        now = time.monotonic()
        if now - self._t0 < 1.0:
            return
        elapsed = (now - self._t0) * self.time_scale  # [s] of the time base
        work_sorted = sorted(self._work)
        c = self.node.counters
        c["rt_factor_permille"] = int(1000.0 * self._sim / elapsed)
        c["time_scale_permille"] = round(1000.0 * self.time_scale)
        c["lag_ms"] = int(1000.0 * lag)
        c["lag_max_ms"] = int(1000.0 * self._lag_max)
        c["step_us_p50"] = int(1e6 * work_sorted[len(work_sorted) // 2])
        c["step_us_max"] = int(1e6 * work_sorted[-1])
        c["steps"] = c.get("steps", 0) + len(self._work)
        with contextlib.suppress(Exception):  # the session may be closing at shutdown
            self.node.publish_health(time.time(), "running" if c["rt_factor_permille"] >= 950
                                     else "degraded", {})
        self._t0, self._sim, self._lag_max, self._work = now, 0.0, 0.0, []


def _health_loop(node: ZenohNode, sim: SimNode, stop: threading.Event) -> None:
    """Lockstep health: "degraded" with the lost participants named while any is lost."""
    started = time.monotonic()
    while not stop.wait(1.0):
        lost = dict(sim.master.lost) if sim.master is not None else {}
        detail = "; ".join(f"lost {n}: {why}" for n, why in sorted(lost.items()))
        try:
            node.emitter.emit(
                node.keys.health(node.name), ServiceHealth, stamp=time.time(),
                state="degraded" if lost else "running", uptime_s=time.monotonic() - started,
                counters=node.inbox_counters() | node.counters, detail=detail[:500])
        except Exception:  # the session may be closing under us at shutdown
            return


def main(argv: list[str] | None = None) -> int:
    """``python -m sim_service``."""
    p: argparse.ArgumentParser = base_parser("sim")
    p.add_argument("--participants", default="",
                   help="lockstep rounds: names separated by ',' and rounds by '|' (required "
                   "with --clock lockstep; ballcatch up derives it from the handlers' rounds)")
    p.add_argument("--ack-timeout", type=float, default=DEFAULT_ACK_TIMEOUT_S, metavar="S",
                   help="lockstep: seconds (wall clock) after which a participant that does "
                   f"not acknowledge is declared lost (default {DEFAULT_ACK_TIMEOUT_S})")
    p.add_argument("--ready-timeout", type=float, default=READY_WAIT_S, metavar="S",
                   help="--clock wall: seconds (wall clock) a throw waits for every "
                   f"participant to be alive before it is refused (default {READY_WAIT_S:g})")
    p.add_argument("--conditions", type=Path, default=None, metavar="FILE",
                   help="JSON5 conditions of the throws and the scene, drawn per seed "
                   "(sim_service.conditions; default: the standard campaign)")
    ns = p.parse_args(argv)
    log = setup_logging("sim", ns.log_level)
    stop = install_stop()
    keys = Keys(ns.robot)
    try:
        cfg = load_config(SimConfig, ns.service_config, ns.set)
        world = world_from(ns)
        throws = ConditionedThrows(load_conditions(ns.conditions), cfg, world=world)
        rounds = tuple(tuple(n for n in r.split(",") if n) for r in ns.participants.split("|"))
        if ns.clock == "lockstep" and not any(rounds):
            raise ConfigError("--participants: lockstep needs the rounds, e.g. "
                              "'bridge,vision,estimator|controller|bridge' (ballcatch up "
                              "passes them)")
        node = ZenohNode("sim", zenoh_args_from(ns), keys, log, table_sources=True)
    except BallCatchError as exc:
        log_event(log, logging.ERROR, "cannot start", error=str(exc))
        return 2
    driver = SimDriver(cfg, keys, world)
    if not 0.05 <= ns.ack_timeout <= 600.0:
        log_event(log, logging.ERROR, "cannot start", error=f"--ack-timeout {ns.ack_timeout} "
                  "outside [0.05, 600] s")
        node.close()
        return 2
    if not 0.0 <= ns.ready_timeout <= 3600.0:
        log_event(log, logging.ERROR, "cannot start", error=f"--ready-timeout "
                  f"{ns.ready_timeout} outside [0, 3600] s")
        node.close()
        return 2
    sim = SimNode(node, driver, throws, rounds,
                  ack_timeout_s=ns.ack_timeout)
    log_event(log, logging.INFO, "started", clock=ns.clock, time_scale=ns.time_scale)
    node.now = lambda: driver.core.time + driver.t_offset  # for the stamp-skew check
    if ns.clock == "lockstep":  # (real time reports its own health with the timing figures)
        threading.Thread(target=_health_loop, args=(node, sim, stop), daemon=True).start()
    try:
        if ns.clock == "lockstep":
            sim.serve_lockstep(stop)
        else:
            sim.serve_realtime(stop, ns.time_scale, ns.ready_timeout)
    except BallCatchError as exc:
        log_event(log, logging.ERROR, "stopped on error", error=str(exc))
        return 1
    finally:
        driver.core.close()
        node.close()
    return 0


if __name__ == "__main__":
    sys.exit(main())
