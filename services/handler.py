"""The seam between a service's logic and its transport.

A service is a :class:`ServiceHandler`: it receives typed messages through
:meth:`ServiceHandler.on_message` and does its work in :meth:`ServiceHandler.on_tick`,
emitting messages through an :class:`Emitter`. The same handler runs

- in its own process over Zenoh (``services.node.run_handler``), in lockstep or real time;
- in one process with the other handlers (``ballcatch.inprocess``), for fast campaigns.

Because delivery order is fixed (all messages of earlier rounds before a tick, each key's
messages in sequence order, keys in subscription order), both give identical results.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from dataclasses import dataclass
from typing import Any, Protocol, TypeVar

from schemas.base import Message

M = TypeVar("M", bound=Message)


@dataclass(frozen=True)
class Sub:
    """One subscription: key, message type, and how to deliver it."""

    key: str
    cls: type[Message]
    frames: bool = False  # header in the attachment, pixels in the payload
    latest_only: bool = False  # real time: keep only the newest sample (ring of one)
    # the services allowed to publish on this key (None: anyone). A message claiming another
    # source is rejected: one stray publisher cannot poison a stream's sequence numbers.
    # (This is a consistency check, not security: the routers' access control is.)
    sources: tuple[str, ...] | None = None


class Emitter(Protocol):
    """Where a handler's outputs go; fills ``source`` and ``seq``."""

    def emit(self, key: str, cls: type[M], payload: bytes | None = None, **fields: Any) -> M:
        """Build ``cls(**fields)`` with source and sequence number, and send it on ``key``."""
        ...


class SeqEmitterBase:
    """Shared part of emitters: per-key sequence numbers and message construction."""

    def __init__(self, source: str) -> None:
        """Start every key's sequence at 0."""
        self.source = source
        self.last_seq: dict[str, int] = {}

    def build(self, key: str, cls: type[M], fields: dict[str, Any]) -> M:
        """Construct the message with the next sequence number of ``key``."""
        seq = self.last_seq.get(key, -1) + 1
        msg = cls(source=self.source, seq=seq, **fields)
        self.last_seq[key] = seq
        return msg


class ServiceHandler(ABC):
    """Logic of one service, independent of transport and clock."""

    name: str = "service"
    rounds: tuple[int, ...] = (0,)  # lockstep rounds in which on_tick runs

    @abstractmethod
    def subscriptions(self) -> list[Sub]:
        """Streams this service consumes, in delivery order."""

    @abstractmethod
    def on_message(self, key: str, msg: Message, payload: bytes | None) -> None:
        """Take one validated message (buffer it; do the work in on_tick)."""

    @abstractmethod
    def on_tick(self, step: int, t: float, rnd: int, out: Emitter) -> None:
        """Do the work of control step ``step`` (time ``t``), lockstep round ``rnd``."""

    def reset(self, episode: int) -> None:  # noqa: B027 - an optional hook
        """Forget per-throw state at the start of lockstep episode ``episode``."""

    def counters(self) -> dict[str, int]:
        """Service-specific counters for the health report."""
        return {}
