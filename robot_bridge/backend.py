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
    """A robot the bridge drives: it yields joint samples and takes references.

    Per cycle the bridge calls :meth:`begin_cycle`, then :meth:`latest_sample` (and
    publishes it when the cycle brought one), and later :meth:`send`. A backend whose
    robot keeps its own cycle (C4G Open) synchronises in :meth:`begin_cycle` and reports a
    broken link through :meth:`fault`; for a bus-fed backend both are no-ops.
    """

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

    def begin_cycle(self, step: int, t: float, lockstep: bool) -> bool:
        """Start control step ``step`` at time ``t`` [s]; True when it brought a new sample.

        In lockstep a backend with its own link waits (bounded) for the robot's cycle of
        the step here. The default: nothing to wait for, the sample is current.
        """
        return True

    def fault(self) -> str | None:
        """Why the robot link is down (the robot is driving off), or None when it is fine."""
        return None

    def fault_detail(self) -> str | None:
        """What the current fault is about (a field and its value, a timing), if known."""
        return None

    def following(self) -> bool:
        """Whether the robot follows the references now (always, for a bus-fed backend).

        A C4G: engaged, every axis in a mode that follows the PC's target, drives on.
        """
        return True

    def link_epoch(self) -> int:
        """Changes whenever the robot's link (re-)engages at its measured pose.

        The bridge then holds the robot where it is (its limit core restarts from the
        sample), as after a fault. Constant (0) for a bus-fed backend.
        """
        return 0

    def counters(self) -> dict[str, int]:
        """Backend counters for the health report (none by default)."""
        return {}

    def close(self) -> None:  # noqa: B027 - an optional hook
        """Release the link (sockets, threads); nothing by default."""
