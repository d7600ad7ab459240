"""The bridge's clamping, refusal and watchdog stop."""

from __future__ import annotations

import numpy as np
import pytest

from robot_bridge.config import BridgeConfig
from robot_bridge.limits import JointLimits, LimitCore

N = 7
LIM = JointLimits(q_min=np.full(N, -1.0), q_max=np.full(N, 1.0), qd_max=np.full(N, 2.0),
                  qdd_max=np.full(N, 10.0))
DT = 0.002


def _core() -> LimitCore:
    core = LimitCore(BridgeConfig(), LIM)
    core.reset(np.zeros(N))
    return core


def test_feasible_command_passes_unchanged():
    """A command inside every limit reaches the robot exactly."""
    core = _core()
    qd = np.full(N, 0.01)
    core.command(qd * DT, qd)
    q, qd_out, mode = core.cycle()
    assert mode == "running"
    np.testing.assert_allclose(q, qd * DT)
    np.testing.assert_allclose(qd_out, qd)
    assert core.counters.clamped == 0


def test_velocity_and_acceleration_are_clamped_and_counted():
    """Too fast a command is limited to the acceleration bound and counted as clamped."""
    core = _core()
    v = np.full(N, 1.9)  # within qd_max but needs 950 rad/s^2 from rest
    core.command(v * DT, v)
    q, qd, _ = core.cycle()
    assert np.all(np.abs(qd) <= LIM.qdd_max * DT + 1e-12)
    assert np.all(np.abs(q) <= 0.5 * LIM.qdd_max * DT * DT * 1.0001 + np.abs(qd) * DT * 1.05)
    assert core.counters.clamped == 1


def test_jump_is_refused():
    """A command that jumps further than refuse_jump in one cycle never reaches the robot."""
    core = _core()
    core.command(np.full(N, 0.5), np.zeros(N))
    q, _qd, mode = core.cycle()
    assert core.counters.refused == 1
    np.testing.assert_allclose(q, 0.0)
    assert mode == "stopped"


@pytest.mark.parametrize("bad", [np.nan, np.inf])
def test_non_finite_is_refused(bad):
    """NaN or inf in a command is refused."""
    core = _core()
    q = np.zeros(N)
    q[3] = bad
    core.command(q, np.zeros(N))
    core.cycle()
    assert core.counters.refused == 1


def test_positions_stay_inside_limits_with_room_to_stop():
    """Driving at a limit at full speed, the bridge slows in time and never crosses it."""
    core = _core()
    q_cmd = np.zeros(N)
    v = np.zeros(N)
    worst = -np.inf
    for _ in range(2000):
        v = np.minimum(v + 0.01, 2.0)
        q_cmd = core.q_ref + v * DT
        core.command(q_cmd, v)
        q, _qd, _ = core.cycle()
        worst = max(worst, float(np.max(q)))
    assert worst <= 1.0 - BridgeConfig().limit_margin + 1e-12


def test_watchdog_stops_within_acceleration_limits():
    """No command for 3 cycles: every joint decelerates to rest at its acceleration limit."""
    core = _core()
    v = np.zeros(N)
    for _ in range(200):  # ramp up to 1 rad/s
        v = np.minimum(v + LIM.qdd_max * DT, 1.0)
        core.command(core.q_ref + v * DT, v)
        core.cycle()
    assert core.mode == "running"
    prev = core.qd_ref.copy()
    modes = []
    for _ in range(100):
        _, qd, mode = core.cycle()
        assert np.all(np.abs(qd - prev) <= LIM.qdd_max * DT + 1e-12)
        prev = qd
        modes.append(mode)
    assert modes[:2] == ["running", "running"]  # two missed cycles are tolerated
    assert "stopping" in modes and modes[-1] == "stopped"
    assert np.all(core.qd_ref == 0.0)
    assert core.counters.watchdog_stops == 1
    # stop time = v / a = 0.1 s = 50 cycles (+2 tolerated)
    assert modes.index("stopped") <= 2 + 51


def test_resumes_after_stop_with_fresh_commands():
    """After a watchdog stop, fresh commands move the robot again from where it stands."""
    core = _core()
    for _ in range(5):
        core.cycle()
    assert core.mode == "stopped"
    v = np.full(N, 0.01)
    core.command(core.q_ref + v * DT, v)
    _, _, mode = core.cycle()
    assert mode == "running"


@pytest.mark.parametrize("start", [1.0, 0.995, 1.02])
def test_start_at_or_beyond_a_limit_is_brought_back_within_the_limits(start):
    """A joint starting at, near or beyond a limit is brought back within the limits.

    At the limit, inside the margin or beyond the limit (a robot that stands there), it is
    held and brought back inside the soft range at its velocity and acceleration limits:
    never clipped in one step (issue 13: J3 0 -> -0.573 deg).
    """
    core = LimitCore(BridgeConfig(), LIM)
    q0 = np.zeros(N)
    q0[3] = start
    core.reset(q0)
    q_prev, v_prev = q0.copy(), np.zeros(N)
    for _ in range(400):
        core.command(q0.copy(), np.zeros(N))  # the controller asks to stay where it is
        q, _qd, _ = core.cycle()
        assert np.all(np.abs(q - q_prev) <= LIM.qd_max * DT + 1e-12)
        assert np.all(np.abs((q - q_prev) / DT - v_prev) <= LIM.qdd_max * DT + 1e-9)
        v_prev, q_prev = (q - q_prev) / DT, q
    assert q_prev[3] <= 1.0 - BridgeConfig().limit_margin + 1e-9


def test_halt_beyond_a_limit_does_not_step():
    """A halt (link fault) of a joint standing beyond a limit holds it there."""
    core = LimitCore(BridgeConfig(), LIM)
    q0 = np.zeros(N)
    q0[2] = -1.01
    core.reset(q0)
    core.halt()
    q, _, mode = core.cycle()
    np.testing.assert_allclose(q, q0)
    assert mode == "stopped"
