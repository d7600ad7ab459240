"""Joint state, joint command, hand command and hand state."""

from __future__ import annotations

from typing import Annotated, Literal

from pydantic import Field

from schemas.base import N_JOINTS, Finite, Message

_ABS_LIMIT = 100.0  # [rad or m] anything beyond this is not a joint value but garbage

BoundedJointVec = Annotated[
    tuple[Annotated[Finite, Field(ge=-_ABS_LIMIT, le=_ABS_LIMIT)], ...],
    Field(min_length=N_JOINTS, max_length=N_JOINTS)]
"""Seven finite joint values within +-100 (rad or m): beyond is not a joint value but
garbage. Checked in pydantic's core, every 2 ms on the bridge and the controller."""


class JointState(Message):
    """Measured joint positions and velocities at sample time ``stamp`` (control step ``step``)."""

    step: Annotated[int, Field(ge=0)]
    q: BoundedJointVec  # [m, rad] track then j1..j6
    qd: BoundedJointVec  # [m/s, rad/s]
    # the bridge's: running, stopping, stopped (its watchdog), fault (a link fault), held
    # (the robot does not follow the PC's references: a C4G axis in standby or monitor,
    # the drives off; the bridge's reference tracks the measured pose meanwhile)
    mode: Literal["running", "stopping", "stopped", "fault", "held"] = "running"


class JointCommand(Message):
    """Position and velocity reference for control step ``step`` (sent every 2 ms)."""

    step: Annotated[int, Field(ge=0)]
    q_ref: BoundedJointVec  # [m, rad]
    qd_ref: BoundedJointVec  # [m/s, rad/s]


class HandCommand(Message):
    """Close or open the fingers."""

    close: bool
    reason: Annotated[str, Field(max_length=200)] = ""


class HandState(Message):
    """Finger angles and how closed the hand is (0 open, 1 closed)."""

    finger_angles: Annotated[tuple[Finite, ...], Field(min_length=4, max_length=4)]  # [rad]
    closed_fraction: Annotated[float, Field(ge=0.0, le=1.0)]
    commanded_close: bool
