"""Byte-level helpers playing the C4G side for the pure session tests."""

from __future__ import annotations

import numpy as np

from robot_bridge.c4g.config import EmulatorConfig
from robot_bridge.c4g.emulator import PACKET_INDEX, emulator_init
from robot_bridge.c4g.packets import DRIVE_ON, AxisIn, C4gPacket, Header, Mode, PcPacket
from robot_bridge.c4g.server import C4gSession
from robot_bridge.c4g.units import JointScales

ECFG = EmulatorConfig()
SCALES = JointScales.build(ECFG.tx_rate, ECFG.calibration, [True] + [False] * 6, 0.2)
INIT = emulator_init(ECFG, SCALES)
Q0 = np.array([0.1, 0.2, 0.3, -1.0, 0.0, -0.5, 0.1])
DT = 0.002


def cycle_bytes(seq: int, q=Q0, mode: int = Mode.ABS_POSITION, status: int = DRIVE_ON,
                n: int = 7) -> bytes:
    """A C4G packet with actual positions ``q`` [m, rad] on every axis in ``mode``."""
    pos = SCALES.to_motor(q)
    axes = [AxisIn(mode)] * n
    for j, idx in enumerate(PACKET_INDEX):
        axes[idx] = AxisIn(mode, actualPosition=float(pos[j]))
    return C4gPacket(Header(seq, (status, 0, 0, 0)), tuple(axes)).pack()


def sync_bytes(seq: int) -> bytes:
    """A handshake sync packet (7 axes in monitor mode)."""
    return cycle_bytes(seq, mode=Mode.MONITOR)


def running_session(session: C4gSession | None = None) -> C4gSession:
    """A session taken through the restart handshake (seq 1..12)."""
    s = session or C4gSession()
    for seq in range(1, 10):
        s.handle(sync_bytes(seq), 0.0)
    s.handle(INIT.pack(), 0.0)
    for seq in (11, 12):
        s.handle(sync_bytes(seq), 0.0)
    return s


def targets(reply: bytes) -> np.ndarray:
    """Joint targets [m, rad] of a PC answer, order [track, j1..j6]."""
    pkt = PcPacket.unpack(reply, 7)
    return SCALES.to_si([pkt.axes[i].targetPosition for i in PACKET_INDEX])


def modes(reply: bytes) -> list[int]:
    """The mode of every axis of a PC answer."""
    return [a.mode for a in PcPacket.unpack(reply, 7).axes]
