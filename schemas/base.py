"""Base models shared by every message and configuration.

Every message carries a schema version, the time of the event it describes in the
common time base (seconds), a sequence number, the publisher session that numbers it and the
name of its source.
"""

from __future__ import annotations

from typing import Annotated

from pydantic import BaseModel, ConfigDict, Field, field_validator

SCHEMA_VERSION = 1
"""The one message schema version this build speaks; any other is rejected."""

N_JOINTS = 7
"""Sliding track (prismatic) followed by the six revolute joints of the Smart-Six."""

MAX_STAMP_S = 1.0e10
"""Largest accepted event time [s] (about year 2286 in Unix time)."""

MAX_SESSION = 2**63 - 1
"""Largest publisher session id (:attr:`Message.session`: 63 random bits, drawn per emitter)."""


class FrozenModel(BaseModel):
    """A validated, immutable model: unknown fields, NaN and inf are rejected."""

    model_config = ConfigDict(frozen=True, extra="forbid", allow_inf_nan=False)


Finite = Annotated[float, Field(allow_inf_nan=False)]
"""A finite float, checked in pydantic's core (no Python call per value: the 2 ms messages
carry 14-30 of them)."""
Vec2 = tuple[Finite, Finite]
Vec3 = tuple[Finite, Finite, Finite]
Vec4 = tuple[Finite, Finite, Finite, Finite]
Mat3 = tuple[Vec3, Vec3, Vec3]
JointVec = Annotated[tuple[Finite, ...], Field(min_length=N_JOINTS, max_length=N_JOINTS)]
SourceName = Annotated[str, Field(pattern=r"^[a-z][a-z0-9_\-]{0,63}$")]
Stamp = Annotated[float, Field(ge=0.0, le=MAX_STAMP_S)]


class Message(FrozenModel):
    """Common header of every message on the bus.

    ``stamp`` is the time of the event the message describes (exposure time for a frame,
    sample time for a joint state), in seconds of the common time base: simulated time in
    lockstep, the control PC's wall clock in real time.

    ``seq`` counts the messages of one key within one publisher *session*: ``session`` is a
    random id its emitter draws when it starts (a restarted process draws a new one and
    counts from 0 again), so receivers keep numbers per (key, session) and the numbers of one
    session never make another's look old. A message without it (an older build's) decodes
    as session 0.
    """

    version: int = SCHEMA_VERSION
    stamp: Stamp  # [s] event time in the common time base
    seq: Annotated[int, Field(ge=0)]  # sequence number of the key within the session
    source: SourceName  # name of the publishing service
    session: Annotated[int, Field(ge=0, le=MAX_SESSION)] = 0  # the publisher session

    @field_validator("version")
    @classmethod
    def _known_version(cls, v: int) -> int:
        if v != SCHEMA_VERSION:
            raise ValueError(f"unknown schema version {v} (this build speaks {SCHEMA_VERSION})")
        return v
