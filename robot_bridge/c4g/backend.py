"""The C4G Open backend of the robot bridge: the real controller (or its emulator) over UDP.

Joint samples come from the newest C4G packet (converted to SI, order [track, j1..j6]
through the init packet's axis map); :meth:`C4gBackend.send` stores the reference that the
server answers the next C4G packet with (one cycle of transport latency, as on the robot).
The hand is not on the C4G: hand commands go to ``sim_hand_ref`` when keys are given.
"""

from __future__ import annotations

import numpy as np

from robot_bridge.backend import Arr, JointSample, RobotBackend
from robot_bridge.c4g.packets import C4gError
from robot_bridge.c4g.server import C4gServer, Cycle
from schemas.base import Message
from schemas.keys import Keys
from schemas.robot import HandCommand
from services.handler import Emitter, Sub


class C4gBackend(RobotBackend):
    """Drives the Smart-Six through a :class:`~robot_bridge.c4g.server.C4gServer`."""

    def __init__(self, server: C4gServer, keys: Keys | None = None,
                 first_step: int | None = None) -> None:
        """Use a started (or to be started) server.

        Args:
            server: the PC-side UDP server.
            keys: when given, hand commands are forwarded on ``keys.sim_hand_ref``.
            first_step: lockstep step of the first running C4G cycle; None binds it to the
                step of the first :meth:`wait_for_cycle` call.
        """
        self.server = server
        self.keys = keys
        self.first_step = first_step

    def subscriptions(self) -> list[Sub]:
        """None: the robot is reached over its own link."""
        return []

    def on_message(self, key: str, msg: Message) -> None:
        """Nothing to take from the bus."""

    def latest_sample(self) -> JointSample | None:
        """The joints of the newest C4G packet (None before the first running cycle)."""
        cycle, stamp = self.server.latest()
        return None if cycle is None else _sample(cycle, stamp)

    def send(
        self, out: Emitter, step: int, t: float, q_ref: Arr, qd_ref: Arr, hand_close: bool | None
    ) -> None:
        """Store the reference for the next answer; forward a hand command if keys are set."""
        self.server.set_reference(q_ref, qd_ref)
        if hand_close is not None and self.keys is not None:
            out.emit(self.keys.sim_hand_ref, HandCommand, stamp=t, close=hand_close,
                     reason="forwarded by bridge (c4g)")

    def wait_for_cycle(self, step: int, timeout_s: float) -> JointSample:
        """Block until the C4G packet of lockstep step ``step`` has been answered.

        Running cycle ``i`` (0-based, counted by the server over all handshakes) belongs
        to step ``first_step + i``.

        Raises:
            C4gError: ``step`` precedes the first step.
            C4gTimeoutError: the packet did not arrive within ``timeout_s``.
        """
        if self.first_step is None:
            self.first_step = step
        index = step - self.first_step
        if index < 0:
            raise C4gError(f"step {step} precedes the first C4G step {self.first_step}")
        self.server.wait_cycles(index + 1, timeout_s)
        cycle, stamp = self.server.latest()
        if cycle is None:  # pragma: no cover - wait_cycles returned a cycle
            raise C4gError("no C4G cycle")
        return _sample(cycle, stamp)

    def counters(self) -> dict[str, int]:
        """The session's cycle and fault counters."""
        return self.server.counters()


def _sample(cycle: Cycle, stamp: float) -> JointSample:
    return JointSample(stamp, np.array(cycle.q), np.array(cycle.qd))
