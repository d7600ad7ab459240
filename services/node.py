"""A service process on Zenoh: session, typed subscriptions, emitter, health, liveliness.

:class:`ZenohNode` owns the session. Subscriptions decode and validate in Zenoh's callback
thread and put the message into the node's inbox; a malformed payload is counted and
logged (rate-limited), never raised. The service's own thread drains the inbox in a fixed
order and calls its :class:`~services.handler.ServiceHandler`.

Sequence numbers belong to one publisher session (:attr:`schemas.base.Message.session`: a
random id each emitter draws when it starts; a restarted process is a new session counting
from 0), so an inbox keeps the last number accepted per session (:class:`SessionSeq`, the
:data:`MAX_SESSIONS` most recent), and a number of one session never makes another's look
old. What counts for lockstep (the numbers watermarks are checked against: a tick names,
per stream, the session and the number) is only what a stream's authorised publisher sent:
a wildcard put, a message from a source not allowed on the key (the Sub's ``sources``, or
for the services the writers of :data:`schemas.streams.STREAMS`), a malformed payload, a
replay (in its session, an older sequence number and stamp), a number more than
:data:`MAX_SEQ_JUMP` beyond the last one its session accepted, or a stamp far from the
receiver's clock is counted as rejected and changes nothing; a session's number never goes
backwards, except in lockstep to the master's watermark, when it stands further above it
than any publisher can have announced (:meth:`ZenohNode.drop_unannounced`: a forged number
within the jump bound), and messages of a session no tick names are dropped at the next
tick but one. Who may publish at all is the routers' access control
(:mod:`ballcatch.security`); these checks are what is left to a participant's own keys.
"""

from __future__ import annotations

import logging
import queue
import threading
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any, TypeVar

import zenoh

from schemas.base import Message
from schemas.camera import CameraFrameHeader
from schemas.errors import LockstepError, MessageError
from schemas.health import ServiceHealth
from schemas.keys import Keys
from schemas.streams import writers_of
from services.codec import decode, encode
from services.handler import SeqEmitterBase, Sub
from services.log import log_event
from services.qos import qos_for
from services.zenoh_config import ZenohArgs, build_config

M = TypeVar("M", bound=Message)

MAX_FRAME_BYTES = 8192 * 8192 * 3

UNANNOUNCED_SLACK = 10_000
"""Lockstep: how far above the master's watermark a stream's accepted number may be (what
its publishers sent in the current round, not yet acknowledged) before it is dropped
(:meth:`ZenohNode.drop_unannounced`)."""

MAX_SEQ_JUMP = 200_000
"""Largest accepted step of a session's sequence number over the last one accepted (what a
subscriber may have missed of it fits); a number beyond (a forgery, a bug, a counter that
jumped) is rejected and counted (``jumped``), never adopted, so one message cannot make every
real one after it look like a replay. A session an inbox has not seen yet may start at any
number (a subscriber that starts late meets a running publisher); a new session's claims in
an acknowledgement count from 0 (:mod:`services.lockstep`)."""

MAX_SESSIONS = 4
"""Publisher sessions an inbox keeps numbers for per stream: the most recently accepted, and
in lockstep always those the last tick names (:attr:`Inbox.pinned`). A message of another
session evicts the least recently accepted of the rest (counted, ``evicted``): a flood of
fresh session ids cannot grow the table, nor evict the session lockstep waits on."""

MAX_UNNAMED_ITEMS = 256
"""Lockstep: messages of sessions the last tick does not name that an inbox holds at most (a
restarted publisher's first messages wait there for their announcement: one per stream and
round); one more is rejected and counted (``unannounced``): between throws, when no tick
comes to drop them, a flood of them cannot grow the queue without bound."""


@dataclass
class SessionSeq:
    """What an inbox accepted of one publisher session."""

    last_seq: int = -1  # highest sequence number accepted
    last_stamp: float = -1.0  # [s] newest stamp accepted
    used: int = 0  # the inbox's acceptance count at its last one (least recent: evicted first)


@dataclass
class Inbox:
    """Validated messages of one subscription, waiting for the service thread.

    ``items`` hold each message with its payload and the tick count (``gen``) at its arrival.
    """

    sub: Sub
    sources: tuple[str, ...] | None = None  # who may publish (None: anyone)
    items: deque[tuple[Message, bytes | None, int]] = field(default_factory=deque)
    sessions: dict[int, SessionSeq] = field(default_factory=dict)  # per publisher session
    latest: int = 0  # the session of the last message accepted
    pinned: frozenset[int] = frozenset()  # lockstep: sessions the last tick names
    mark: tuple[int, int] | None = None  # lockstep: (session, watermark) of the last tick
    gen: int = 0  # lockstep: ticks seen (calls of drop_unannounced)
    accepted: int = 0
    watermarked: bool = False  # drained by watermarks (a service's, not the runtime's own)
    received: int = 0
    rejected: int = 0
    stale: int = 0
    skewed: int = 0  # stamp further than max_skew_s from the receiver's clock
    foreign: int = 0  # from a source not allowed on this key
    jumped: int = 0  # a sequence number beyond last_seq + MAX_SEQ_JUMP
    unannounced: int = 0  # numbers far above every watermark, dropped at a tick (lockstep)
    evicted: int = 0  # session numbers forgotten for a newer session (MAX_SESSIONS)
    ordered: bool = True  # replays (older numbers) rejected; False: the reader matches itself
    dropped: int = 0  # latest-only: older samples replaced by a newer one

    @property
    def last_seq(self) -> int:
        """The highest number accepted in the session of the last message accepted."""
        return self.seq_of(self.latest)

    def seq_of(self, session: int) -> int:
        """The highest number accepted in ``session`` (-1: none).

        A session whose numbers were evicted still counts what waits of it in the queue.
        """
        st = self.sessions.get(session)
        if st is not None:
            return st.last_seq
        return max((it[0].seq for it in self.items if it[0].session == session), default=-1)

    def session_for(self, key: str, sessions: dict[str, int] | None) -> int:
        """The session ``sessions`` names for ``key``; unnamed: the last one accepted."""
        if sessions is not None and key in sessions:
            return sessions[key]
        return self.latest

    def admit(self, session: int) -> SessionSeq:
        """The numbers of ``session``, a new entry if it has none (evicting one when full).

        The entry evicted is the least recently accepted of those the last tick does not
        name (the pinned ones are never evicted while another can be).
        """
        st = self.sessions.get(session)
        if st is not None:
            return st
        if len(self.sessions) >= MAX_SESSIONS:
            free = [s for s in self.sessions if s not in self.pinned] or list(self.sessions)
            del self.sessions[min(free, key=lambda s: self.sessions[s].used)]
            self.evicted += 1
        st = self.sessions[session] = SessionSeq()
        return st


def _is_stream_key(sample_key: str, sub_key: str) -> bool:
    """Whether a sample's key is a concrete key of the subscription (no wildcard put)."""
    if "*" in sample_key or "$" in sample_key:
        return False
    return sample_key == sub_key or "*" in sub_key or "$" in sub_key


class ZenohNode:
    """One Zenoh session with the project's typed helpers.

    Args:
        name: service name (``source`` of every message it publishes).
        zargs: Zenoh flags.
        keys: key expressions of the robot this service belongs to.
    """

    def __init__(self, name: str, zargs: ZenohArgs, keys: Keys, logger: logging.Logger,
                 table_sources: bool = False) -> None:
        """Open the session and declare the liveliness token.

        ``table_sources``: a subscription that names no ``sources`` accepts only the
        writers of its key in :data:`schemas.streams.STREAMS` (the services do this; ad hoc
        nodes of tests and benchmarks publish under other names).
        """
        self.name = name
        self.table_sources = table_sources
        # lockstep (set by the lockstep runtime): every stream's sequence numbers only grow
        # (a restarted participant resumes above them), so any older one is a replay,
        # whatever its stamp (in real time a restarted publisher starts again at 0 with
        # newer stamps, which are taken); and no frame may be dropped (services.qos)
        self.lockstep = False
        self.keys = keys
        self.log = logger
        self.session = zenoh.open(build_config(zargs))
        self._cond = threading.Condition()
        self._inboxes: dict[str, Inbox] = {}
        self._internal: dict[str, Inbox] = {}
        self._subscribers: list[Any] = []
        self._publishers: dict[str, zenoh.Publisher] = {}
        self._queryables: list[Any] = []
        self.emitter = ZenohEmitter(self)
        self.counters: dict[str, int] = {}
        self._started = time.monotonic()
        self._token: Any = None
        self._closed = False
        # the receiver's clock (simulated time in lockstep, wall time in real time): messages
        # stamped further than max_skew_s from it are rejected; None until it is known
        self.now: Callable[[], float] | None = None
        self.max_skew_s = 10.0

    def announce(self) -> None:
        """Declare the liveliness token (after the subscriptions: then "alive" means ready)."""
        if self._token is None:
            self._token = self.session.liveliness().declare_token(self.keys.alive(self.name))

    # ----------------------------------------------------------------- subscriptions
    def subscribe(self, sub: Sub) -> Inbox:
        """Declare a subscription whose validated messages land in an :class:`Inbox`."""
        inbox = Inbox(sub, sources=self._sources(sub), watermarked=True)
        self._inboxes[sub.key] = inbox
        self._declare(inbox)
        return inbox

    def subscribe_internal(self, sub: Sub, ordered: bool = True) -> Inbox:
        """A subscription of the runtime itself (ticks, acks): not drained by :meth:`drain`.

        ``ordered`` False: no replay check on sequence numbers (the lockstep master's acks,
        which it matches to the round itself: a forged number there must not make the real
        acknowledgements look like replays).
        """
        inbox = Inbox(sub, sources=self._sources(sub), ordered=ordered)
        self._internal[sub.key] = inbox
        self._declare(inbox)
        return inbox

    def _sources(self, sub: Sub) -> tuple[str, ...] | None:
        """Who may publish on ``sub.key``: the Sub's own list, else (services) the table's."""
        if sub.sources is not None or not self.table_sources:
            return sub.sources
        return writers_of(sub.key)

    def take(self, inbox: Inbox, timeout_s: float) -> Message | None:
        """Pop the oldest message of an inbox, waiting up to ``timeout_s``; None on timeout."""
        with self._cond:
            if not self._cond.wait_for(lambda: bool(inbox.items) or self._closed, timeout_s):
                return None
            if not inbox.items:
                return None
            return inbox.items.popleft()[0]

    def _declare(self, inbox: Inbox) -> None:

        def on_sample(sample: zenoh.Sample) -> None:
            self._accept(inbox, sample)

        self._subscribers.append(self.session.declare_subscriber(inbox.sub.key, on_sample))

    def _accept(self, inbox: Inbox, sample: zenoh.Sample) -> None:
        if not _is_stream_key(str(sample.key_expr), inbox.sub.key):
            with self._cond:  # a wildcard put: no single publisher's stream
                inbox.foreign += 1
                inbox.rejected += 1
                n = inbox.foreign
            if n <= 5 or n % 1000 == 0:
                log_event(self.log, logging.WARNING, "rejected a wildcard put",
                          key=inbox.sub.key, sample_key=str(sample.key_expr), foreign=n)
            return
        try:
            msg, payload = self._decode(inbox.sub, sample)
        except MessageError as exc:
            with self._cond:
                inbox.rejected += 1
                n = inbox.rejected
            if n <= 5 or n % 1000 == 0:
                log_event(self.log, logging.WARNING, "rejected message", key=inbox.sub.key,
                          error=str(exc), rejected=n)
            return
        now = self.now() if self.now is not None else None
        with self._cond:
            if inbox.sources is not None and msg.source not in inbox.sources:
                inbox.foreign += 1
                inbox.rejected += 1
                return
            if now is not None and abs(msg.stamp - now) > self.max_skew_s:
                inbox.skewed += 1  # far in the past or the future of this service's clock
                inbox.rejected += 1
                return
            st = inbox.sessions.get(msg.session)
            last = -1 if st is None else st.last_seq
            if inbox.ordered and last >= 0 and msg.seq > last + MAX_SEQ_JUMP:
                inbox.jumped += 1  # not adopted: the real numbers after it stay valid
                inbox.rejected += 1
                n = inbox.jumped
                if n <= 5 or n % 1000 == 0:
                    log_event(self.log, logging.WARNING, "rejected a sequence number jump",
                              key=inbox.sub.key, source=msg.source, session=msg.session,
                              seq=msg.seq, last_seq=last, jumped=n)
                return
            if inbox.ordered and st is not None and msg.seq <= last and (
                    self.lockstep or msg.stamp <= st.last_stamp):
                inbox.stale += 1  # a replay or a duplicate: older in seq (and time)
                inbox.rejected += 1
                return
            if (self.lockstep and inbox.ordered and inbox.mark is not None
                    and msg.session == inbox.mark[0]
                    and msg.seq > inbox.mark[1] + UNANNOUNCED_SLACK):
                inbox.unannounced += 1  # what drop_unannounced would undo: never taken
                inbox.rejected += 1
                return
            if (self.lockstep and inbox.watermarked and inbox.ordered
                    and msg.session not in inbox.pinned
                    and sum(it[0].session not in inbox.pinned for it in inbox.items)
                    >= MAX_UNNAMED_ITEMS):
                inbox.unannounced += 1  # no tick named its session: a flood of them
                inbox.rejected += 1
                return
            st = inbox.admit(msg.session)
            # never backwards: in real time an older number with a newer stamp (a forgery in
            # this session) is taken but must not undo what a watermark counted
            st.last_seq = max(st.last_seq, msg.seq)
            st.last_stamp = max(st.last_stamp, msg.stamp)
            inbox.accepted += 1
            st.used = inbox.accepted
            inbox.latest = msg.session
            inbox.received += 1
            if inbox.sub.latest_only and inbox.items:
                inbox.dropped += len(inbox.items)
                inbox.items.clear()
            inbox.items.append((msg, payload, inbox.gen))
            self._cond.notify_all()

    @staticmethod
    def _decode(sub: Sub, sample: zenoh.Sample) -> tuple[Message, bytes | None]:
        if not sub.frames:
            return decode(sub.cls, sample.payload.to_bytes()), None
        att = sample.attachment
        if att is None:
            raise MessageError(f"{sub.key}: frame without header attachment")
        header = decode(CameraFrameHeader, att.to_bytes())
        payload = sample.payload.to_bytes()
        if len(payload) != header.payload_size() or len(payload) > MAX_FRAME_BYTES:
            raise MessageError(
                f"{sub.key}: payload of {len(payload)} bytes, header announces "
                f"{header.payload_size()} ({header.roi.w}x{header.roi.h}x3)"
            )
        return header, payload

    def drain(
        self, watermarks: dict[str, int] | None = None, sessions: dict[str, int] | None = None,
    ) -> list[tuple[str, Message, bytes | None]]:
        """Take waiting messages: keys in subscription order, each in arrival order.

        With ``watermarks`` (lockstep), only messages of the session ``sessions`` names for
        the key (:meth:`Inbox.session_for`) up to its watermark are taken; later ones
        (published in the current round) and other sessions' wait, so delivery does not
        depend on network timing.
        """
        out: list[tuple[str, Message, bytes | None]] = []
        with self._cond:
            for key, inbox in self._inboxes.items():
                if watermarks is None:
                    out.extend((key, m, p) for m, p, _ in inbox.items)
                    inbox.items.clear()
                    continue
                limit = watermarks.get(key, -1)
                session = inbox.session_for(key, sessions)
                kept: deque[tuple[Message, bytes | None, int]] = deque()
                for it in inbox.items:
                    if it[0].session == session and it[0].seq <= limit:
                        out.append((key, it[0], it[1]))
                    else:
                        kept.append(it)
                inbox.items = kept
        return out

    def drop_unannounced(self, watermarks: dict[str, int], sessions: dict[str, int] | None = None,
                         also: dict[str, int] | None = None,
                         slack: int = UNANNOUNCED_SLACK) -> int:
        """Lockstep, at a tick: forget numbers no watermark can account for; how many streams.

        ``watermarks`` and ``sessions`` are the master's (every number its participants
        announced, and the session it counts in); ``also``: another session named per key
        (a delayed reader's lagged watermarks). Those sessions are pinned (never evicted,
        :meth:`Inbox.admit`). A stream whose number in the named session is more than
        ``slack`` above its watermark took a number no publisher announced (a forgery
        within :data:`MAX_SEQ_JUMP`, a counter that jumped): it goes back to the watermark,
        and the queued messages above that bound are dropped, so the real messages after
        it are accepted and delivered again (a number that far above arrives after the tick
        is rejected at once). A message of a session no tick named, queued
        at the previous tick already, is never announced (a forged session, a lost
        publisher's leftovers) and is dropped too: both counted as ``unannounced``.
        Messages of the current round, not yet announced (a restarted publisher's first
        ones in their new session), are a few numbers above the watermark, or have waited
        no tick yet.
        """
        n = 0
        with self._cond:
            for key, ib in self._inboxes.items():
                if not ib.ordered:
                    continue
                session = ib.session_for(key, sessions)
                named = {session} if also is None or key not in also else {session, also[key]}
                ib.pinned = frozenset(named)
                w = watermarks.get(key)
                ib.mark = None if w is None else (session, w)
                st = ib.sessions.get(session)
                over = w is not None and st is not None and st.last_seq > w + slack
                if over and st is not None and w is not None:
                    st.last_seq = w
                kept = deque(it for it in ib.items
                             if (it[0].session in named or it[2] >= ib.gen)
                             and not (over and w is not None and it[0].session == session
                                      and it[0].seq > w + slack))
                gone = len(ib.items) - len(kept)
                ib.gen += 1
                if not over and not gone:
                    continue
                ib.unannounced += int(over) + gone
                ib.items = kept
                n += 1
                if over or ib.unannounced <= 5 or ib.unannounced % 1000 == 0:
                    log_event(self.log, logging.WARNING, "dropped unannounced sequence numbers",
                              key=key, session=session, watermark=w, unannounced=ib.unannounced)
        return n

    def wait_for(self, watermarks: dict[str, int], timeout_s: float,
                 sessions: dict[str, int] | None = None) -> None:
        """Block until every subscribed key in ``watermarks`` reached its sequence number.

        The number counts in the session ``sessions`` names for the key (unnamed: the
        session of the last message the key accepted).

        Raises:
            LockstepError: naming the keys still missing after ``timeout_s``.
        """
        boxes = self._inboxes | self._internal
        relevant = {k: s for k, s in watermarks.items() if k in boxes}

        def reached(k: str) -> int:
            return boxes[k].seq_of(boxes[k].session_for(k, sessions))

        def done() -> bool:
            return all(reached(k) >= s for k, s in relevant.items())

        with self._cond:
            if not self._cond.wait_for(done, timeout=timeout_s):
                missing = {
                    k: (reached(k), s) for k, s in relevant.items() if reached(k) < s
                }
                raise LockstepError(f"{self.name}: no data after {timeout_s}s on {missing}")

    def wait_any(self, timeout_s: float) -> bool:
        """Block until some inbox holds a message; False on timeout."""
        with self._cond:
            return self._cond.wait_for(
                lambda: any(i.items for i in self._inboxes.values()), timeout=timeout_s
            )

    def notify(self) -> None:
        """Wake any thread waiting on the inbox (used at shutdown)."""
        with self._cond:
            self._cond.notify_all()

    # ------------------------------------------------------------------ publishing
    def put(self, key: str, data: bytes, attachment: bytes | None = None) -> None:
        """Publish raw bytes on ``key`` with the stream's QoS (publisher declared once)."""
        pub = self._publishers.get(key)
        if pub is None:
            q = qos_for(key, lockstep=self.lockstep)
            pub = self.session.declare_publisher(
                key, congestion_control=q.congestion, priority=q.priority, express=q.express
            )
            self._publishers[key] = pub
        pub.put(data, attachment=attachment)

    def keep(self, declaration: Any) -> None:
        """Keep a declaration made directly on the session; undeclared at close."""
        self._subscribers.append(declaration)

    def queryable(self, key: str, handler: Any) -> None:
        """Declare a queryable; ``handler(query)`` runs in Zenoh's thread."""
        self._queryables.append(self.session.declare_queryable(key, handler))

    # ---------------------------------------------------------------------- health
    def inbox_counters(self) -> dict[str, int]:
        """Received / rejected / stale / dropped per subscribed key; ``queued``: waiting now."""
        out: dict[str, int] = {}
        with self._cond:
            out["queued"] = sum(len(ib.items) for ib in (self._inboxes | self._internal).values())
            for key, ib in (self._inboxes | self._internal).items():
                tail = key.split("/", 2)[-1]
                out[f"{tail}:received"] = ib.received
                out[f"{tail}:rejected"] = ib.rejected
                out[f"{tail}:stale"] = ib.stale
                out[f"{tail}:skewed"] = ib.skewed
                out[f"{tail}:foreign"] = ib.foreign
                out[f"{tail}:jumped"] = ib.jumped
                out[f"{tail}:unannounced"] = ib.unannounced
                out[f"{tail}:evicted"] = ib.evicted
                out[f"{tail}:dropped"] = ib.dropped
        return out

    def total_rejected(self) -> int:
        """Rejected messages over all subscriptions."""
        with self._cond:
            return sum(ib.rejected for ib in self._inboxes.values())

    def publish_health(self, stamp: float, state: str, extra: dict[str, int]) -> None:
        """Publish a :class:`ServiceHealth` report."""
        counters = self.inbox_counters() | self.counters | extra
        self.emitter.emit(
            self.keys.health(self.name), ServiceHealth, stamp=stamp, state=state,
            uptime_s=time.monotonic() - self._started, counters=counters,
        )

    def close(self) -> None:
        """Undeclare everything and close the session (idempotent)."""
        if self._closed:
            return
        self._closed = True
        for s in self._subscribers:
            s.undeclare()
        for q in self._queryables:
            q.undeclare()
        if self._token is not None:
            self._token.undeclare()
        self.session.close()
        self.notify()


class ZenohEmitter(SeqEmitterBase):
    """Emitter that publishes on the node's session and remembers the last seq per key."""

    def __init__(self, node: ZenohNode) -> None:
        """Bind to a node."""
        super().__init__(node.name)
        self.node = node

    def emit(self, key: str, cls: type[M], payload: bytes | None = None, **fields: Any) -> M:
        """Build and publish; frames carry the header as attachment and pixels as payload."""
        msg = self.build(key, cls, fields)
        self.send(key, msg, payload)
        return msg

    def send(self, key: str, msg: Message, payload: bytes | None = None) -> None:
        """Encode a built message and put it on ``key`` (a frame: header as attachment)."""
        if payload is None:
            self.node.put(key, encode(msg))
        else:
            self.node.put(key, payload, attachment=encode(msg))


class SenderEmitter:
    """The node's emitter, sending from a thread of its own (a real-time loop's outputs).

    A message is built in the caller's thread, as :class:`ZenohEmitter` builds it (validated,
    numbered in the node's publisher session: the same numbers), and handed over; the
    thread encodes and puts the messages in the order they were emitted. The Zenoh put and
    the encoding (tens of microseconds each cycle on a loaded 2-core machine: the
    controller's "publish", docs/benchmarks.md) then run while the loop sleeps, not within
    its cycle. A message that cannot be sent (the session closing) is counted in
    ``failed`` and logged once; the loop goes on. :meth:`close` sends what is queued, then
    stops the thread.
    """

    def __init__(self, node: ZenohNode) -> None:
        """Start the sending thread (before :func:`services.rtloop.lift_helper_threads`)."""
        self.node = node
        self.base = node.emitter
        self.failed = 0
        self._queue: queue.SimpleQueue[tuple[str, Message, bytes | None] | None] = (
            queue.SimpleQueue())
        self._thread = threading.Thread(target=self._run, name=f"{node.name}-sender",
                                        daemon=True)
        self._thread.start()

    def emit(self, key: str, cls: type[M], payload: bytes | None = None, **fields: Any) -> M:
        """Build ``cls(**fields)`` (numbered, validated here) and queue it for the thread."""
        msg = self.base.build(key, cls, fields)
        self._queue.put((key, msg, payload))
        return msg

    def _run(self) -> None:
        while True:
            item = self._queue.get()
            if item is None:
                return
            key, msg, payload = item
            try:
                self.base.send(key, msg, payload)
            except Exception as exc:  # a closing session: counted, logged once
                self.failed += 1
                if self.failed == 1:
                    log_event(self.node.log, logging.WARNING, "message not sent", key=key,
                              error=str(exc))

    def close(self, timeout_s: float = 2.0) -> None:
        """Send what is queued, then stop the thread (idempotent)."""
        if self._thread.is_alive():
            self._queue.put(None)
            self._thread.join(timeout_s)
