"""The published estimate carries its spin, and every consumer propagates it with it.

A flight with a Magnus term: the estimator selects the spin, the service publishes it in the
``TrajectoryEstimate``, and :func:`services.ballistics.estimate_state` (the one propagation of
an estimate: controller, vision feedback, report, dashboard) brings the published state to
the estimator's own catch point.
"""

from __future__ import annotations

import numpy as np
import pytest
from pydantic import ValidationError

from controller_service.handler import EstimateView
from estimator_service.config import EstimatorConfig
from estimator_service.core import EstimateResult, TrajectoryEstimator
from estimator_service.handler import estimate_fields
from schemas.estimate import TrajectoryEstimate
from services.ballistics import estimate_positions, estimate_state
from tests.estimator.flights import make_flight


def _spinning_estimate() -> EstimateResult:
    """The newest valid estimate 100 ms before the plane of a flight with 4 m/s^2 of Magnus."""
    f = make_flight(210, 0.7, 0.15, spin_accel=4.0, heading=np.pi)
    cfg = EstimatorConfig(focal_px=f.focal_px, pixel_sigma_px=0.2, drag="estimate",
                          drag_k_prior_std=0.2, spin="auto")
    est = TrajectoryEstimator(cfg, world=f.world())
    last = None
    for o, t in zip(f.observations(), f.times, strict=True):
        r = est.add(o)
        if t <= f.catch_time - 0.1 and r.valid:
            last = r
    assert last is not None
    return last


def _message(r: EstimateResult) -> TrajectoryEstimate:
    return TrajectoryEstimate(seq=0, source="estimator", **estimate_fields(r, r.t_ref, 1e-3))


def test_a_spinning_flights_published_estimate_lands_on_the_estimators_catch_point() -> None:
    """Propagated to its catch time, the published state is at its catch point (1 mm).

    Without its spin the same state lands about a centimetre away (4 m/s^2 over the last
    0.1 s): the field is what makes it land.
    """
    r = _spinning_estimate()
    assert r.valid and np.any(r.spin != 0.0)
    msg = _message(r)
    assert msg.valid and msg.spin == tuple(float(x) for x in r.spin)
    p, _ = estimate_state(msg, msg.catch_time)
    miss = float(np.linalg.norm(p - np.array(msg.catch_point)))
    assert miss < 1e-3
    curve = estimate_positions(msg, [msg.t_ref, msg.catch_time])
    np.testing.assert_allclose(curve[0], msg.p0, atol=1e-9)
    np.testing.assert_allclose(curve[1], p, atol=1e-5)  # the reference propagator agrees
    p_no_spin, _ = estimate_state(msg.model_copy(update={"spin": (0.0, 0.0, 0.0)}),
                                  msg.catch_time)
    miss_no_spin = float(np.linalg.norm(p_no_spin - np.array(msg.catch_point)))
    assert miss_no_spin > 0.005 and miss_no_spin > 20.0 * miss
    p_own, _ = r.predict(msg.catch_time)  # the estimator's own result, the same function
    np.testing.assert_allclose(p_own, p, atol=1e-12)


def test_the_controllers_view_of_an_estimate_propagates_its_spin() -> None:
    """The controller's EstimateView.predict is estimate_state of the message."""
    msg = _message(_spinning_estimate())
    for t in (msg.t_ref, msg.t_ref + 0.05, msg.catch_time):
        p, v = EstimateView(msg).predict(t)
        p_ref, v_ref = estimate_state(msg, t)
        np.testing.assert_array_equal(p, p_ref)
        np.testing.assert_array_equal(v, v_ref)


def test_an_estimate_without_spin_still_validates_and_spin_is_bounded() -> None:
    """Old messages (no ``spin``) validate with zeros; a spin out of range or NaN does not."""
    base = dict(stamp=1.0, seq=0, source="estimator", valid=True, gravity=(0.0, 0.0, -9.81))
    assert TrajectoryEstimate(**base).spin == (0.0, 0.0, 0.0)
    TrajectoryEstimate(**base, spin=(0.5, -0.2, 50.0))
    for bad in ((0.0, 0.0, 50.5), (float("nan"), 0.0, 0.0), (0.0, float("inf"), 0.0)):
        with pytest.raises(ValidationError):
            TrajectoryEstimate(**base, spin=bad)
