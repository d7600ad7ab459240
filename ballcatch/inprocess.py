"""All services in one process, with the same handlers and the same delivery order.

Messages emitted in a round are delivered before the next round; each handler receives
its keys in subscription order, each key in sequence order: exactly what the lockstep
watermarks give over Zenoh, so ``ballcatch campaign --in-process`` reproduces a
multi-process campaign with the same seed, only faster.
"""

from __future__ import annotations

from collections import defaultdict
from collections.abc import Callable
from typing import Any, Protocol

from schemas.base import Message
from schemas.throw import ThrowResult
from services.handler import M, SeqEmitterBase, ServiceHandler, Sub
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
        self.emitters = {"sim": _Emitter("sim", self)} | {
            h.name: _Emitter(h.name, self) for h in handlers
        }
        self.taps: list[Callable[[str, Message, bytes | None], None]] = []
        rounds = sorted({r for h in handlers for r in h.rounds})
        self.rounds = [[h for h in handlers if r in h.rounds] for r in range(max(rounds) + 1)]

    def post(self, key: str, msg: Message, payload: bytes | None) -> None:
        """Queue a message for every receiver subscribed to ``key`` (and the taps)."""
        for i in self._subs.get(key, ()):
            self._pending[i].append((key, msg, payload))
        for tap in self.taps:
            tap(key, msg, payload)

    def deliver(self, index: int) -> None:
        """Hand receiver ``index`` its queued messages in the fixed order."""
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
        n = len(self._receivers)
        while d.active:
            d.publish(self.emitters["sim"])
            t = d.core.time
            for rnd, members in enumerate(self.rounds):
                for i in range(1, n):
                    self.deliver(i)
                for h in members:
                    h.on_tick(d.step, t, rnd, self.emitters[h.name])
            self.deliver(0)
            d.advance()
        if d.result is None:  # pragma: no cover - an episode always ends with a result
            raise RuntimeError("episode ended without a result")
        return d.result
