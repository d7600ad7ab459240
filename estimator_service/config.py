"""Configuration of the estimator service (one frozen, validated model)."""

from __future__ import annotations

from typing import Annotated, Literal

from pydantic import Field

from schemas.base import FrozenModel


class EstimatorConfig(FrozenModel):
    """Trajectory estimator settings; defaults are the paper's values where it gives them.

    ``method="paper"`` is the paper's estimator (Eq. (8)-(11)); ``method="best"`` the
    ray-perpendicular, depth-normalised, drag-aware fit of ``ray_fit.py``.
    """

    method: Literal["paper", "best"] = "best"  # which estimator feeds the results
    # --- start conditions -------------------------------------------------------------
    min_samples: Annotated[int, Field(ge=3, le=10000)] = 50  # paper: n >= 50 samples
    min_baseline_m: Annotated[float, Field(ge=0.0, le=5.0)] = 0.10  # [m] paper: 10 cm motion
    best_min_samples: Annotated[int, Field(ge=4, le=10000)] = 12  # "best" may start earlier
    best_max_catch_std_m: Annotated[float, Field(gt=0.0, le=10.0)] = 0.25  # [m] "best" valid
    # --- paper's weighted pseudo-inverse, Eq. (11) ------------------------------------------
    paper_weighting: Literal["exponential", "linear", "uniform"] = "exponential"  # recency
    paper_weight_tau_s: Annotated[float, Field(gt=0.0, le=100.0)] = 0.3  # [s] exp. time const
    paper_linear_min_weight: Annotated[float, Field(gt=0.0, le=1.0)] = 0.1  # oldest sample
    # --- drag ---------------------------------------------------------------------------
    # drag model of the "best" fit; "known" uses the world's ball.drag_k, "estimate" fits k
    # with the world's value as the prior mean
    drag: Literal["off", "known", "estimate"] = "known"
    drag_k_prior_std: Annotated[float, Field(gt=0.0, le=1.0)] = 0.005  # [1/m] for "estimate"
    rk4_step_s: Annotated[float, Field(gt=0.0, le=0.2)] = 0.1  # [s] drag ODE step (~1 um)
    # --- spin (Magnus term w x v), switched on by an F-test on the fit -----------------------
    spin: Literal["off", "auto"] = "off"  # "off": today's model exactly
    spin_alpha: Annotated[float, Field(gt=0.0, lt=1.0)] = 1e-3  # F-test level
    spin_prior_std: Annotated[float, Field(gt=0.0, le=100.0)] = 0.5  # [1/s] per axis, w ~ 0
    spin_min_samples: Annotated[int, Field(ge=10, le=10000)] = 30  # inliers before the test
    spin_test_every: Annotated[int, Field(ge=1, le=1000)] = 5  # updates between tests
    # ... and the same where the apparent radius measures the depth (4 samples or more)
    spin_alpha_radius: Annotated[float, Field(gt=0.0, lt=1.0)] = 1e-3  # F-test level
    spin_min_samples_radius: Annotated[int, Field(ge=10, le=10000)] = 30  # inliers first
    spin_test_every_radius: Annotated[int, Field(ge=1, le=1000)] = 5  # updates between tests
    # --- the least-squares fit (Levenberg-Marquardt) ----------------------------------------
    gn_iterations_cold: Annotated[int, Field(ge=1, le=100)] = 8  # evaluations, linear start
    gn_iterations_warm: Annotated[int, Field(ge=1, le=100)] = 3  # Gauss-Newton, warm start
    warm_max_rms_growth: Annotated[float, Field(gt=1.0, le=100.0)] = 1.5  # keeps fitting
    unreliable_restart_every: Annotated[int, Field(ge=1, le=1000)] = 4  # linear start, updates
    restart_min_chi2: Annotated[float, Field(ge=0.0, le=1e6)] = 2.0  # [-] rss / dof to restart
    # --- goal plane (the plane itself is the world's: services.world.WorldConfig.goal) --------
    max_horizon_s: Annotated[float, Field(gt=0.0, le=20.0)] = 3.0  # [s] catch-time search
    # --- stability ----------------------------------------------------------------------
    stable_tol_m: Annotated[float, Field(gt=0.0, le=1.0)] = 0.055  # [m] half the palm side
    stable_consecutive: Annotated[int, Field(ge=1, le=100)] = 1  # successive changes below tol
    stable_max_std_m: Annotated[float, Field(gt=0.0, le=1.0)] = 0.02  # [m] catch-point 1-sigma
    # --- the ball's apparent radius as a depth measurement ("best"; where observations carry
    # it): radius_px ~ focal_px * R / depth, R the world's ball radius ---------------------
    use_radius: bool = True  # False: the rays alone, the apparent radius ignored
    # the service passes the vision's radius_px (rays.measured_radius; focal_px must then be
    # the camera's); off: the live estimator's rays alone, as before issue 27
    radius_from_vision: bool = False
    radius_sigma_px: Annotated[float, Field(gt=0.0, le=100.0)] = 0.15  # [px] radius noise
    radius_rel_sigma: Annotated[float, Field(ge=0.0, le=1.0)] = 0.02  # [-] ... plus this * r
    radius_min_px: Annotated[float, Field(ge=0.0, le=1000.0)] = 1.5  # [px] smaller: not used
    # the detector's bias, measured = true + radius_bias_px + radius_bias_rel * true (0, 0:
    # none; the vision detector on the simulator's frames: -0.42 px, 0.035, docs/benchmarks.md)
    radius_bias_px: Annotated[float, Field(ge=-10.0, le=10.0)] = 0.0  # [px] radius bias
    radius_bias_rel: Annotated[float, Field(ge=-0.5, le=0.5)] = 0.0  # [-] ... plus this * r
    # --- the flight model's error ("best"): an unmodelled acceleration per axis from the
    # newest sample to the plane, added to the catch point's covariance (0, 0: none) ---------
    model_accel_sigma_ms2: Annotated[float, Field(ge=0.0, le=100.0)] = 0.0  # [m/s^2] per axis
    model_accel_rel: Annotated[float, Field(ge=0.0, le=10.0)] = 0.0  # [-] ... + this * air force
    # [-] "best" valid only while the time to the plane is at most this many times the span
    # of the samples fitted (0: no limit)
    max_extrapolation_ratio: Annotated[float, Field(ge=0.0, le=100.0)] = 0.0
    # --- noise and outliers -------------------------------------------------------------
    pixel_sigma_px: Annotated[float, Field(gt=0.0, le=100.0)] = 0.3  # [px] image noise
    focal_px: Annotated[float, Field(gt=1.0, le=1e5)] = 500.0  # [px] to normalise pixel_sigma
    outlier_gate_sigma: Annotated[float, Field(ge=0.0, le=100.0)] = 5.0  # 0 disables gating
    min_depth_m: Annotated[float, Field(ge=0.0, le=10.0)] = 0.05  # [m] ball in front of camera
    max_cond: Annotated[float, Field(gt=1.0, le=1e16)] = 1e10  # "rays nearly parallel"
    max_samples: Annotated[int, Field(ge=10, le=100000)] = 400  # oldest dropped beyond this
    # --- the free flight in the samples (estimator_service.free_flight) --------------------
    # [-] a fit with rss / dof above this (noise units) is searched for a glove-bound prefix
    free_flight_chi2: Annotated[float, Field(gt=0.0, le=1e6)] = 2.0
    # [-] an older sample further than this (noise units) from the tail's arc is not its flight
    free_flight_gate_sigma: Annotated[float, Field(gt=0.0, le=1000.0)] = 6.0
    free_flight_min_samples: Annotated[int, Field(ge=6, le=10000)] = 16  # shortest tail fitted
    free_flight_search_every: Annotated[int, Field(ge=1, le=1000)] = 3  # updates between searches
    # [s] a consistent fit is on free flight once its samples span this (while the vision
    # service has not seen the ball leave the glove)
    free_flight_min_span_s: Annotated[float, Field(ge=0.0, le=10.0)] = 0.4
    # [s] a declared release with no consistent fit this long after it is withdrawn
    withdraw_after_s: Annotated[float, Field(gt=0.0, le=10.0)] = 0.35
    # [s] ... and once the vision service saw the ball leave the glove, they span this (a
    # segment found after a dropped prefix starts its span again)
    free_flight_min_span_separated_s: Annotated[float, Field(ge=0.0, le=10.0)] = 0.2

    @property
    def sigma_norm(self) -> float:
        """Image noise in normalised image units [-]."""
        return self.pixel_sigma_px / self.focal_px
