"""Comau C4G Open: packets, units, the PC-side server, the bridge backend and an emulator."""

from robot_bridge.c4g.backend import C4gBackend
from robot_bridge.c4g.config import C4gConfig, EmulatorConfig
from robot_bridge.c4g.packets import (
    C4gError,
    C4gTimeoutError,
    HandshakeError,
    InitPacketError,
    Mode,
    PacketLengthError,
)
from robot_bridge.c4g.server import C4gServer, C4gSession

__all__ = [
    "C4gBackend",
    "C4gConfig",
    "C4gError",
    "C4gServer",
    "C4gSession",
    "C4gTimeoutError",
    "EmulatorConfig",
    "HandshakeError",
    "InitPacketError",
    "Mode",
    "PacketLengthError",
]
