"""The reference propagator of services.ballistics against closed forms and itself."""

from __future__ import annotations

import numpy as np

from services.ballistics import ballistic_state, positions_at, propagate

G = np.array([0.0, 0.0, -9.81])  # [m/s^2] written here, apart from the world's


def test_positions_without_drag_are_the_parabola_of_eq_9_both_ways() -> None:
    """With k = 0: p0 + v0 t + g t^2 / 2 at unsorted times of either sign."""
    p0, v0 = np.array([4.0, 0.1, 2.0]), np.array([-7.0, 0.3, 1.0])
    ts = np.array([0.2, -0.3, 0.0, 0.5, -0.1])
    want = p0 + np.outer(ts, v0) + 0.5 * np.outer(ts * ts, G)
    np.testing.assert_allclose(positions_at(p0, v0, 0.0, G, ts), want, atol=1e-9)


def test_drag_shortens_the_flight_and_agrees_with_propagate_and_rk4() -> None:
    """Quadratic drag covers less ground; the three propagators agree on one state."""
    p0, v0, k = np.zeros(3), np.array([-8.0, 0.0, 3.0]), 0.0213
    (p_drag,) = positions_at(p0, v0, k, G, [0.8])
    (p_free,) = positions_at(p0, v0, 0.0, G, [0.8])
    assert p_drag[0] > p_free[0]
    p_ref, _ = propagate(p0, v0, k, G, 0.8)
    p_rk4, _ = ballistic_state(p0, v0, k, G, 0.8, h=1e-3)
    np.testing.assert_allclose(p_drag, p_ref, atol=1e-9)
    np.testing.assert_allclose(p_rk4, p_ref, atol=1e-8)
    (p_back,) = positions_at(p_ref, propagate(p0, v0, k, G, 0.8)[1], k, G, [-0.8])
    np.testing.assert_allclose(p_back, p0, atol=1e-9)
