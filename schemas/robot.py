"""Joint state, joint command, hand command and hand state."""

from __future__ import annotations

from typing import Annotated, Literal

from pydantic import Field, field_validator

from schemas.base import Finite, JointVec, Message

_ABS_LIMIT = 100.0  # [rad or m] anything beyond this is not a joint value but garbage


def _bounded(v: tuple[float, ...]) -> tuple[float, ...]:
    if any(abs(x) > _ABS_LIMIT for x in v):
        raise ValueError(f"joint value beyond +-{_ABS_LIMIT}: {v}")
    return v


class JointState(Message):
    """Measured joint positions and velocities at sample time ``stamp`` (control step ``step``)."""

    step: Annotated[int, Field(ge=0)]
    q: JointVec  # [m, rad] track then j1..j6
    qd: JointVec  # [m/s, rad/s]
    # the bridge's: running, stopping, stopped (its watchdog), fault (a link fault), held
    # (the robot does not follow the PC's references: a C4G axis in standby or monitor,
    # the drives off; the bridge's reference tracks the measured pose meanwhile)
    mode: Literal["running", "stopping", "stopped", "fault", "held"] = "running"

    _check_q = field_validator("q", "qd")(_bounded)


class JointCommand(Message):
    """Position and velocity reference for control step ``step`` (sent every 2 ms)."""

    step: Annotated[int, Field(ge=0)]
    q_ref: JointVec  # [m, rad]
    qd_ref: JointVec  # [m/s, rad/s]

    _check_q = field_validator("q_ref", "qd_ref")(_bounded)


class HandCommand(Message):
    """Close or open the fingers."""

    close: bool
    reason: Annotated[str, Field(max_length=200)] = ""


class HandState(Message):
    """Finger angles and how closed the hand is (0 open, 1 closed)."""

    finger_angles: Annotated[tuple[Finite, ...], Field(min_length=4, max_length=4)]  # [rad]
    closed_fraction: Annotated[float, Field(ge=0.0, le=1.0)]
    commanded_close: bool
