"""Tests of the estimator core: catch point, degenerate input, covariance, stability, App. B."""

from __future__ import annotations

import math

import numpy as np
import pytest
from pydantic import ValidationError

from estimator_service.config import EstimatorConfig
from estimator_service.core import (
    TrajectoryEstimator,
    drag_crossing,
    prior_estimate,
    vacuum_crossing,
)
from estimator_service.rays import Observation
from services.ballistics import goal_plane_crossing, propagate
from services.world import WorldConfig
from sim_service.throws import ThrowGenerator
from tests.estimator.synth import G, observe, parabola

PLANE, NORMAL = np.array([1.0, 0.0, 0.0]), np.array([1.0, 0.0, 0.0])
P0, V0 = np.array([7.0, 0.2, 1.8]), np.array([-8.0, -0.3, 3.5])


def test_vacuum_catch_point_hand_derived() -> None:
    """p0 = (5, 0, 2), v0 = (-8, 0, 0): crosses x = 1 at tau = 0.5, z = 2 - 9.81 / 8."""
    cr = vacuum_crossing(np.array([5.0, 0.0, 2.0, -8.0, 0.0, 0.0]), G, PLANE, NORMAL)
    assert cr.ok and cr.tau == pytest.approx(0.5, abs=1e-12)
    np.testing.assert_allclose(cr.point, [1.0, 0.0, 2.0 - 9.81 / 8.0], atol=1e-12)


def test_vacuum_catch_with_gravity_along_the_normal() -> None:
    """Plane z = 1 (normal +z), falling from z = 3 at rest: tau = sqrt(2 * 2 / 9.81)."""
    cr = vacuum_crossing(
        np.array([0, 0, 3.0, 0, 0, 0]), G, np.array([0, 0, 1.0]), np.array([0, 0, 1.0])
    )
    assert cr.ok and cr.tau == pytest.approx(math.sqrt(4.0 / 9.81), abs=1e-12)
    # thrown up at 5 m/s from z = 0 towards the plane z = 1 from below: it crosses going down
    cr2 = vacuum_crossing(
        np.array([0, 0, 0.0, 0, 0, 5.0]), G, np.array([0, 0, 1.0]), np.array([0, 0, 1.0])
    )
    assert cr2.ok and cr2.tau == pytest.approx((5 + math.sqrt(25 - 2 * 9.81)) / 9.81, abs=1e-12)


def test_receding_ball_never_reaches_the_plane() -> None:
    """A ball flying away from the goal plane has no catch point."""
    assert not vacuum_crossing(np.array([5.0, 0, 2, 8.0, 0, 0]), G, PLANE, NORMAL).ok
    assert not drag_crossing(np.array([5.0, 0, 2, 8.0, 0, 0]), 0.02, G, PLANE, NORMAL, 3.0, 0.1).ok


def test_drag_catch_point_matches_reference_integrator() -> None:
    """The drag crossing agrees with DOP853's event crossing (both forwards and backwards)."""
    ref = goal_plane_crossing(P0, V0, 0.0213, G, 1.0)
    assert ref is not None
    x = np.concatenate((P0, V0))
    cr = drag_crossing(x, 0.0213, G, PLANE, NORMAL, 3.0, 0.1)
    assert cr.ok and abs(cr.tau - ref[0]) < 1e-7
    np.testing.assert_allclose(cr.point, ref[1], atol=1e-5)
    p1, v1 = propagate(P0, V0, 0.0213, G, 1.0)  # past the plane: look backwards
    cr_b = drag_crossing(np.concatenate((p1, v1)), 0.0213, G, PLANE, NORMAL, 3.0, 0.1)
    assert cr_b.ok and abs(cr_b.tau + 1.0 - ref[0]) < 1e-7


def test_drag_crossing_beyond_the_first_span_is_found() -> None:
    """Strong drag puts the crossing past 1.3 x the parabola's time + 0.1 s (the first span)."""
    x = np.array([5.0, 0.0, 1.5, -14.0, 0.0, 3.0])
    k = 0.25
    vac = vacuum_crossing(x, G, PLANE, NORMAL)
    ref = goal_plane_crossing(x[:3], x[3:], k, G, 1.0)
    assert vac.ok and ref is not None and ref[0] > 1.3 * vac.tau + 0.1
    cr = drag_crossing(x, k, G, PLANE, NORMAL, 3.0, 0.1)
    assert cr.ok and abs(cr.tau - ref[0]) < 1e-3  # RK4 at 0.1 s, k |v| = 3.5 1/s
    np.testing.assert_allclose(cr.point, ref[1], atol=5e-3)
    fine = drag_crossing(x, k, G, PLANE, NORMAL, 3.0, 0.01)  # the RK4 step's error only
    assert abs(fine.tau - ref[0]) < 1e-7

def test_estimator_catch_point_and_time_noise_free() -> None:
    """The paper's fit of noise-free parabola rays gives the closed-form catch point."""
    est = TrajectoryEstimator(EstimatorConfig(method="paper"), world=WorldConfig())
    for o in observe(parabola(P0, V0), np.arange(60) / 112.0):
        res = est.add(o)
    assert res.valid and res.method == "paper"
    t_c = (P0[0] - 1.0) / -V0[0]
    assert res.catch_time == pytest.approx(t_c, abs=1e-9)
    np.testing.assert_allclose(res.catch_point, parabola(P0, V0)(t_c), atol=1e-9)
    p, _v = res.predict(0.3)
    np.testing.assert_allclose(p, parabola(P0, V0)(0.3), atol=1e-9)


def _static_obs(t: float, s: tuple[float, float] = (0.0, 0.0)) -> Observation:
    R = np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])
    return Observation(t=t, c=np.array([0.9, 0.0, 1.3]), R=R, s=s)


def test_degenerate_inputs_give_reasons_not_exceptions() -> None:
    """NaN, bad rotation, old samples, too few samples, no baseline, parallel rays: reasons."""
    est = TrajectoryEstimator(EstimatorConfig(method="paper"), world=WorldConfig())
    bad = Observation(t=0.0, c=np.array([np.nan, 0, 0]), R=np.eye(3), s=(0.0, 0.0))
    assert est.add(bad).reason == "non-finite input"
    assert est.add(Observation(t=0.0, c=np.zeros(3), R=2 * np.eye(3), s=(0, 0))).reason == (
        "invalid rotation"
    )
    assert est.add(_static_obs(0.0)).reason == "too few samples"
    assert est.add(_static_obs(0.0)).reason == "out-of-order sample"
    for i in range(1, 60):
        res = est.add(_static_obs(i / 112.0))
    assert not res.valid and res.reason == "no baseline"
    for method in ("paper", "best"):  # the very same ray over and over, camera moving along it
        est = TrajectoryEstimator(EstimatorConfig(method=method, min_baseline_m=0.0),
                                  world=WorldConfig())
        for i in range(60):
            o = _static_obs(i / 112.0)
            res = est.add(Observation(t=o.t, c=o.c + np.array([0.01 * i, 0, 0]), R=o.R, s=o.s))
        assert not res.valid
        assert res.reason in (
            "rays nearly parallel",
            "fit diverged (ball behind the camera)",
            "catch point too uncertain",
            "never reaches the plane",
        )


def test_receding_ball_estimate_reports_no_crossing() -> None:
    """A ball flying away from the robot gives valid=False, "never reaches the plane"."""
    est = TrajectoryEstimator(EstimatorConfig(method="paper"), world=WorldConfig())
    for o in observe(
        parabola(np.array([3.0, 0.0, 1.5]), np.array([6.0, 0.1, 2.0])), np.arange(60) / 112.0
    ):
        res = est.add(o)
    assert not res.valid and res.reason == "never reaches the plane"


def test_covariance_shrinks_with_more_samples() -> None:
    """The catch-point covariance of the noisy drag-aware fit decreases as samples arrive."""

    def traj(t: float) -> np.ndarray:
        return propagate(P0, V0, 0.0213, G, t)[0]

    est = TrajectoryEstimator(EstimatorConfig(method="best"), world=WorldConfig())
    stds = {}
    for o in observe(traj, np.arange(75) / 112.0, sigma=0.3 / 500.0, seed=2):
        res = est.add(o)
        if res.n_samples in (25, 45, 75):
            stds[res.n_samples] = math.sqrt(np.trace(res.catch_cov))
            assert np.all(np.linalg.eigvalsh(res.cov) > 0)
    assert stds[25] > stds[45] > stds[75]
    assert res.stable_cov and res.stable_paper


def test_stability_flag_follows_successive_catch_points() -> None:
    """stable_paper needs `stable_consecutive` successive changes below the tolerance."""
    est = TrajectoryEstimator(EstimatorConfig(method="paper", stable_consecutive=3),
                              world=WorldConfig())
    flags = [est.add(o).stable_paper for o in observe(parabola(P0, V0), np.arange(56) / 112.0)]
    assert flags[49:52] == [False, False, False] and all(flags[52:])
    est.reset()
    assert est.n_samples == 0


def test_prior_is_the_mean_throw() -> None:
    """The prior (App. B) equals the campaign's mean throw and crosses the plane at ~(1, 0, 1.3)."""
    mean = ThrowGenerator(world=WorldConfig()).mean_throw()
    cfg = EstimatorConfig()
    prior = WorldConfig().prior
    np.testing.assert_allclose(prior.release_pos, mean.release_pos, atol=1e-9)
    np.testing.assert_allclose(prior.release_vel, mean.release_vel, atol=1e-3)
    pr = prior_estimate(2.0, cfg, world=WorldConfig())
    assert pr.method == "prior" and not pr.valid
    assert pr.catch_time == pytest.approx(2.8, abs=1e-3)
    np.testing.assert_allclose(pr.catch_point, [1.0, 0.0, 1.3], atol=1e-3)


def test_config_rejects_bad_values() -> None:
    """Out-of-range, unknown or NaN fields fail validation."""
    for bad in (
        {"min_samples": 0},
        {"stable_tol_m": -1.0},
        {"bogus": 1},
        {"drag_k_prior_std": math.nan},
        {"method": "magic"},
    ):
        with pytest.raises(ValidationError):
            EstimatorConfig(**bad)
