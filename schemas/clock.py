"""Clock tick, lockstep acknowledgement and clock-offset exchange."""

from __future__ import annotations

from typing import Annotated

from pydantic import Field

from schemas.base import MAX_SESSION, Message, Stamp

Seq = Annotated[int, Field(ge=0)]
Session = Annotated[int, Field(ge=0, le=MAX_SESSION)]


class ClockTick(Message):
    """Lockstep tick ``step`` at simulated time ``stamp``, published by the simulator.

    ``watermarks`` maps every stream key published up to the previous step (as reported in
    the acknowledgements, plus the simulator's own outputs for this step) to its last
    sequence number: a participant processes the tick only once it has received everything
    up to those numbers on the streams it subscribes to, which makes a run deterministic.
    Each number counts in the publisher session ``sessions`` names for its key (a stream
    absent there: session 0, an older build's tick): a participant waits on and delivers
    that session's messages only. ``lagged`` overrides them per reader (participant name ->
    stream key -> number, in the session ``lagged_sessions`` names) for the streams the lab
    delays (``services.link_delay``): that reader gets a stream's messages up to the lower
    number only, the rest at a later tick.
    """

    step: Seq
    rnd: Annotated[int, Field(ge=0, le=7)] = 0  # round within the step
    episode: Seq = 0  # changes when the simulator starts a new throw from home
    dt: Annotated[float, Field(gt=0.0, le=1.0)]  # [s] control period
    watermarks: dict[str, Seq] = Field(default_factory=dict)
    sessions: dict[str, Session] = Field(default_factory=dict)
    lagged: dict[str, dict[str, Annotated[int, Field(ge=-1)]]] = Field(default_factory=dict)
    lagged_sessions: dict[str, dict[str, Session]] = Field(default_factory=dict)


class LockstepAck(Message):
    """A participant has finished step ``step``; ``published`` = last seq per stream key.

    The numbers count in the acknowledgement's own ``session`` (its sender's emitter numbers
    its acknowledgements and its streams alike).
    """

    step: Seq
    rnd: Annotated[int, Field(ge=0, le=7)] = 0
    published: dict[str, Seq] = Field(default_factory=dict)


class TimeSyncReply(Message):
    """Answer to an NTP-style query: the server's receive and transmit times.

    ``stamp`` is the server's transmit time; the client computes the offset
    theta = ((t1 - t0) + (t2 - t3)) / 2 with its own send (t0) and receive (t3) times.
    """

    receive_time: Stamp  # [s] server clock when the query arrived (t1)
