"""Model selection by the data: drag estimated with its prior, spin switched on by an F-test."""

from __future__ import annotations

import numpy as np

from estimator_service.config import EstimatorConfig
from estimator_service.core import EstimateResult, TrajectoryEstimator
from services.world import WorldConfig
from tests.estimator.flights import Flight, make_flight
from tests.estimator.synth import G, observe, parabola


def _run(f: Flight, **kw: object) -> tuple[EstimateResult, TrajectoryEstimator]:
    cfg = EstimatorConfig(
        focal_px=f.focal_px,
        pixel_sigma_px=0.2, **kw,
    )
    est = TrajectoryEstimator(cfg, world=f.world())
    last = None
    for o, t in zip(f.observations(), f.times, strict=True):
        r = est.add(o)
        if t <= f.catch_time - 0.1:
            last = r
    assert last is not None
    return last, est


def test_spin_stays_off_without_spin() -> None:
    """Drag-only flights: the F-test (level 1e-3) does not switch the Magnus term on."""
    for seed in range(4):
        f = make_flight(200 + seed, 0.7, 0.12, heading=np.pi)
        r, est = _run(f, drag="estimate", drag_k_prior_std=0.2, spin="auto")
        assert r.valid and not est._fitter._spin_on
        np.testing.assert_array_equal(r.spin, np.zeros(3))


def test_strong_spin_is_detected_and_lowers_the_error() -> None:
    """With 4 m/s^2 of Magnus acceleration the spin term is selected and the error drops."""
    f = make_flight(210, 0.7, 0.15, spin_accel=4.0, heading=np.pi)
    r_auto, est = _run(f, drag="estimate", drag_k_prior_std=0.2, spin="auto")
    r_off, _ = _run(f, drag="estimate", drag_k_prior_std=0.2, spin="off")
    assert est._fitter._spin_on and np.any(r_auto.spin != 0.0)
    err_auto = np.linalg.norm(r_auto.catch_point - f.catch_point)
    err_off = np.linalg.norm(r_off.catch_point - f.catch_point)
    assert err_auto < 0.5 * err_off


def test_drag_constant_is_estimated_from_a_table_tennis_like_flight() -> None:
    """True drag 0.18 1/m, prior 0.0213 +- 0.2 1/m (the handball's mean): k comes out near 0.18."""
    f = make_flight(220, 0.6, 0.18, heading=1.0)
    r, _ = _run(f, drag="estimate", drag_k_prior_std=0.2)
    assert r.valid and abs(r.drag_k - 0.18) < 0.03


def test_drag_and_spin_off_is_equation_9_exactly() -> None:
    """With drag and spin off, noise-free parabola rays give the parabola to 1e-9, no spin."""
    p0, v0 = np.array([7.0, 0.2, 1.8]), np.array([-8.0, -0.3, 3.5])
    est = TrajectoryEstimator(EstimatorConfig(drag="off", spin="off"), world=WorldConfig())
    for o in observe(parabola(p0, v0), np.arange(40) / 112.0):
        res = est.add(o)
    assert res.valid and res.drag_k == 0.0
    np.testing.assert_array_equal(res.spin, np.zeros(3))
    p, v = res.predict(0.0)
    np.testing.assert_allclose(p, p0, atol=1e-9)
    np.testing.assert_allclose(v, v0, atol=1e-9)
    assert res.catch_cov.shape == (3, 3) and res.cov.shape == (6, 6)
    p1, _ = res.predict(0.25)
    np.testing.assert_allclose(p1, p0 + 0.25 * v0 + 0.5 * G * 0.25**2, atol=1e-9)
