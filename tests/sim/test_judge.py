"""The judge on synthetic straight-line ball tracks towards a fixed palm."""

from __future__ import annotations

import numpy as np

from services.world import WorldConfig
from sim_service.judge import Judge

WORLD = WorldConfig()  # the standard world: the judge takes its ball and goal plane

R = np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])  # palm faces +x
C = np.array([0.9, 0.0, 1.3])


def _run(judge: Judge, offset_y: float, stop: bool, closed: bool) -> None:
    """Ball along -x at 8 m/s, lateral offset (world y); it stops at the palm if ``stop``."""
    for k in range(1000):
        t = 1.0 + k * 0.002
        x = 2.0 - 8.0 * (t - 1.0)
        if stop:
            x = max(x, 0.9 + WORLD.ball.radius_m)
        judge.update(t, np.array([x, offset_y, 1.3]), R, C, closed)
        if judge.outcome() is not None:
            return


def test_ball_held_in_closed_hand_is_caught() -> None:
    """A ball stopping in the palm of a closed hand is caught 0.5 s after arrival."""
    j = Judge(ball_radius=WORLD.ball.radius_m, goal=WORLD.goal)
    j.reset(1.0)
    _run(j, 0.01, stop=True, closed=True)
    oc = j.outcome()
    assert oc is not None and oc.outcome == "caught"
    assert abs(oc.arrival_time - (1.0 + (2.0 - 0.98) / 8.0)) < 1e-6
    assert abs(oc.decided_at - oc.arrival_time - 0.5) < 0.003
    assert abs(oc.miss_distance - np.hypot(0.06, 0.01)) < 1e-9


def test_ball_in_open_hand_is_only_intercepted() -> None:
    """Within the square but not held by a closed hand: intercepted, not caught."""
    j = Judge(ball_radius=WORLD.ball.radius_m, goal=WORLD.goal)
    j.reset(1.0)
    _run(j, -0.05, stop=True, closed=False)
    oc = j.outcome()
    assert oc is not None and oc.outcome == "intercepted" and oc.intercepted and not oc.caught
    assert abs(oc.arrival_offset[0] - 0.05) < 1e-9  # palm x = world -y


def test_ball_beside_the_palm_is_missed_with_the_distance() -> None:
    """Passing 0.2 m beside the palm: missed, miss distance 0.2 m (closest approach)."""
    j = Judge(ball_radius=WORLD.ball.radius_m, goal=WORLD.goal)
    j.reset(1.0)
    _run(j, 0.2, stop=False, closed=True)
    oc = j.outcome()
    assert oc is not None and oc.outcome == "missed"
    assert abs(oc.miss_distance - 0.2) < 1e-3


def test_no_decision_before_release() -> None:
    """Samples before the release time are ignored; no throw, no outcome."""
    j = Judge(ball_radius=WORLD.ball.radius_m, goal=WORLD.goal)
    assert j.update(0.1, np.zeros(3), R, C, False) is None
    j.reset(5.0)
    assert j.update(1.0, C, R, C, True) is None
