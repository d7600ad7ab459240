"""Tests of the phase transitions."""

from __future__ import annotations

import pytest

from controller_service.phases import Phase, PhaseEvents, next_phase

P = Phase


@pytest.mark.parametrize(
    ("phase", "events", "expected"),
    [
        (P.IDLE, PhaseEvents(), P.IDLE),
        (P.IDLE, PhaseEvents(throw_reported=True), P.INTERCEPT),
        (P.INTERCEPT, PhaseEvents(), P.INTERCEPT),
        (P.INTERCEPT, PhaseEvents(estimate_stable=True), P.CATCH),
        (P.INTERCEPT, PhaseEvents(measurement_stale=True), P.STOPPED),
        (P.INTERCEPT, PhaseEvents(intercept_timeout=True), P.STOPPED),
        (P.CATCH, PhaseEvents(measurement_stale=True), P.CATCH),
        (P.CATCH, PhaseEvents(catch_time_passed=True), P.HOLD),
        (P.HOLD, PhaseEvents(), P.HOLD),
        (P.HOLD, PhaseEvents(hold_done=True), P.RETURN),
        (P.RETURN, PhaseEvents(return_done=True), P.IDLE),
        (P.RETURN, PhaseEvents(throw_reported=True), P.RETURN),
        (P.STOPPED, PhaseEvents(), P.STOPPED),
        (P.STOPPED, PhaseEvents(at_rest=True), P.RETURN),
        (P.STOPPED, PhaseEvents(at_rest=True, joint_stale=True), P.STOPPED),
        (P.CATCH, PhaseEvents(joint_stale=True, catch_time_passed=True), P.STOPPED),
        (P.IDLE, PhaseEvents(joint_stale=True, throw_reported=True), P.STOPPED),
        (P.INTERCEPT, PhaseEvents(throw_withdrawn=True), P.IDLE),
        (P.INTERCEPT, PhaseEvents(throw_withdrawn=True, estimate_stable=True), P.IDLE),
        (P.CATCH, PhaseEvents(throw_withdrawn=True), P.IDLE),
        (P.HOLD, PhaseEvents(throw_withdrawn=True), P.HOLD),
        (P.IDLE, PhaseEvents(throw_withdrawn=True), P.IDLE),
        (P.RETURN, PhaseEvents(throw_withdrawn=True), P.RETURN),
        (P.CATCH, PhaseEvents(estimate_retracted=True), P.INTERCEPT),
        (P.CATCH, PhaseEvents(estimate_retracted=True, catch_time_passed=True), P.INTERCEPT),
        (P.INTERCEPT, PhaseEvents(estimate_retracted=True), P.INTERCEPT),
        (P.HOLD, PhaseEvents(estimate_retracted=True), P.HOLD),
    ],
)
def test_transitions(phase: Phase, events: PhaseEvents, expected: Phase) -> None:
    """Each phase leaves only on its own event; a stale joint state always stops."""
    assert next_phase(phase, events) is expected
