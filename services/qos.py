"""Quality of service per stream (docs/design.md section 6), by the stream table's class.

Control and state topics: express, congestion control BLOCK, priority REAL_TIME.
Camera frames: DROP in real time (a late frame is worth nothing), BLOCK in lockstep (every
frame is waited for), priority DATA_HIGH, latest-only subscribers in real time.
Everything else: BLOCK at DATA priority.
"""

from __future__ import annotations

from dataclasses import dataclass

import zenoh

from schemas import streams


@dataclass(frozen=True)
class Qos:
    """Publisher settings for one stream."""

    congestion: zenoh.CongestionControl
    priority: zenoh.Priority
    express: bool


CONTROL = Qos(zenoh.CongestionControl.BLOCK, zenoh.Priority.REAL_TIME, True)
FRAMES = Qos(zenoh.CongestionControl.DROP, zenoh.Priority.DATA_HIGH, True)
FRAMES_LOCKSTEP = Qos(zenoh.CongestionControl.BLOCK, zenoh.Priority.DATA_HIGH, True)
DATA = Qos(zenoh.CongestionControl.BLOCK, zenoh.Priority.DATA, False)

CLASSES: dict[str, Qos] = {streams.CONTROL: CONTROL, streams.FRAMES: FRAMES,
                           streams.DATA: DATA}
"""The publisher settings of each QoS class of the stream table (frames: in real time)."""


def qos_for(key: str, lockstep: bool = False) -> Qos:
    """The QoS of a stream, from its class in :data:`schemas.streams.STREAMS`.

    A key that is not in the table (a test's own) is ``data``. In lockstep every message is
    waited for, a frame too: frames BLOCK there (a frame dropped on the way would leave the
    vision service waiting for it until its timeout). What goes to an observer may still be
    dropped by the router (:func:`ballcatch.security.observer_qos`).
    """
    s = streams.stream_of_key(key)
    name = streams.DATA if s is None else s.qos
    if name == streams.FRAMES and lockstep:
        return FRAMES_LOCKSTEP
    return CLASSES[name]
