"""The controller's phases and their transitions (a pure function of events).

IDLE -> INTERCEPT (throw reported) -> CATCH (stable estimate) -> HOLD (after the catch
time) -> RETURN (after the hold) -> IDLE (home reached). A release taken back (the vision
service's pitcher tracker HELD again, or the estimator's ``release_withdrawn``) returns
INTERCEPT, and CATCH before the hand closes, to IDLE: waiting for the throw, the arm
decelerating where it is. An estimate just after CATCH's that is no longer free flight (the
estimator's newer fit no longer finds one ballistic arc in its samples: the one CATCH was
planned on was a fit of the ball still in the glove) returns CATCH, before the hand closes,
to INTERCEPT.
STOPPED is entered from any phase when the joint state goes stale, and from INTERCEPT
when the ball measurement goes stale or interception lasts too long; it decelerates to
rest within the acceleration limits, then (with a fresh joint state) hands over to RETURN.
"""

from __future__ import annotations

from dataclasses import dataclass
from enum import StrEnum


class Phase(StrEnum):
    """Phase of the catching sequence."""

    IDLE = "idle"
    INTERCEPT = "intercept"
    CATCH = "catch"
    HOLD = "hold"
    RETURN = "return"
    STOPPED = "stopped"


@dataclass(frozen=True)
class PhaseEvents:
    """What the core observed this step (booleans only; the core computes them)."""

    throw_reported: bool = False  # pitcher reported "thrown" and the core is armed
    throw_withdrawn: bool = False  # the reported release was taken back, hand still open
    # a valid estimate on free-flight samples passed the configured stability test
    estimate_stable: bool = False
    # one of the valid estimates just after entering CATCH was not on free flight (while
    # the hand is still open: controller_service.core.CATCH_CONFIRM_ESTIMATES)
    estimate_retracted: bool = False
    catch_time_passed: bool = False  # t >= planned catch time + hold_after_catch
    hold_done: bool = False  # HOLD lasted hold_duration and the arm is at rest
    return_done: bool = False  # RETURN reached home and the arm is at rest
    joint_stale: bool = False  # no joint state, or older than joint_state_timeout
    measurement_stale: bool = False  # no ball measurement for measurement_timeout
    intercept_timeout: bool = False  # INTERCEPT lasted longer than intercept_timeout
    at_rest: bool = False  # the velocity reference is zero


def next_phase(phase: Phase, ev: PhaseEvents) -> Phase:
    """The phase after this step, given the current phase and the step's events."""
    if ev.joint_stale and phase is not Phase.STOPPED:
        return Phase.STOPPED
    if phase is Phase.IDLE:
        return Phase.INTERCEPT if ev.throw_reported else phase
    if phase in (Phase.INTERCEPT, Phase.CATCH) and ev.throw_withdrawn:
        return Phase.IDLE
    if phase is Phase.INTERCEPT:
        if ev.estimate_stable:
            return Phase.CATCH
        if ev.measurement_stale or ev.intercept_timeout:
            return Phase.STOPPED
        return phase
    if phase is Phase.CATCH:
        if ev.estimate_retracted:
            return Phase.INTERCEPT
        return Phase.HOLD if ev.catch_time_passed else phase
    if phase is Phase.HOLD:
        return Phase.RETURN if ev.hold_done else phase
    if phase is Phase.RETURN:
        return Phase.IDLE if ev.return_done else phase
    # STOPPED: stay until at rest with a fresh joint state, then go home.
    return Phase.RETURN if ev.at_rest and not ev.joint_stale else phase
