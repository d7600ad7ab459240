"""The pitcher's glove path: swing into the release state, follow-through round the arm's arc."""

from __future__ import annotations

import itertools

import numpy as np
import pydantic
import pytest

from services.world import WorldConfig
from sim_service.config import SimConfig
from sim_service.core import GlovePath, SimCore
from sim_service.throws import ThrowGenerator

CFG = SimConfig()
GEN = ThrowGenerator(world=WorldConfig())


def path(seed: int, **kw: float) -> GlovePath:
    spec = GEN.sample(seed)
    args = dict(accel_time=CFG.release_accel_time, stop_time=CFG.glove_stop_time,
                arc_radius=CFG.glove_arc_radius)
    args.update(kw)
    return GlovePath(np.array([7.4, 0.2, 1.3]), 0.0, spec.windup_s,
                     np.array(spec.release_pos), np.array(spec.release_vel),
                     args["accel_time"], args["stop_time"], args["arc_radius"],
                     CFG.glove_turn_dir)


def fd_velocity(g: GlovePath, t: float, h: float = 1e-5) -> np.ndarray:
    return (g.state(t + h)[0] - g.state(t - h)[0]) / (2 * h)


@pytest.mark.parametrize("seed", [0, 1, 2, 3])
def test_release_state_and_continuous_velocity(seed: int) -> None:
    """At release the glove has the release state; velocity and acceleration do not jump."""
    g = path(seed)
    tr = g.release_time
    p, v = g.state(tr)
    np.testing.assert_allclose(p, g.release_pos, atol=1e-9)
    np.testing.assert_allclose(v, g.release_vel, atol=1e-9)
    eps = 1e-6
    np.testing.assert_allclose(g.state(tr - eps)[1], g.state(tr + eps)[1], atol=1e-3)
    np.testing.assert_allclose(g.acceleration(tr - eps), g.acceleration(tr + eps), atol=0.5)
    # the velocity returned is the derivative of the position returned, on both sides
    for t in (tr - 0.05, tr - 0.002, tr + 0.002, tr + 0.05):
        np.testing.assert_allclose(fd_velocity(g, t), g.state(t)[1], atol=1e-4)


@pytest.mark.parametrize("seed", range(10))
def test_accelerations_are_an_arms(seed: int) -> None:
    """|a| is of the order an arm gives: |v0|^2 / R, 100-160 m/s^2 for 8-10 m/s throws.

    Checked by finite differences of the velocity.
    """
    g = path(seed)
    v0 = float(np.linalg.norm(g.release_vel))
    ts = np.arange(g.swing_start + 1e-4, g.release_time + 0.4, 5e-4)
    acc = np.array([np.linalg.norm((g.state(t + 1e-5)[1] - g.state(t - 1e-5)[1]) / 2e-5)
                    for t in ts])
    assert acc.max() < 1.1 * v0**2 / CFG.glove_arc_radius + 20.0
    assert acc.max() < 200.0
    after = ts > g.release_time + 1e-3
    # just after release the hand still turns at |v|^2 / R: it is not an instant stop
    assert acc[after][0] == pytest.approx(v0**2 / CFG.glove_arc_radius, rel=0.1)


@pytest.mark.parametrize("seed", [0, 5])
def test_follow_through_comes_to_rest(seed: int) -> None:
    """The hand stops within about 0.5 s, having gone 2 |v0| tau along the arc."""
    g = path(seed)
    v0 = float(np.linalg.norm(g.release_vel))
    p1, v1 = g.state(g.release_time + 0.5)
    p2, v2 = g.state(g.release_time + 2.0)
    assert np.linalg.norm(v1) < 0.01 * v0
    assert np.linalg.norm(v2) < 1e-6
    assert np.linalg.norm(p2 - p1) < 2e-3
    arc = 2.0 * v0 * CFG.glove_stop_time  # [m] arc length
    chord = float(np.linalg.norm(p2 - g.release_pos))
    r = CFG.glove_arc_radius
    assert chord == pytest.approx(2 * r * np.sin(arc / (2 * r)), rel=1e-3)


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_hand_turns_away_from_the_balls_line(seed: int) -> None:
    """After release the hand leaves the ball's straight line downwards.

    1 cm below it after 20 ms, 5 cm after 40 ms (the straight-line glove stayed on it).
    """
    g = path(seed)
    u = g.release_vel / np.linalg.norm(g.release_vel)
    for s, below in ((0.02, 0.01), (0.04, 0.05)):
        p, _ = g.state(g.release_time + s)
        rel = p - g.release_pos
        off_line = rel - (rel @ u) * u  # perpendicular to the release velocity
        assert off_line[2] < -below
        assert np.linalg.norm(off_line) == pytest.approx(-off_line[2], rel=0.2)


def test_turn_direction_is_configurable_and_validated() -> None:
    """A sidearm follow-through turns along +y; a zero direction is rejected."""
    spec = GEN.sample(0)
    g = GlovePath(np.array([7.4, 0.2, 1.3]), 0.0, spec.windup_s, np.array(spec.release_pos),
                  np.array(spec.release_vel), 0.2, 0.06, 0.65, (0.0, 1.0, 0.0))
    p, _ = g.state(g.release_time + 0.05)
    assert p[1] - spec.release_pos[1] > 0.05
    with pytest.raises(pydantic.ValidationError):
        SimConfig(glove_turn_dir=(0.0, 0.0, 0.0))
    with pytest.raises(pydantic.ValidationError):
        SimConfig(glove_arc_radius=0.0)


def test_core_glove_leaves_the_ball_after_release() -> None:
    """In the simulator the ball pulls away from a glove that had its velocity at release."""
    core = SimCore(render=False, world=WorldConfig())
    spec = GEN.sample(3)
    core.start_throw(spec)
    q, _ = core.joint_state()
    while core.time < spec.windup_s - 1e-9:
        core.step(q, np.zeros(7), False)
    p_prev = core.truth().glove_pos
    core.step(q, np.zeros(7), False)
    tr = core.truth()
    v_glove = (tr.glove_pos - p_prev) / CFG.control_period
    np.testing.assert_allclose(v_glove, spec.release_vel, atol=0.2)
    seps = []
    for _ in range(15):
        core.step(q, np.zeros(7), False)
        tr = core.truth()
        seps.append(float(np.linalg.norm(tr.ball_pos - tr.glove_pos)))
    assert all(b > a for a, b in itertools.pairwise(seps))
    assert seps[-1] > 0.05  # [m] after 32 ms
