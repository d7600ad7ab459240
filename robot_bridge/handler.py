"""The robot bridge service: limits and watchdog between the controller and a robot.

Round 0 of each step publishes the robot's joint state; round 2 takes the controller's
command of the step, passes it through :class:`~robot_bridge.limits.LimitCore` and sends
the result to the backend. In real time (``rnd == -1``) both happen once per new joint
sample (the robot's own cycle): the handler runs on every delivery, commands included, but
the limit core and its watchdog count robot cycles, and a joint state is published once.
"""

from __future__ import annotations

import numpy as np

from robot_bridge.backend import RobotBackend
from robot_bridge.config import BridgeConfig
from robot_bridge.limits import JointLimits, LimitCore
from schemas.base import Message
from schemas.keys import Keys
from schemas.robot import HandCommand, JointCommand, JointState
from services.handler import Emitter, ServiceHandler, Sub


class BridgeHandler(ServiceHandler):
    """Bridge logic for any backend."""

    name = "bridge"
    rounds = (0, 2)

    def __init__(
        self, cfg: BridgeConfig, keys: Keys, limits: JointLimits, home_q: np.ndarray,
        backend: RobotBackend,
    ) -> None:
        """Hold ``home_q`` until the first command."""
        self.cfg = cfg
        self.keys = keys
        self.backend = backend
        self.core = LimitCore(cfg, limits)
        self.home_q = np.asarray(home_q, dtype=float)
        self.core.reset(self.home_q)
        self._hand: bool | None = None
        self._synced = False
        self._last_sample_t: float | None = None  # real time: the sample last acted on

    def subscriptions(self) -> list[Sub]:
        """Backend streams, then the controller's joint and hand commands."""
        return [
            *self.backend.subscriptions(),
            Sub(self.keys.joint_cmd, JointCommand, sources=("controller",)),
            Sub(self.keys.hand_cmd, HandCommand, sources=("controller",)),
        ]

    def on_message(self, key: str, msg: Message, payload: bytes | None) -> None:
        """Route commands to the core, the rest to the backend."""
        if isinstance(msg, JointCommand) and key == self.keys.joint_cmd:
            self.core.command(np.array(msg.q_ref), np.array(msg.qd_ref))
        elif isinstance(msg, HandCommand) and key == self.keys.hand_cmd:
            self._hand = msg.close
        else:
            self.backend.on_message(key, msg)

    def reset(self, episode: int) -> None:
        """A new episode starts from rest where the robot is."""
        self._synced = False
        self._hand = None
        self._last_sample_t = None

    def on_tick(self, step: int, t: float, rnd: int, out: Emitter) -> None:
        """Round 0: publish joint state. Round 2: send the limited reference."""
        sample = self.backend.latest_sample()
        if sample is None:
            return
        if rnd == -1:
            if sample.t == self._last_sample_t:
                return  # woken by a command: wait for the robot's next sample
            self._last_sample_t = sample.t
        if not self._synced:
            self.core.reset(sample.q)
            self._synced = True
        if rnd in (0, -1):
            out.emit(self.keys.joint_state, JointState, stamp=sample.t, step=step,
                     q=tuple(float(x) for x in sample.q), qd=tuple(float(x) for x in sample.qd),
                     mode=self.core.mode)
        if rnd in (2, -1):
            q_ref, qd_ref, _ = self.core.cycle()
            hand, self._hand = self._hand, None
            self.backend.send(out, step, t, q_ref, qd_ref, hand)

    def counters(self) -> dict[str, int]:
        """Refused / clamped commands and watchdog stops."""
        return self.core.counters.as_dict()
