"""MuJoCo backend: the simulated robot of ``sim_service`` over the bus.

The simulator plays the robot's controller: it publishes encoder samples on
``sim/joint_sensor`` every 2 ms and servoes to the references on ``sim/joint_ref``.
"""

from __future__ import annotations

import numpy as np

from robot_bridge.backend import Arr, JointSample, RobotBackend
from schemas.base import Message
from schemas.keys import Keys
from schemas.robot import HandCommand, JointCommand, JointState
from services.handler import Emitter, Sub


class MujocoBackend(RobotBackend):
    """Drives the simulated Smart-Six through the simulator's sensor and reference streams."""

    def __init__(self, keys: Keys) -> None:
        """Use the key expressions of one robot."""
        self.keys = keys
        self._sample: JointSample | None = None

    def subscriptions(self) -> list[Sub]:
        """The simulator's encoder stream."""
        return [Sub(self.keys.sim_joint_sensor, JointState, sources=("sim",))]

    def on_message(self, key: str, msg: Message) -> None:
        """Keep the newest encoder sample."""
        if isinstance(msg, JointState):
            self._sample = JointSample(msg.stamp, np.array(msg.q), np.array(msg.qd))

    def latest_sample(self) -> JointSample | None:
        """The newest encoder sample."""
        return self._sample

    def send(
        self, out: Emitter, step: int, t: float, q_ref: Arr, qd_ref: Arr, hand_close: bool | None
    ) -> None:
        """Publish the servo reference and, when given, the hand command."""
        out.emit(self.keys.sim_joint_ref, JointCommand, stamp=t, step=step,
                 q_ref=tuple(float(x) for x in q_ref), qd_ref=tuple(float(x) for x in qd_ref))
        if hand_close is not None:
            out.emit(self.keys.sim_hand_ref, HandCommand, stamp=t, close=hand_close,
                     reason="forwarded by bridge")
