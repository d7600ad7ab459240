"""The apparent radius in the "best" fit, the model's error in the covariance, the validity rule."""

from __future__ import annotations

import math

import numpy as np
import pytest

from estimator_service.config import EstimatorConfig
from estimator_service.core import TrajectoryEstimator, crossing_covariance, vacuum_crossing
from estimator_service.fitter import _Model, _Problem, radius_rows, radius_start
from estimator_service.rays import Observation, RayBuffer, measured_radius
from schemas.camera import Roi
from schemas.vision import BallMeasurement
from tests.estimator.flights import make_flight

G = np.array([0.0, 0.0, -9.81])
F_PX = 600.0  # [px]


def _one_ray(radius_px: float) -> RayBuffer:
    """One ray along the optical axis of a camera at the origin looking along world z."""
    buf = RayBuffer(10)
    buf.append(Observation(t=0.0, c=np.zeros(3), R=np.eye(3), s=(0.0, 0.0),
                           radius=radius_px / F_PX))
    return buf


def _radius_residual(cfg: EstimatorConfig, radius_px: float) -> tuple[float, np.ndarray]:
    """The radius row (residual, Jacobian row) for a 2 cm ball 2 m ahead on the ray."""
    prob = _Problem(_one_ray(radius_px), 0.0, G, np.ones(1, dtype=bool),
                    _Model(drag=False, est_k=False, spin=False, w_cols=False), 0.0, cfg, 0.02)
    theta = np.array([0.0, 0.0, 2.0, 0.0, 0.0, 0.0])
    r, J = prob.fun(theta), prob.jac(theta)
    assert r.size == 4  # two ray rows, the barrier, the radius
    return float(r[3]), J[3]


def test_radius_residual_against_the_hand_derived_value() -> None:
    """R = 2 cm at 2 m through f = 600 px is 6 px; 6.3 px measured, sigma 0.15 + 0.02 * 6.3.

    residual = (6 - 6.3) / 0.276 = -1.0870; d residual / d z = -f R / z^2 / sigma_px
    = -600 * 0.02 / 4 / 0.276 = -10.870 per metre along the ray, nothing across it.
    """
    cfg = EstimatorConfig(focal_px=F_PX)
    res, jac = _radius_residual(cfg, 6.3)
    assert res == pytest.approx((6.0 - 6.3) / 0.276, rel=1e-12)
    assert res == pytest.approx(-1.0869565, rel=1e-6)
    assert jac == pytest.approx([0.0, 0.0, -3.0 / 0.276, 0.0, 0.0, 0.0], rel=1e-12, abs=1e-12)


def test_the_detectors_bias_is_taken_off_before_the_residual() -> None:
    """Measured = true + b0 + b1 true: 6.3 px with b0 = -0.3 px is 6.6 px, sigma 0.282 px."""
    cfg = EstimatorConfig(focal_px=F_PX, radius_bias_px=-0.3)
    assert _radius_residual(cfg, 6.3)[0] == pytest.approx((6.0 - 6.6) / 0.282, rel=1e-12)
    cfg = EstimatorConfig(focal_px=F_PX, radius_bias_rel=0.05)
    assert _radius_residual(cfg, 6.3)[0] == pytest.approx(
        (6.0 - 6.0) / (0.15 + 0.02 * 6.0), abs=1e-12)


def test_radius_rows_keep_only_usable_measurements() -> None:
    """Not measured (NaN), below radius_min_px, an outlier of the ray fit, or switched off: out."""
    buf = RayBuffer(10)
    for i, r_px in enumerate((5.0, math.nan, 1.0, 8.0, 6.0)):
        buf.append(Observation(t=0.01 * i, c=np.zeros(3), R=np.eye(3), s=(0.0, 0.0),
                               radius=r_px / F_PX))
    mask = np.array([True, True, True, True, False])
    cfg = EstimatorConfig(focal_px=F_PX)
    idx, meas, sig = radius_rows(buf.radius, mask, cfg, 0.02)
    assert idx.tolist() == [0, 3]
    assert meas * F_PX == pytest.approx([5.0, 8.0])
    assert sig * F_PX == pytest.approx([0.25, 0.31])
    off = EstimatorConfig(focal_px=F_PX, use_radius=False)
    assert radius_rows(buf.radius, mask, off, 0.02)[0].size == 0
    assert radius_rows(buf.radius, mask, cfg, math.nan)[0].size == 0
    buf.drop_first(3)
    assert (buf.radius * F_PX).tolist() == pytest.approx([8.0, 6.0])
    assert (buf.tail(1).radius * F_PX).tolist() == pytest.approx([6.0])


def test_radius_start_recovers_a_parabola_from_rays_and_depths() -> None:
    """Exact rays and radii of a drag-free flight: the linear start is the true state."""
    f = make_flight(3, 0.5, 0.0)
    buf = RayBuffer(400)
    for o, p in zip(f.observations(), f.positions, strict=True):
        buf.append(Observation(t=o.t, c=o.c, R=o.R, s=o.s, radius=0.02 / float(
            np.linalg.norm(p - o.c))))
    cfg = EstimatorConfig(focal_px=f.focal_px, radius_rel_sigma=0.0, radius_min_px=0.0)
    t_ref = float(buf.t[-1])
    x = radius_start(buf, t_ref, G, np.ones(buf.n, dtype=bool), cfg, 0.02)
    assert x is not None
    # the flight's pixels are noisy (and the radius is R / |p - c|, not R / rho): within mm
    assert np.linalg.norm(x[:3] - f.positions[-1]) < 0.01


def test_model_error_adds_sigma_tau_squared_over_two_in_the_plane() -> None:
    """The model's error: sigma_a tau^2 / 2 across the flight, that over n . v in time.

    A ball 1 m before the plane at 5 m/s: tau = 0.2 s; sigma_a = 1 m/s^2 gives 2 cm across the
    flight and 2 cm / 5 m/s = 4 ms in time, with a zero fit covariance.
    """
    x = np.array([0.0, 0.0, 1.0, -5.0, 0.0, 0.0])
    cr = vacuum_crossing(x, G, np.array([-1.0, 0.0, 0.0]), np.array([1.0, 0.0, 0.0]))
    assert cr.tau == pytest.approx(0.2)
    cov_c, t_std = crossing_covariance(cr, np.array([1.0, 0.0, 0.0]), np.zeros((6, 6)), 1.0)
    assert cov_c[1, 1] == pytest.approx(0.02**2, rel=1e-12)
    assert t_std == pytest.approx(0.004, rel=1e-12)
    assert np.allclose(cov_c @ np.array([1.0, 0.0, 0.0]), 0.0)  # nothing along the normal
    cov_0, t_0 = crossing_covariance(cr, np.array([1.0, 0.0, 0.0]), np.zeros((6, 6)))
    assert np.all(cov_0 == 0.0) and t_0 == 0.0


def test_validity_needs_the_plane_within_the_extrapolation_ratio() -> None:
    """No valid estimate looks further ahead than max_extrapolation_ratio times its span.

    With the ratio 1, and without it the same flight is valid earlier.
    """
    f = make_flight(11, 0.6, 0.1, spin_accel=2.0, heading=1.0)
    counts = {}
    for ratio in (0.0, 1.0):
        cfg = EstimatorConfig(focal_px=f.focal_px, drag="estimate", drag_k_prior_std=0.2,
                              spin="auto", max_extrapolation_ratio=ratio)
        est = TrajectoryEstimator(cfg, world=f.world())
        results = [est.add(o) for o in f.observations()]
        valid = [r for r in results if r.valid]
        counts[ratio] = len(valid)
        if ratio:
            assert any(r.reason == "extrapolates too far" for r in results)
            for r in valid:
                assert r.catch_time - r.t_ref <= ratio * (r.t_ref - r.t_free) + 1e-12
    assert 0 < counts[1.0] < counts[0.0]


def _measurement(u: float, v: float, r: float, found: bool = True) -> BallMeasurement:
    return BallMeasurement(stamp=1.0, seq=0, source="vision", frame_number=0, found=found,
                           u=u, v=v, radius_px=r, roi=Roi(x0=100, y0=50, w=150, h=150))


def test_the_vision_radius_is_used_only_when_the_ball_is_wholly_in_its_window() -> None:
    """Radius / f inside the window; NaN when cut by its edge (1 px margin) or not measured."""
    assert measured_radius(_measurement(175.0, 125.0, 6.0), 500.0) == pytest.approx(0.012)
    assert math.isnan(measured_radius(_measurement(106.5, 125.0, 6.0), 500.0))  # left edge
    assert measured_radius(_measurement(107.0, 125.0, 6.0), 500.0) == pytest.approx(0.012)
    assert math.isnan(measured_radius(_measurement(175.0, 193.5, 6.0), 500.0))  # bottom
    assert math.isnan(measured_radius(_measurement(175.0, 125.0, 0.0), 500.0))
    assert math.isnan(measured_radius(_measurement(175.0, 125.0, 6.0, found=False), 500.0))
    assert not EstimatorConfig().radius_from_vision  # the live service: the rays alone
