"""The reference propagator of services.ballistics against closed forms and itself."""

from __future__ import annotations

import numpy as np

from services.ballistics import ballistic_state, positions_at, propagate, rk4_nodes, rk4_single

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


def test_rk4_single_is_the_batch_rk4_of_one_trajectory() -> None:
    """The float RK4 takes the batch's steps with its formulas: the same state, with spin too."""
    x = np.array([0.3, -0.2, 1.1, 9.0, 1.5, 2.5])
    w = np.array([0.4, -0.3, 1.2])
    for k, spin, tau in ((0.0213, None, 0.37), (0.2, w, -0.55), (0.1, w, 0.004)):
        W = None if spin is None else spin[None, :]
        _, P, V = rk4_nodes(x[None, :3], x[None, 3:], np.array([[k]]), G, tau, 0.1, W)
        got = np.array(rk4_single(x, k, G, tau, 0.1, spin))
        want = np.concatenate((P[-1, 0], V[-1, 0]))
        if spin is None:
            assert np.array_equal(got, want)  # the same operations in the same order
        np.testing.assert_allclose(got, want, rtol=0.0, atol=1e-12)
    assert rk4_single(x, 0.1, G, 0.0, 0.1, w) == list(x)  # tau = 0: the start exactly


def test_a_flight_the_reference_cannot_integrate_is_a_clear_error() -> None:
    """Strong drag integrated backwards blows up: a ValueError that says so, no shape error."""
    import pytest

    with pytest.raises(ValueError, match=r"reference flight .* failed before t=-0\.900 s"):
        positions_at(np.zeros(3), np.array([-20.0, 0.0, 5.0]), 5.0, G, [-0.9, 0.5])
