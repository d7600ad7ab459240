"""Lockstep time: the simulator owns time and advances only when everyone has answered.

Each control step ``k`` is split into rounds (default: 0 = bridge state, vision and
estimator; 1 = controller; 2 = bridge command). For each round the simulator publishes a
:class:`~schemas.clock.ClockTick` carrying *watermarks*: the last sequence number of every
stream published so far. A participant waits until it has received everything up to those
numbers on the streams it subscribes to, drains its inbox in a fixed order, runs its
handler, and acknowledges with the last sequence numbers of what it published. Delivery
is therefore identical in every run (the pattern of CARLA's synchronous mode and Gazebo's
lockstep), and a run can go slower or faster than real time.
"""

from __future__ import annotations

import logging
import threading

from schemas.clock import ClockTick, LockstepAck
from services.errors import LockstepError
from services.handler import ServiceHandler, Sub
from services.log import log_event
from services.node import ZenohNode

DEFAULT_ROUNDS: tuple[tuple[str, ...], ...] = (
    ("bridge", "vision", "estimator"),
    ("controller",),
    ("bridge",),
)


def deliver(
    node: ZenohNode, handler: ServiceHandler, watermarks: dict[str, int] | None = None
) -> int:
    """Hand waiting messages (up to the watermarks) to the handler in the fixed order."""
    batch = node.drain(watermarks)
    for key, msg, payload in batch:
        handler.on_message(key, msg, payload)
    return len(batch)


def run_participant(
    node: ZenohNode, handler: ServiceHandler, stop: threading.Event, timeout_s: float = 30.0
) -> None:
    """Serve lockstep ticks until ``stop`` is set.

    Raises:
        LockstepError: when data announced by a tick does not arrive within ``timeout_s``.
    """
    for sub in handler.subscriptions():
        node.subscribe(sub)
    ticks = node.subscribe_internal(Sub(node.keys.clock_tick, ClockTick, sources=("sim",)))
    node.announce()
    ack_key = node.keys.clock_ack(handler.name)
    episode = -1
    last_tick = [0.0]
    node.now = lambda: last_tick[0]
    while not stop.is_set():
        tick = node.take(ticks, timeout_s=0.2)
        if tick is None:
            continue
        if not isinstance(tick, ClockTick):  # pragma: no cover - the inbox is typed
            raise LockstepError(f"{handler.name}: unexpected {type(tick).__name__}")
        last_tick[0] = tick.stamp
        node.wait_for(tick.watermarks, timeout_s)
        if tick.episode != episode:
            episode = tick.episode
            handler.reset(episode)
        deliver(node, handler, tick.watermarks)
        if tick.rnd in handler.rounds:
            handler.on_tick(tick.step, tick.stamp, tick.rnd, node.emitter)
        node.emitter.emit(
            ack_key, LockstepAck, stamp=tick.stamp, step=tick.step, rnd=tick.rnd,
            published=dict(node.emitter.last_seq),
        )
    log_event(node.log, logging.INFO, "lockstep participant stopped", service=handler.name)


class LockstepMaster:
    """The simulator's side: publishes the rounds of each step and collects the acks."""

    def __init__(
        self,
        node: ZenohNode,
        rounds: tuple[tuple[str, ...], ...] = DEFAULT_ROUNDS,
        dt: float = 0.002,
        timeout_s: float = 30.0,
    ) -> None:
        """Subscribe to every participant's acknowledgements."""
        self.node = node
        self.rounds = tuple(tuple(r) for r in rounds)
        self.dt = dt
        self.timeout_s = timeout_s
        self.participants = sorted({p for r in self.rounds for p in r})
        self._acks = {
            p: node.subscribe_internal(Sub(node.keys.clock_ack(p), LockstepAck, sources=(p,)))
            for p in self.participants
        }
        self.watermarks: dict[str, int] = {}

    def wait_participants(self, stop: threading.Event, timeout_s: float = 60.0) -> None:
        """Block until every participant's liveliness token is seen.

        Raises:
            LockstepError: listing the participants still missing after ``timeout_s``.
        """
        waited = 0.0
        missing = set(self.participants)
        while missing and not stop.is_set():
            seen = set()
            for reply in self.node.session.liveliness().get(self.node.keys.alive_all, timeout=1.0):
                if reply.ok is not None:
                    seen.add(str(reply.ok.key_expr).rsplit("/", 1)[-1])
            missing = set(self.participants) - seen
            if missing:
                waited += 0.25
                if waited > timeout_s:
                    raise LockstepError(f"lockstep participants not alive: {sorted(missing)}")
                stop.wait(0.25)

    def run_step(self, step: int, t: float, episode: int) -> None:
        """Run every round of step ``step``; on return all inputs of the step were received.

        Raises:
            LockstepError: a participant did not acknowledge within the timeout.
        """
        emitter = self.node.emitter
        for rnd, names in enumerate(self.rounds):
            self.watermarks.update(emitter.last_seq)
            emitter.emit(
                self.node.keys.clock_tick, ClockTick, stamp=t, step=step, rnd=rnd,
                episode=episode, dt=self.dt, watermarks=dict(self.watermarks),
            )
            for name in names:
                self._await_ack(name, step, rnd)
        self.node.wait_for(self.watermarks, self.timeout_s)

    def _await_ack(self, name: str, step: int, rnd: int) -> None:
        inbox = self._acks[name]
        while True:
            ack = self.node.take(inbox, self.timeout_s)
            if ack is None:
                raise LockstepError(
                    f"no ack from {name!r} for step {step} round {rnd} within {self.timeout_s}s"
                    " (is the service running and connected?)"
                )
            if not isinstance(ack, LockstepAck):  # pragma: no cover - the inbox is typed
                continue
            if (ack.step, ack.rnd) == (step, rnd):
                self.watermarks.update(ack.published)
                return
