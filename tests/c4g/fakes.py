"""Byte-level helpers playing the C4G side for the pure session tests.

Every packet comes from :mod:`tests.c4g.peer`, written from the public layout alone (not
from ``robot_bridge/c4g/packets.py``): its scrambled axis map and its own TxRate and
calibration constants are what the session must read from the init packet.
"""

from __future__ import annotations

import numpy as np

from robot_bridge.c4g.server import C4gSession
from tests.c4g import peer

Q0 = np.array([0.1, 0.2, 0.3, -1.0, 0.0, -0.5, 0.1])
DT = 0.002
INIT_BYTES = peer.init_packet()


def cycle_bytes(seq: int, q: np.ndarray = Q0, mode: int = peer.MODE_ABS,
                status: int = peer.DRIVE_ON, qd: np.ndarray | None = None) -> bytes:
    """A C4G packet with actual positions ``q`` [m, rad] on every axis in ``mode``."""
    return peer.cycle_packet(seq, q, qd, mode=mode, status=status)


def sync_bytes(seq: int, q: np.ndarray = Q0, mode: int = peer.MODE_MONITOR) -> bytes:
    """A handshake sync packet (7 axes, monitor mode unless said otherwise)."""
    return peer.cycle_packet(seq, q, mode=mode)


def running_session(session: C4gSession | None = None, sync_mode: int = peer.MODE_MONITOR,
                    q: np.ndarray = Q0) -> C4gSession:
    """A session taken through the full handshake (seq 1..12)."""
    s = session or C4gSession()
    for seq in range(1, 10):
        s.handle(sync_bytes(seq, q, sync_mode), 0.0)
    s.handle(INIT_BYTES, 0.0)
    for seq in (11, 12):
        s.handle(sync_bytes(seq, q, sync_mode), 0.0)
    return s


def reply_of(data: bytes | None, actual: np.ndarray = Q0) -> peer.Reply:
    """A PC answer decoded with the public layout."""
    if data is None:
        raise AssertionError("no answer")
    return peer.read_reply(data, actual)


def targets(data: bytes | None) -> np.ndarray:
    """Joint targets [m, rad] of a PC answer, order [track, j1..j6]."""
    return reply_of(data).target


def modes(data: bytes | None) -> set[int]:
    """The set of modes of the joints' axes in a PC answer."""
    return set(reply_of(data).modes)
