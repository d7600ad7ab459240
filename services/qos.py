"""Quality of service per stream (docs/design.md section 6).

Control and state topics: express, congestion control BLOCK, priority REAL_TIME.
Camera frames: DROP in real time (a late frame is worth nothing), BLOCK in lockstep (every
frame is waited for), priority DATA_HIGH, latest-only subscribers in real time.
Everything else: BLOCK at DATA priority.
"""

from __future__ import annotations

from dataclasses import dataclass

import zenoh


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

_CONTROL_TAILS = (
    "/clock/",
    "/robot/",
    "/hand/",
    "/sim/joint_",
    "/sim/hand_ref",
    "/vision/",
    "/estimator/",
)


def qos_for(key: str, lockstep: bool = False) -> Qos:
    """The QoS class of a stream, from its key expression.

    In lockstep every message is waited for, a frame too: frames BLOCK there (a frame
    dropped on the way would leave the vision service waiting for it until its timeout).
    What goes to an observer may still be dropped by the router
    (:func:`ballcatch.security.observer_qos`).
    """
    if key.endswith("/camera/frame"):
        return FRAMES_LOCKSTEP if lockstep else FRAMES
    if any(t in key for t in _CONTROL_TAILS):
        return CONTROL
    return DATA
