"""Tests of the flight models: every propagator returns the starting state at tau = 0."""

from __future__ import annotations

import numpy as np
import pytest

from estimator_service.config import EstimatorConfig
from estimator_service.core import EstimateResult, TrajectoryEstimator, drag_crossing
from services.ballistics import (
    ballistic_state,
    drag_positions,
    drag_state_at,
    hermite,
    hermite_positions,
    model_positions,
    rk4_grid,
    vacuum_positions,
)
from services.world import WorldConfig
from tests.estimator.flights import integrate
from tests.estimator.synth import G, observe

P0, V0 = np.array([7.0, 0.2, 1.8]), np.array([-8.0, -0.3, 3.5])
X0 = np.concatenate((P0, V0))
W = np.array([0.1, -0.3, 0.2])  # [1/s]


@pytest.mark.parametrize("k", [0.0, 0.0213, 0.25])
@pytest.mark.parametrize("w", [None, W])
def test_every_propagator_returns_the_start_at_tau_zero(k: float, w: np.ndarray | None) -> None:
    """At tau = 0 exactly (p0, v0): drag_state_at, ballistic_state, grids, model_positions.

    The bug this guards: with k > 0, tau = 0 used to return the state one RK4 step (h) later.
    """
    np.testing.assert_array_equal(drag_state_at(X0, k, G, 0.0, 0.1, w), X0)
    for h in (0.01, 0.1):
        p, v = ballistic_state(P0, V0, k, G, 0.0, h, w=w)
        np.testing.assert_array_equal(p, P0)
        np.testing.assert_array_equal(v, V0)
    Wb = None if w is None else w[None, :]
    dt, P, V = rk4_grid(P0[None], V0[None], np.array([[k]]), G, 0.0, 0.1, Wb)
    Pq, Vq = hermite(dt, P, V, np.zeros(3))
    np.testing.assert_array_equal(Pq[0], np.broadcast_to(P0, (3, 3)))
    np.testing.assert_array_equal(Vq[0], np.broadcast_to(V0, (3, 3)))
    Pm, J = model_positions(X0, k, w, G, np.zeros(2), 0.1, True, w is not None)
    np.testing.assert_array_equal(Pm, np.broadcast_to(P0, (2, 3)))
    np.testing.assert_allclose(J[:, :, 3:], 0.0, atol=1e-9)  # nothing but p0 acts at tau = 0
    Pd, _ = drag_positions(X0, k, G, np.zeros(1), 0.1, False)
    np.testing.assert_array_equal(Pd[0], P0)
    np.testing.assert_array_equal(vacuum_positions(X0, G, np.zeros(1))[0], P0)


def test_an_estimate_predicts_its_own_state_at_t_ref() -> None:
    """EstimateResult.predict(t_ref) is (p0, v0) for a drag estimate (was 10 ms ahead)."""

    def traj(t: float) -> np.ndarray:
        return integrate(P0, V0, 0.0213, np.zeros(3), np.array([t + 1e-12]))[0][0]

    est = TrajectoryEstimator(EstimatorConfig(method="best"), world=WorldConfig())
    res: EstimateResult | None = None
    for o in observe(traj, np.arange(1, 40) / 112.0):
        res = est.add(o)
    assert res is not None and res.valid and res.drag_k > 0.0
    p, v = res.predict(res.t_ref)
    np.testing.assert_array_equal(p, res.p0)
    np.testing.assert_array_equal(v, res.v0)


def test_spin_propagation_matches_an_independent_integrator() -> None:
    """RK4 + Hermite with drag and spin agree with DOP853 to a few um (h = 0.05 s)."""
    taus = np.linspace(0.0, 0.6, 25)
    Pm, _ = model_positions(X0, 0.2, W, G, taus, 0.05, False, False)
    ref, _ = integrate(P0, V0, 0.2, W, taus[1:])
    np.testing.assert_allclose(Pm[1:], ref, atol=2e-5)
    p, v = ballistic_state(P0, V0, 0.2, G, 0.6, w=W)
    ref_p, ref_v = integrate(P0, V0, 0.2, W, np.array([0.6]))
    np.testing.assert_allclose(p, ref_p[0], atol=1e-8)
    np.testing.assert_allclose(v, ref_v[0], atol=1e-7)


def test_spin_crossing_jacobian_matches_finite_differences() -> None:
    """d(catch point)/dw of drag_crossing matches a central difference of crossings."""
    point, normal = np.array([1.0, 0.0, 0.0]), np.array([1.0, 0.0, 0.0])
    cr = drag_crossing(X0, 0.05, G, point, normal, 3.0, 0.02, w=W, with_w=True)
    assert cr.ok and cr.jac_p.shape == (3, 9)
    h = 1e-4
    for j in range(3):
        dw = np.eye(3)[j] * h
        pos = [
            ballistic_state(P0, V0, 0.05, G, cr.tau, 0.02, w=W + s * dw)[0] for s in (1.0, -1.0)
        ]
        np.testing.assert_allclose(cr.jac_p[:, 6 + j], (pos[0] - pos[1]) / (2 * h), atol=1e-4)


def test_hermite_positions_are_hermite() -> None:
    """The positions-only interpolation equals the full one (to rounding)."""
    dt, P, V = rk4_grid(np.stack((P0, P0)), np.stack((V0, V0 + 1.0)), np.array([[0.1], [0.2]]),
                        G, -0.7, 0.1)
    taus = np.linspace(-0.7, 0.0, 23)
    np.testing.assert_allclose(hermite_positions(dt, P, V, taus), hermite(dt, P, V, taus)[0],
                               atol=1e-12)
