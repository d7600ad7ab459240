"""The slew gate (services.robot.limits.slew): the last limit on any command."""

from __future__ import annotations

import numpy as np
import pytest

from services.robot.limits import JointLimits, slew

LIM = JointLimits(q_min=np.full(3, -5.0), q_max=np.full(3, 5.0), qd_max=np.array([1.0, 2.0, 3.0]),
                  qdd_max=np.array([10.0, 20.0, 5.0]))
DT = 0.002


def _drive(q0: np.ndarray, goal: np.ndarray, n: int) -> np.ndarray:
    q, v = q0.copy(), np.zeros(3)
    out = [q]
    for _ in range(n):
        q, v = slew(q, v, goal, np.zeros(3), DT, LIM)
        out.append(q)
    return np.array(out)


@pytest.mark.parametrize("step", [1e-6, 0.01, 0.3, -2.0])
def test_a_step_becomes_a_ramp_at_the_limits(step):
    """Per cycle |dq| <= qd_max dt and |dv| <= qdd_max dt; it settles on the goal."""
    q = _drive(np.zeros(3), np.full(3, step), 3000)
    v = np.diff(q, axis=0) / DT
    assert np.all(np.abs(v) <= LIM.qd_max + 1e-9)
    assert np.all(np.abs(np.diff(np.vstack([np.zeros(3), v]), axis=0)) <= LIM.qdd_max * DT + 1e-9)
    np.testing.assert_allclose(q[-1], step, atol=1e-12)
    overshoot = np.sign(step) * (q - step).max(axis=0) if step > 0 else -(q - step).min(axis=0)
    assert np.all(overshoot <= LIM.qdd_max * DT * DT)  # brakes in time: at most a dt^2 past


def test_a_feasible_trajectory_passes_unchanged():
    """A command that follows its own rate within the limits is returned as it is."""
    q, v = np.zeros(3), np.zeros(3)
    for k in range(1, 500):
        t = k * DT
        want = 0.05 * (1 - np.cos(2 * np.pi * t)) * np.ones(3)
        rate = 0.05 * 2 * np.pi * np.sin(2 * np.pi * t) * np.ones(3)
        q, v = slew(q, v, want, rate, DT, LIM)
        np.testing.assert_allclose(q, want, atol=1e-12)


def test_a_moving_command_that_reverses_stops_within_the_acceleration_limit():
    """From full speed, a goal behind: it decelerates at the limit, then comes back."""
    q, v = np.zeros(3), LIM.qd_max.copy()
    prev_v = v
    for _ in range(2000):
        q, v = slew(q, v, np.zeros(3), np.zeros(3), DT, LIM)
        assert np.all(np.abs(v - prev_v) <= LIM.qdd_max * DT + 1e-9)
        prev_v = v
    np.testing.assert_allclose(q, 0.0, atol=1e-9)
