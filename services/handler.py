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

import secrets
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


def new_session() -> int:
    """A fresh publisher session id: 63 random bits, never 0 (an older build's messages).

    Drawn from the operating system's generator, not :mod:`random`: a seeded run's draws
    stay the same whatever the sessions are.
    """
    return secrets.randbits(63) or 1


class SeqEmitterBase:
    """Shared part of emitters: one publisher session, per-key sequence numbers from 0.

    ``session``: the id every message of this emitter names (:attr:`Message.session`);
    None draws a fresh one (:func:`new_session`). A new emitter (a restarted process) is a
    new session whose numbers start again at 0.
    """

    def __init__(self, source: str, session: int | None = None) -> None:
        """Start every key's sequence at 0, in a new session unless ``session`` names one."""
        self.source = source
        self.session = new_session() if session is None else session
        self.last_seq: dict[str, int] = {}

    def build(self, key: str, cls: type[M], fields: dict[str, Any]) -> M:
        """Construct the message with the next sequence number of ``key``."""
        seq = self.last_seq.get(key, -1) + 1
        msg = cls(source=self.source, seq=seq, session=self.session, **fields)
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
