"""Honest uncertainty: the catch point's errors against its covariance over many flights."""

from __future__ import annotations

import numpy as np
import pytest

from estimator_service.config import EstimatorConfig
from estimator_service.core import EstimateResult, TrajectoryEstimator
from tests.estimator.flights import Flight, make_flight


def _plane_axes(n: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    a1 = np.cross(n, np.array([0.0, 0.0, 1.0]))
    a1 /= np.linalg.norm(a1)
    return a1, np.cross(n, a1)


def inside_2_sigma(f: Flight, r: EstimateResult) -> list[bool]:
    """Each in-plane component of the catch-point error within 2 sigma of that component."""
    e = r.catch_point - f.catch_point
    return [
        bool(abs(e @ a) <= 2.0 * np.sqrt(a @ r.catch_cov @ a)) for a in _plane_axes(f.goal_normal)
    ]


def coverage(n: int, spin_accel: float, **kw: object) -> tuple[float, float, int]:
    """(fraction inside 2 sigma, fraction valid, components) at 200 and 100 ms before the plane."""
    inside: list[bool] = []
    valid = []
    for i in range(n):
        rng = np.random.default_rng(500 + i)
        f = make_flight(500 + i, rng.uniform(0.35, 0.9), rng.uniform(0.01, 0.25),
                        spin_accel=spin_accel * rng.uniform(0.5, 1.5))
        cfg = EstimatorConfig(
            focal_px=f.focal_px, pixel_sigma_px=0.2, drag="estimate", drag_k_prior_std=0.2,
            **kw,
        )
        est = TrajectoryEstimator(cfg, world=f.world())
        res = [est.add(o) for o in f.observations()]
        for before in (0.2, 0.1):
            r = [r for t, r in zip(f.times, res, strict=True) if t <= f.catch_time - before][-1]
            valid.append(r.valid)
            if r.valid:
                inside += inside_2_sigma(f, r)
    return float(np.mean(inside)), float(np.mean(valid)), len(inside)


@pytest.mark.slow
def test_drag_flights_two_sigma_coverage_is_near_95_percent() -> None:
    """Drag flights, drag estimated: about 95 % of the errors fall inside 2 sigma."""
    frac, valid, m = coverage(30, 0.0)
    assert m >= 100 and valid > 0.9
    assert 0.88 <= frac <= 0.99


@pytest.mark.slow
def test_spin_flights_stay_honest_with_the_spin_term() -> None:
    """Drag and spin (1.5-4.5 m/s^2 Magnus): the F-tested spin term keeps the coverage high.

    Without it (spin "off") the same flights' errors are several sigma (coverage well under
    0.5): a drag-only fit absorbs the spin into a confident, wrong state.
    """
    frac, _valid, m = coverage(24, 3.0, spin="auto")
    frac_off, _, _ = coverage(24, 3.0, spin="off")
    assert m >= 40
    assert frac >= 0.85
    assert frac_off < 0.6
