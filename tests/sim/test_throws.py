"""Tests of the throw model, the shooting solver and the throw generator."""

from __future__ import annotations

import numpy as np
import pytest
from pydantic import ValidationError

from services.ballistics import ballistic_accel, goal_plane_crossing, propagate
from services.world import WorldConfig
from sim_service.throws import (
    ThrowDistribution,
    ThrowError,
    ThrowGenerator,
    ThrowSpec,
    solve_release_velocity,
    vacuum_release_velocity,
)

WORLD = WorldConfig()
G = WORLD.g
DRAG_K = WORLD.ball.drag_k


def _crossing(spec: ThrowSpec) -> tuple[float, np.ndarray]:
    out = goal_plane_crossing(
        np.array(spec.release_pos), np.array(spec.release_vel), spec.drag_k, G, 1.0
    )
    assert out is not None
    return out


def test_accel_is_gravity_minus_quadratic_drag() -> None:
    """A = g - k |v| v, also for a batch of velocities."""
    v = np.array([[3.0, 4.0, 0.0], [0.0, 0.0, 0.0]])
    a = ballistic_accel(v, 0.1, G)
    np.testing.assert_allclose(a[0], G - 0.1 * 5.0 * v[0])
    np.testing.assert_allclose(a[1], G)


def test_propagate_vacuum_is_parabola_and_reversible() -> None:
    """Without drag propagate gives Eq. (9); with drag, forward then backward returns home."""
    p0, v0 = np.array([7.0, 0.1, 1.8]), np.array([-8.0, 0.2, 3.0])
    p, v = propagate(p0, v0, 0.0, G, 0.7)
    np.testing.assert_allclose(p, p0 + v0 * 0.7 + 0.5 * G * 0.49, atol=1e-10)
    np.testing.assert_allclose(v, v0 + G * 0.7, atol=1e-10)
    p1, v1 = propagate(p0, v0, DRAG_K, G, 0.8)
    p2, v2 = propagate(p1, v1, DRAG_K, G, -0.8)
    np.testing.assert_allclose(p2, p0, atol=1e-9)
    np.testing.assert_allclose(v2, v0, atol=1e-9)


def test_shooting_hits_arrival_point_at_flight_time() -> None:
    """The solved release velocity reaches the arrival point at the flight time within 1e-6 m."""
    p_r, p_a = np.array([7.2, 0.3, 1.9]), np.array([1.0, -0.4, 1.0])
    v0 = solve_release_velocity(p_r, p_a, 0.75, DRAG_K, G)
    p, _ = propagate(p_r, v0, DRAG_K, G, 0.75)
    assert np.linalg.norm(p - p_a) < 1e-6
    with pytest.raises(ThrowError):
        solve_release_velocity(p_r, p_a, 0.0, DRAG_K, G)


def test_standard_campaign_flight_times_and_arrival_window() -> None:
    """200 seeded throws cross the goal plane after 0.7-0.9 s inside the arrival window."""
    gen = ThrowGenerator(world=WorldConfig())
    for seed in range(200):
        spec = gen.sample(seed)
        t, p = _crossing(spec)
        assert 0.7 - 1e-6 <= t <= 0.9 + 1e-6
        assert abs(t - spec.flight_time) < 1e-6
        assert np.linalg.norm(p - np.array(spec.arrival_point)) < 1e-6
        assert -0.5 <= p[1] <= 0.5 and 0.9 <= p[2] <= 1.7
        x, y, z = spec.release_pos
        assert 6.9 <= x <= 7.4 and abs(y) <= 0.3 and 1.6 <= z <= 2.0


def test_sample_is_deterministic_per_seed() -> None:
    """The same seed gives the same throw; different seeds differ."""
    gen = ThrowGenerator(world=WorldConfig())
    assert gen.sample(42) == ThrowGenerator(world=WorldConfig()).sample(42)
    assert gen.sample(42) != gen.sample(43)


def test_drag_shortfall_matches_design_section_5() -> None:
    """The standard throw's drag-free launch lands ~0.37 m short once drag acts.

    docs/design.md section 5.
    """
    spec = ThrowGenerator(world=WorldConfig()).mean_throw()
    p_r, p_a = np.array(spec.release_pos), np.array(spec.arrival_point)
    v_vac = vacuum_release_velocity(p_r, p_a, 0.8, G)
    assert 8.0 < np.linalg.norm(v_vac) < 8.7
    p_drag, _ = propagate(p_r, v_vac, DRAG_K, G, 0.8)
    shortfall = p_drag[0] - p_a[0]  # [m] along the throw (-x), so positive = short
    assert 0.33 < shortfall < 0.43


def test_explicit_throw_uses_distance_to_goal_plane() -> None:
    """explicit() releases ``distance`` in front of the goal plane and meets its arrival point."""
    spec = ThrowGenerator(world=WorldConfig()).explicit(6.0, 0.8, 0.2, 1.4, release_height=1.7,
                                                        seed=None)
    assert spec.release_pos == (7.0, 0.0, 1.7)
    t, p = _crossing(spec)
    assert abs(t - 0.8) < 1e-6
    np.testing.assert_allclose(p, [1.0, 0.2, 1.4], atol=1e-6)


def test_distribution_rejects_bad_ranges() -> None:
    """A min above its max, or an unknown field, fails validation naming the field."""
    with pytest.raises(ValidationError, match="flight_time_min"):
        ThrowDistribution(flight_time_min=1.0, flight_time_max=0.8)
    with pytest.raises(ValidationError):
        ThrowDistribution(bogus=1.0)  # type: ignore[call-arg]
