"""Clock offset between hosts: an NTP-style exchange over Zenoh queries.

The control PC's services answer ``bc/<robot>/time/sync/<name>`` with a
:class:`~schemas.clock.TimeSyncReply` (their receive and transmit times). A client sends
at t0, the server receives at t1 and answers at t2, the client receives at t3:

    offset theta = ((t1 - t0) + (t2 - t3)) / 2,   round trip delta = (t3 - t0) - (t2 - t1)

Of several exchanges the one with the smallest round trip is kept (its offset error is at
most delta / 2); an answer that cannot come from a real exchange (negative or implausibly
long round trip, the server answering before it received, the wrong key or source, a
malformed payload) is rejected, never kept. Every answer of every exchange is collected;
possible answers from more than one session (a forged server with the server's own
credentials) make the estimate fail rather than pick one. The vision PC adds theta to its
own clock so that exposure times are in the control PC's time base, and measures again
every few seconds (:class:`ClockOffset`): two hosts' clocks drift apart by tens of
microseconds a second, never by seconds, so an estimate that moves by more than
:data:`MAX_OFFSET_STEP_S` from the one in use is refused, counted and logged as a fault,
and the offset in use stays.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass

import zenoh

from schemas.clock import TimeSyncReply
from schemas.errors import BallCatchError, MessageError
from services.codec import decode, encode


class TimeSyncError(BallCatchError):
    """No usable answer from the time server."""


MAX_ROUND_TRIP_S = 0.5
"""[s] an exchange slower than this says nothing useful about the offset: rejected."""
MAX_OFFSET_STEP_S = 0.02
"""[s] the most a new estimate may differ from the offset in use. Quartz clocks drift by
at most about 100 ppm (a millisecond in 10 s between re-syncs), and each estimate is within
half its round trip (a few milliseconds on a lab link): 20 ms covers both with margin, and
is a fraction of one camera period (8.9 ms) times two. A larger step is a forged server, a
clock set by hand, or NTP stepping a host: refused, never adopted."""
RESYNC_S = 10.0
"""[s] how often the vision PC measures the offset again."""


@dataclass(frozen=True)
class OffsetEstimate:
    """Result of :func:`estimate_offset`."""

    offset_s: float  # [s] add to the local clock to get the server's
    round_trip_s: float  # [s] of the exchange kept
    samples: int
    rejected: int = 0  # answers that were not usable (forged, malformed, implausible)
    repliers: int = 1  # sessions whose answers were usable (more than one: refused)


def exchange(t0: float, t1: float, t2: float, t3: float,
             max_round_trip_s: float = MAX_ROUND_TRIP_S) -> tuple[float, float] | None:
    """(offset, round trip) of one exchange, or None when it cannot be a real one.

    A real exchange has the client's receive after its send (t3 >= t0), the server's
    answer after its receive (t2 >= t1) and so a round trip ``delta >= 0``; one longer than
    ``max_round_trip_s`` bounds the offset too loosely. A forged answer with a negative
    round trip would otherwise always win (the smallest round trip is kept).
    """
    if not all(math.isfinite(x) for x in (t0, t1, t2, t3)):
        return None
    if t3 < t0 or t2 < t1:
        return None
    delta = (t3 - t0) - (t2 - t1)
    if delta < 0.0 or delta > max_round_trip_s:
        return None
    return ((t1 - t0) + (t2 - t3)) / 2.0, delta


def serve_time(session: zenoh.Session, key: str, now: Callable[[], float] = time.time,
               source: str | None = None) -> object:
    """Declare a queryable answering time-sync queries with ``now()``; returns it.

    ``source``: the serving service's name, by default the last chunk of ``key``
    (:func:`estimate_offset` checks it).
    """
    name = source if source is not None else key.rsplit("/", 1)[-1]
    seq = [0]

    def on_query(q: zenoh.Query) -> None:
        t1 = now()
        seq[0] += 1
        reply = TimeSyncReply(stamp=now(), seq=seq[0], source=name, receive_time=t1)
        q.reply(key, encode(reply))

    return session.declare_queryable(key, on_query)


def estimate_offset(session: zenoh.Session, key: str, n: int = 8,
                    now: Callable[[], float] = time.time, timeout_s: float = 2.0,
                    max_round_trip_s: float = MAX_ROUND_TRIP_S) -> OffsetEstimate:
    """Offset of the server's clock relative to ``now`` from ``n`` exchanges.

    Only answers on ``key`` itself, from the service it names (``time/sync/<name>``:
    ``source`` must be ``name``), that decode and describe a possible exchange
    (:func:`exchange`) are used; the others are counted in ``rejected``. The routers'
    access control lets only that service declare the queryable and reply.

    Raises:
        TimeSyncError: no exchange got a usable answer.
    """
    server = key.rsplit("/", 1)[-1]
    best: dict[str, tuple[float, float]] = {}  # replier session -> (offset, round trip)
    got = rejected = 0
    for _ in range(n):
        t0 = now()
        # every server on the key answers, each answer delivered (no consolidation: zenoh's
        # default keeps one reply per key, so a forged one could hide the real one)
        for reply in session.get(key, target=zenoh.QueryTarget.ALL,
                                 consolidation=zenoh.ConsolidationMode.NONE, timeout=timeout_s):
            t3 = now()
            if reply.ok is None:
                continue
            try:
                r = decode(TimeSyncReply, reply.ok.payload.to_bytes())
            except MessageError:
                rejected += 1
                continue
            ex = exchange(t0, r.receive_time, r.stamp, t3, max_round_trip_s)
            if str(reply.ok.key_expr) != key or r.source != server or ex is None:
                rejected += 1
                continue
            got += 1
            rid = reply.replier_id  # the answering session (its zid) and queryable (eid)
            who = str(rid.zid) if rid is not None else "?"
            if who not in best or ex[1] < best[who][1]:
                best[who] = (ex[0], ex[1])
    if not best:
        raise TimeSyncError(f"no usable answer on {key} ({rejected} rejected; is the "
                            "control PC's service up?)")
    if len(best) > 1:  # one server serves a key: the others are forged, and none can tell which
        offsets = ", ".join(f"{o:+.4f} s" for o, _ in best.values())
        raise TimeSyncError(f"{len(best)} sessions answer {key} with possible exchanges "
                            f"(offsets {offsets}): one is not the {server}; refusing to pick")
    (offset, round_trip), = best.values()
    return OffsetEstimate(offset, round_trip, got, rejected, len(best))


class ClockOffset:
    """The offset in use (control PC's clock minus this host's), kept up to date.

    ``update`` adopts a new estimate only when it is within ``max_step_s`` of the offset
    in use; a larger step is refused: counted in ``refused``, the last refused value kept
    in ``last_refused_s``, and the offset in use unchanged. The first estimate is adopted
    as it is (it has nothing to be compared with; the start-up exchange refuses answers
    from two sessions, :func:`estimate_offset`).
    """

    def __init__(self, base_s: float = 0.0, max_step_s: float = MAX_OFFSET_STEP_S,
                 local: Callable[[], float] = time.time) -> None:
        self.base_s = base_s  # a known offset given by hand (--clock-offset)
        self.max_step_s = max_step_s
        self.measured_s: float | None = None
        self.adopted = 0
        self.refused = 0
        self.last_refused_s: float | None = None
        self._local = local

    @property
    def offset_s(self) -> float:
        """[s] add to this host's clock to get the control PC's."""
        return self.base_s + (self.measured_s or 0.0)

    def now(self) -> float:
        """This host's clock in the control PC's time base."""
        return self._local() + self.offset_s

    def update(self, est: OffsetEstimate) -> bool:
        """Adopt ``est`` if it is a possible step from the offset in use; False if refused."""
        if not math.isfinite(est.offset_s):
            self.refused += 1
            self.last_refused_s = est.offset_s
            return False
        if self.measured_s is not None and abs(est.offset_s - self.measured_s) > self.max_step_s:
            self.refused += 1
            self.last_refused_s = est.offset_s
            return False
        self.measured_s = est.offset_s
        self.adopted += 1
        return True
