"""All services in one process, with the same handlers and the same delivery order.

Messages emitted in a round are delivered before the next round; each handler receives
its keys in subscription order, each key in sequence order: exactly what the lockstep
watermarks give over Zenoh, so ``ballcatch campaign --in-process`` reproduces a
multi-process campaign with the same seed, only faster. The lab's delays of a throw
(:mod:`services.link_delay`) hold a delayed reader's messages back as the lockstep's lagged
watermarks do: a message published in step j, round r (the simulator's before round 0)
reaches the reader at the first delivery of a step k whose visible step j* is past j, or is
j with r before the delivering round.
"""

from __future__ import annotations

from collections import defaultdict
from collections.abc import Callable
from typing import Any, Protocol

from schemas.base import Message
from schemas.throw import ThrowResult
from services.handler import M, SeqEmitterBase, ServiceHandler, Sub
from services.link_delay import LinkDelays
from sim_service.driver import SimDriver
from sim_service.throws import ThrowSpec


class _Receiver(Protocol):
    def subscriptions(self) -> list[Sub]: ...
    def on_message(self, key: str, msg: Message, payload: bytes | None) -> None: ...


class _Emitter(SeqEmitterBase):
    def __init__(self, source: str, bus: InProcessBus) -> None:
        super().__init__(source)
        self.bus = bus

    def emit(self, key: str, cls: type[M], payload: bytes | None = None, **fields: Any) -> M:
        msg = self.build(key, cls, fields)
        self.bus.post(key, msg, payload)
        return msg


class InProcessBus:
    """A deterministic in-memory bus between a simulator driver and service handlers."""

    def __init__(self, driver: SimDriver, handlers: list[ServiceHandler]) -> None:
        """Wire every receiver's subscriptions."""
        self.driver = driver
        self.handlers = handlers
        self._receivers: list[_Receiver] = [driver, *handlers]
        self._order: list[dict[str, int]] = []
        self._subs: dict[str, list[int]] = defaultdict(list)
        for i, r in enumerate(self._receivers):
            keys = [s.key for s in r.subscriptions()]
            self._order.append({k: j for j, k in enumerate(keys)})
            for k in keys:
                self._subs[k].append(i)
        self._pending: list[list[tuple[str, Message, bytes | None]]] = [
            [] for _ in self._receivers
        ]
        self._names = ["sim", *(h.name for h in handlers)]
        # the lab's delays: per receiver, (key, msg, payload, step, round) held back
        self.delays: LinkDelays | None = None
        self._held: list[list[tuple[str, Message, bytes | None, int, int]]] = [
            [] for _ in self._receivers
        ]
        self._now = (0, -1)  # (step, round) being run; round -1: the simulator's publishing
        self.emitters = {"sim": _Emitter("sim", self)} | {
            h.name: _Emitter(h.name, self) for h in handlers
        }
        self.taps: list[Callable[[str, Message, bytes | None], None]] = []
        rounds = sorted({r for h in handlers for r in h.rounds})
        self.rounds = [[h for h in handlers if r in h.rounds] for r in range(max(rounds) + 1)]

    def post(self, key: str, msg: Message, payload: bytes | None) -> None:
        """Queue a message for every receiver subscribed to ``key`` (and the taps)."""
        lag = self.delays.lag if self.delays is not None else {}
        for i in self._subs.get(key, ()):
            if (key, self._names[i]) in lag:
                self._held[i].append((key, msg, payload, *self._now))
            else:
                self._pending[i].append((key, msg, payload))
        for tap in self.taps:
            tap(key, msg, payload)

    def _release(self, index: int) -> None:
        """Move receiver ``index``'s held messages that are due now to its queue."""
        held, d = self._held[index], self.delays
        if not held or d is None:
            return
        step, rnd = self._now
        keep = []
        for key, msg, payload, j, r in held:
            seen = d.visible_step(key, self._names[index], step)
            if seen is not None and (j < seen or (j == seen and r < rnd)):
                self._pending[index].append((key, msg, payload))
            else:
                keep.append((key, msg, payload, j, r))
        self._held[index] = keep

    def deliver(self, index: int) -> None:
        """Hand receiver ``index`` its queued messages in the fixed order."""
        self._release(index)
        batch, self._pending[index] = self._pending[index], []
        order = self._order[index]
        batch.sort(key=lambda item: order[item[0]])  # stable: sequence order kept per key
        receiver = self._receivers[index]
        for key, msg, payload in batch:
            receiver.on_message(key, msg, payload)

    def run_episode(self, spec: ThrowSpec) -> ThrowResult:
        """Run one throw from reset to the end of its episode and return its result."""
        d = self.driver
        d.begin(spec)
        for h in self.handlers:
            h.reset(d.episode)
        delays = LinkDelays.of_throw(spec.conditions, spec.seed, d.keys.robot,
                                     d.cfg.control_period)
        self.delays = delays if delays.active else None
        self._held = [[] for _ in self._receivers]  # a held message of the last throw: gone
        n = len(self._receivers)
        while d.active:
            if self.delays is not None:
                self.delays.begin_step(d.step)
            self._now = (d.step, -1)
            d.publish(self.emitters["sim"])
            t = d.core.time
            for rnd, members in enumerate(self.rounds):
                self._now = (d.step, rnd)
                for i in range(1, n):
                    self.deliver(i)
                for h in members:
                    h.on_tick(d.step, t, rnd, self.emitters[h.name])
            self._now = (d.step, len(self.rounds))
            self.deliver(0)
            d.advance()
        if d.result is None:  # pragma: no cover - an episode always ends with a result
            raise RuntimeError("episode ended without a result")
        return d.result
