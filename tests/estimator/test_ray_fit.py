"""Tests of the ray-perpendicular, drag-aware fit."""

from __future__ import annotations

import numpy as np

from estimator_service.config import EstimatorConfig
from estimator_service.core import TrajectoryEstimator
from estimator_service.ray_fit import (
    drag_positions,
    hermite,
    linear_ray_fit,
    ray_residuals,
    rk4_grid,
    vacuum_positions,
)
from estimator_service.rays import RayBuffer
from services.ballistics import propagate
from services.world import Ball, WorldConfig
from tests.estimator.synth import G, observe, parabola

P0, V0 = np.array([7.0, 0.2, 1.8]), np.array([-8.0, -0.3, 3.5])
K = 0.0213


def _drag_traj(t: float) -> np.ndarray:
    return propagate(P0, V0, K, G, t)[0]


def test_linear_fit_recovers_parabola_from_noise_free_rays() -> None:
    """With the true depths the weighted linear fit gives p0, v0 to 1e-9."""
    obs = observe(parabola(P0, V0), np.arange(40) / 112.0)
    buf = RayBuffer()
    for o in obs:
        buf.append(o)
    x_true = np.concatenate((P0, V0))
    _, rho = ray_residuals(buf, vacuum_positions(x_true, G, buf.t))
    sol = linear_ray_fit(buf, 0.0, G, rho, np.ones(buf.n, dtype=bool), 1e12)
    assert sol.ok
    np.testing.assert_allclose(sol.x, x_true, atol=1e-9)


def test_best_drag_off_recovers_parabola() -> None:
    """The "best" estimator without drag converges to the exact parabola (1e-9)."""
    est = TrajectoryEstimator(EstimatorConfig(method="best", drag="off", gn_iterations_cold=10),
                              world=WorldConfig())
    for o in observe(parabola(P0, V0), np.arange(40) / 112.0):
        res = est.add(o)
    assert res.valid
    p, v = res.predict(0.0)
    np.testing.assert_allclose(p, P0, atol=1e-9)
    np.testing.assert_allclose(v, V0, atol=1e-9)


def test_rk4_grid_and_hermite_match_the_reference_integrator() -> None:
    """Fixed-step RK4 + Hermite positions agree with DOP853 to a few um at h = 0.1 s."""
    taus = np.linspace(-0.6, 0.0, 37)
    dt, P, V = rk4_grid(P0[None], V0[None], np.array([[K]]), G, -0.6, 0.1)
    Pq, _ = hermite(dt, P, V, taus)
    ref = np.array([propagate(P0, V0, K, G, t)[0] for t in taus])
    assert np.max(np.abs(Pq[0] - ref)) < 1e-5


def test_drag_jacobian_matches_finite_differences() -> None:
    """dp/dp0 is the identity and dp/dv0 matches a central difference of the reference."""
    x = np.concatenate((P0, V0))
    tau = np.array([-0.5, -0.2, 0.0])
    _, J = drag_positions(x, K, G, tau, 0.05, with_k=True)
    np.testing.assert_allclose(J[:, :, :3], np.broadcast_to(np.eye(3), (3, 3, 3)), atol=1e-12)
    h = 1e-4
    for j in range(3):
        dv = np.eye(3)[j] * h
        num = (propagate(P0, V0 + dv, K, G, -0.5)[0] - propagate(P0, V0 - dv, K, G, -0.5)[0]) / (
            2 * h
        )
        np.testing.assert_allclose(J[0, :, 3 + j], num, atol=1e-5)


def test_drag_aware_fit_recovers_a_drag_trajectory() -> None:
    """Noise-free rays of a drag trajectory: the drag-aware fit recovers the state (1e-5)."""
    est = TrajectoryEstimator(
        EstimatorConfig(method="best", rk4_step_s=0.02, gn_iterations_cold=10), world=WorldConfig())
    times = np.arange(60) / 112.0
    for o in observe(_drag_traj, times):
        res = est.add(o)
    assert res.valid and res.drag_k == K
    p, v = res.predict(0.0)
    np.testing.assert_allclose(p, P0, atol=1e-5)
    np.testing.assert_allclose(v, V0, atol=1e-5)
    assert res.residual_rms < 1e-7


def test_drag_free_fit_of_drag_data_is_biased_and_drag_aware_is_not() -> None:
    """On drag data the drag-free fit misses the catch point by cm, the drag-aware by < 1 mm."""
    times = np.arange(60) / 112.0
    obs = observe(_drag_traj, times)
    errs = {}
    for drag in ("off", "known"):
        est = TrajectoryEstimator(EstimatorConfig(method="best", drag=drag), world=WorldConfig())
        for o in obs:
            res = est.add(o)
        t_true = res.catch_time
        p_true, _ = propagate(P0, V0, K, G, t_true)
        errs[drag] = abs(p_true[0] - 1.0) + np.linalg.norm(res.catch_point - p_true)
    assert errs["known"] < 1e-3 < 0.02 < errs["off"]


def test_estimated_drag_constant_converges_near_truth() -> None:
    """With drag="estimate" (prior mean 0.03) noise-free rays pull k most of the way to 0.0213.

    k is weakly observable from 0.7 s of monocular rays, so the prior keeps part of its pull.
    """
    est = TrajectoryEstimator(
        EstimatorConfig(method="best", drag="estimate", gn_iterations_cold=10),
        world=WorldConfig(ball=Ball(drag_k=0.03)))
    for o in observe(_drag_traj, np.arange(80) / 112.0):
        res = est.add(o)
    assert res.valid
    assert abs(res.drag_k - K) < 0.5 * abs(0.03 - K)


def test_outliers_are_gated() -> None:
    """A few 30 px outliers among 0.3 px noise barely move the catch point."""
    times = np.arange(70) / 112.0
    obs = observe(_drag_traj, times, sigma=0.3 / 500.0, seed=1)
    bad = list(obs)
    for i in (20, 35, 50, 60):
        o = bad[i]
        bad[i] = type(o)(t=o.t, c=o.c, R=o.R, s=(o.s[0] + 30 / 500.0, o.s[1]))
    res = {}
    for name, seq in (("clean", obs), ("bad", bad)):
        est = TrajectoryEstimator(EstimatorConfig(method="best"), world=WorldConfig())
        for o in seq:
            r = est.add(o)
        res[name] = r
    assert np.linalg.norm(res["clean"].catch_point - res["bad"].catch_point) < 0.01
    assert res["bad"].residual_rms < 2 * 0.3 / 500.0
