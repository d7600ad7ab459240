"""The seam between the bridge and a robot: one interface, a backend per robot."""

from __future__ import annotations

from abc import ABC, abstractmethod
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from schemas.base import Message
from services.handler import Emitter, Sub

Arr = npt.NDArray[np.float64]


@dataclass(frozen=True)
class JointSample:
    """Joint positions and velocities measured at ``t`` (the robot's sample time)."""

    t: float
    q: Arr
    qd: Arr


class RobotBackend(ABC):
    """A robot the bridge drives: it yields joint samples and takes references."""

    @abstractmethod
    def subscriptions(self) -> list[Sub]:
        """Bus streams the backend needs (none for a hardware link)."""

    @abstractmethod
    def on_message(self, key: str, msg: Message) -> None:
        """Take a message of one of its subscriptions."""

    @abstractmethod
    def latest_sample(self) -> JointSample | None:
        """The newest joint sample, or None before the first."""

    @abstractmethod
    def send(
        self, out: Emitter, step: int, t: float, q_ref: Arr, qd_ref: Arr, hand_close: bool | None
    ) -> None:
        """Send this cycle's reference (and a hand command when not None) to the robot."""
