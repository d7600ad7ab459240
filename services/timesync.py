"""Clock offset between hosts: an NTP-style exchange over Zenoh queries.

The control PC's services answer ``bc/<robot>/time/sync/<name>`` with a
:class:`~schemas.clock.TimeSyncReply` (their receive and transmit times). A client sends
at t0, the server receives at t1 and answers at t2, the client receives at t3:

    offset theta = ((t1 - t0) + (t2 - t3)) / 2,   round trip delta = (t3 - t0) - (t2 - t1)

Of several exchanges the one with the smallest round trip is kept (its offset error is at
most delta / 2). The vision PC adds theta to its own clock so that exposure times are in
the control PC's time base.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass

import zenoh

from schemas.clock import TimeSyncReply
from services.codec import decode, encode
from services.errors import BallCatchError


class TimeSyncError(BallCatchError):
    """No usable answer from the time server."""


@dataclass(frozen=True)
class OffsetEstimate:
    """Result of :func:`estimate_offset`."""

    offset_s: float  # [s] add to the local clock to get the server's
    round_trip_s: float  # [s] of the exchange kept
    samples: int


def serve_time(session: zenoh.Session, key: str, now: Callable[[], float] = time.time,
               source: str = "timesync") -> object:
    """Declare a queryable answering time-sync queries with ``now()``; returns it."""
    seq = [0]

    def on_query(q: zenoh.Query) -> None:
        t1 = now()
        seq[0] += 1
        reply = TimeSyncReply(stamp=now(), seq=seq[0], source=source, receive_time=t1)
        q.reply(key, encode(reply))

    return session.declare_queryable(key, on_query)


def estimate_offset(session: zenoh.Session, key: str, n: int = 8,
                    now: Callable[[], float] = time.time, timeout_s: float = 2.0
                    ) -> OffsetEstimate:
    """Offset of the server's clock relative to ``now`` from ``n`` exchanges.

    Raises:
        TimeSyncError: no exchange got an answer.
    """
    best: tuple[float, float] | None = None
    got = 0
    for _ in range(n):
        t0 = now()
        for reply in session.get(key, timeout=timeout_s):
            t3 = now()
            if reply.ok is None:
                continue
            r = decode(TimeSyncReply, reply.ok.payload.to_bytes())
            t1, t2 = r.receive_time, r.stamp
            delta = (t3 - t0) - (t2 - t1)
            theta = ((t1 - t0) + (t2 - t3)) / 2.0
            got += 1
            if best is None or delta < best[1]:
                best = (theta, delta)
            break
    if best is None:
        raise TimeSyncError(f"no answer on {key} (is the control PC's service up?)")
    return OffsetEstimate(best[0], best[1], got)
