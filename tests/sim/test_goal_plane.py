"""One goal plane, a point and a normal, everywhere: the judge, the throws and the estimator.

The standard plane (x = 1 m, normal +x) gives the numbers of the x = const formulas bit for
bit; a tilted plane (normal (1, 0, 0.2)) is crossed where the throw was aimed, and the
judge's crossing (interpolated between ground-truth samples) is the estimator's (the flight
model's crossing, ``estimator_service.core.drag_crossing``).
"""

from __future__ import annotations

import numpy as np
import pytest

from estimator_service.core import drag_crossing, vacuum_crossing
from services.ballistics import goal_plane_crossing, positions_at, segment_crossing
from services.world import GoalPlane, WorldConfig, load_world
from sim_service.judge import Judge
from sim_service.throws import ThrowError, ThrowGenerator

TILTED = ["goal.point=[1.0, 0.0, 1.3]", "goal.normal=[1.0, 0.0, 0.2]"]
SEEDS = (0, 7, 1000, 1013)
DT = 0.002  # [s] the judge's sample period (the control period)


def _tilted() -> WorldConfig:
    return load_world(None, TILTED)


def test_the_standard_plane_gives_the_x_formulas_bit_for_bit() -> None:
    """The point-and-normal crossing of x = 1 equals the x = const interpolation exactly."""
    plane = GoalPlane()
    rng = np.random.default_rng(3)
    for _ in range(2000):
        b0 = np.array([1.0 + rng.uniform(0.0, 0.03), rng.uniform(-1, 1), rng.uniform(0, 2)])
        b = b0 + rng.uniform(-0.03, 0.0, 3)
        t0 = rng.uniform(0.0, 2.0)
        t1 = t0 + DT
        got = segment_crossing(t0, b0, t1, b, plane.origin, plane.unit_normal)
        if not b0[0] > plane.x >= b[0]:
            assert got is None
            continue
        s = (b0[0] - plane.x) / (b0[0] - b[0])
        assert got is not None
        assert got[0] == t0 + s * (t1 - t0) and np.array_equal(got[1], b0 + s * (b - b0))
        assert plane.distance(b) == b[0] - plane.x
    assert plane.point_at(0.37, 1.21) == (1.0, 0.37, 1.21)


def test_a_tilted_throw_crosses_the_plane_where_it_was_aimed() -> None:
    """Arrival points lie on the tilted plane, reached at the flight time (drag included)."""
    world = _tilted()
    gen = ThrowGenerator(world=world)
    for seed in SEEDS:
        spec = gen.sample(seed)
        assert abs(world.goal.distance(spec.arrival_point)) < 1e-12
        x, _, z = spec.arrival_point
        assert x == pytest.approx(1.0 - 0.2 * (z - 1.3), abs=1e-12)  # x follows z on the tilt
        hit = world.goal.flight_crossing(np.array(spec.release_pos), np.array(spec.release_vel),
                                         spec.drag_k, world.g)
        assert hit is not None
        assert hit[0] == pytest.approx(spec.flight_time, abs=1e-7)
        np.testing.assert_allclose(hit[1], spec.arrival_point, atol=1e-6)


def _judged_crossing(world: WorldConfig, seed: int) -> tuple[float, np.ndarray]:
    """The judge's arrival (the plane's crossing: the palm is far away) of the throw ``seed``."""
    spec = ThrowGenerator(world=world).sample(seed)
    judge = Judge(ball_radius=world.ball.radius_m, goal=world.goal)
    judge.reset(0.0)
    ts = np.arange(0.0, 3.0, DT)
    ps = positions_at(np.array(spec.release_pos), np.array(spec.release_vel), spec.drag_k,
                      world.g, ts)
    far = np.array([0.0, 0.0, 100.0])  # the palm never comes near the ball
    for t, p in zip(ts, ps, strict=True):
        out = judge.update(float(t), p, np.eye(3), far, False)
        if out is not None:
            assert out.outcome == "missed"
            return out.arrival_time, np.array(out.arrival_pos)
    raise AssertionError("the judge never decided")


@pytest.mark.parametrize("seed", SEEDS)
def test_the_judges_crossing_of_a_tilted_plane_is_the_estimators(seed: int) -> None:
    """Normal (1, 0, 0.2): the judge's crossing equals the estimator's, from the release."""
    world = _tilted()
    spec = ThrowGenerator(world=world).sample(seed)
    x = np.concatenate((spec.release_pos, spec.release_vel))
    est = drag_crossing(x, spec.drag_k, world.g, world.goal.origin, world.goal.unit_normal,
                        horizon=3.0, h=0.05)
    assert est.ok
    t_judge, p_judge = _judged_crossing(world, seed)
    assert abs(world.goal.distance(p_judge)) < 1e-9  # on the tilted plane, not on x = 1
    np.testing.assert_allclose(p_judge, est.point, atol=2e-5)
    assert t_judge == pytest.approx(est.tau, abs=2e-6)
    np.testing.assert_allclose(est.point, spec.arrival_point, atol=1e-6)
    # and the reference propagator's (the dashboard's) crossing is the same point
    ref = world.goal.flight_crossing(x[:3], x[3:], spec.drag_k, world.g)
    assert ref is not None
    np.testing.assert_allclose(ref[1], est.point, atol=1e-6)


def test_the_x_only_crossing_is_the_standard_planes() -> None:
    """``goal_plane_crossing(plane_x)`` (the dashboard's call) is the plane's own crossing."""
    world = WorldConfig()
    spec = ThrowGenerator(world=world).sample(5)
    p0, v0 = np.array(spec.release_pos), np.array(spec.release_vel)
    a = goal_plane_crossing(p0, v0, spec.drag_k, world.g, world.goal.x)
    b = world.goal.flight_crossing(p0, v0, spec.drag_k, world.g)
    assert a is not None and b is not None
    assert a[0] == b[0] and np.array_equal(a[1], b[1])


def test_the_vacuum_crossing_of_a_tilted_plane_lies_on_it() -> None:
    """The estimator's closed-form crossing, for the tilted normal too."""
    world = _tilted()
    x = np.array([7.0, 0.1, 1.8, -8.0, 0.0, 3.0])
    cr = vacuum_crossing(x, world.g, world.goal.origin, world.goal.unit_normal)
    assert cr.ok and abs(world.goal.distance(cr.point)) < 1e-12


def test_a_plane_parallel_to_x_is_refused_by_the_throws() -> None:
    """A plane without an x component has no arrival point for a (y, z): refused, named."""
    world = load_world(None, ["goal.normal=[0.0, 0.0, 1.0]"])
    with pytest.raises(ThrowError, match="no x component"):
        ThrowGenerator(world=world)
