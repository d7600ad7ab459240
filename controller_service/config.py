"""Configuration of the controller core (paper sections 3.2, 4.2, 5.1).

Defaults are the paper's values (profile "paper"); :func:`best_config` returns the
profile this project found to work better in simulation (see its docstring).
Pixel thresholds stay in pixels here and are converted once to normalised image units
by the ``e_b*_norm`` properties (``focal_px`` = the camera's focal length in pixels).
"""

from __future__ import annotations

from typing import Literal

from pydantic import Field, model_validator

from schemas.base import Finite, FrozenModel, Vec2, Vec3


class ControllerConfig(FrozenModel):
    """Frozen, validated parameters of laws (4)-(7), (12)-(15), the phases and the hand."""

    profile: Literal["paper", "best"] = "paper"  # which tuning this config stands for
    dt: float = Field(default=0.002, gt=0.0, le=0.02)  # [s] control period (paper: 2 ms)
    focal_px: float = Field(default=500.0, gt=10.0, le=1e5)  # [px] focal length f
    # --- Eq. (4a) / (5) / (6): visual servoing gains and thresholds
    k_sp: Vec2 = (50.0, 50.0)  # [1/s] diagonal of K_sp in (4a)
    # True: K_sp is read as a gain on the pixel-unit interaction matrix, L_sp,px = f L_sp,
    # applied to the normalised error, i.e. the effective gain of (4a) is K_sp / focal_px
    # (see docs/paper_profile.md). False: K_sp acts on consistent units as printed.
    k_sp_pixel_matrix: bool = False
    k_o: float = Field(default=6.77, gt=0.0, le=1e3)  # [1/s] k_o of (6)
    beta_o: float = Field(default=1.0, gt=0.0, le=20.0)  # [-] barrier factor beta_o of (6)
    e_b1_px: float = Field(default=10.0, gt=0.0, le=1e4)  # [px] dead zone e_b1 of (5)
    e_b2_px: float = Field(default=100.0, gt=0.0, le=1e4)  # [px] e_b2 of (6)
    e_b3_px: float = Field(default=300.0, gt=0.0, le=1e4)  # [px] e_b3 of (6)
    # True: (4a) as printed, including the ball-velocity component along the optical ray
    # (it does not move the image; it asks the camera to move with the ball's radial speed).
    # False: that component (null space of L_sp) is removed from the compensation.
    radial_compensation: bool = True
    # Null-space (along-ray) interception term added to (4a): see ibvs.approach_velocity.
    approach_gain: float = Field(default=3.0, ge=0.0, le=100.0)  # [1/s] towards the target
    approach_along_ray_only: bool = True  # True: only the null-space (ray) component is used
    approach_max_speed: float = Field(default=1.5, ge=0.0, le=10.0)  # [m/s] cap of the term
    # --- Eq. (14): Cartesian gain of the partitioned phase
    k_p: Vec3 = (50.0, 50.0, 50.0)  # [1/s] diagonal of K_p
    # --- Ball model / estimates (Appendix B)
    min_depth: float = Field(default=0.3, gt=0.0, le=2.0)  # [m] ball closer: no z terms, w_c = 0
    depth_prior: float = Field(default=4.0, gt=0.0, le=50.0)  # [m] z_hat if nothing better
    # use the estimator's prior (Appendix B, the world's mean throw) until the first valid
    # estimate
    use_prior: bool = True
    # --- Catch geometry (the goal plane and the ball are the world's: services.world)
    stability_test: Literal["paper", "cov"] = "paper"  # which EstimateResult flag switches
    # --- Eq. (12)-(13): quintic
    quintic_min_duration: float = Field(default=0.04, gt=0.0, le=1.0)  # [s] guard on t_f - t_i
    replan_from_measured: bool = False  # True: re-plan from the measured camera position
    # --- Eq. (7): joint mapping
    track_weight: float = Field(default=25.0, ge=1.0, le=1e6)  # [-] cost of track motion
    dls_epsilon: float = Field(default=0.04, gt=0.0, le=1.0)  # [-] sigma_min below: damping on
    dls_lambda_max: float = Field(default=0.04, ge=0.0, le=1.0)  # [-] maximum damping
    joint_limit_gain: float = Field(default=2.0, ge=0.0, le=100.0)  # [1/s] K_r, limits cost
    manipulability_gain: float = Field(default=0.0, ge=0.0, le=100.0)  # [1/s] K_r, manip.
    limit_margin: Finite = Field(default=0.01, ge=0.0, le=0.5)  # [m or rad] kept from limits
    # --- Phases and hand
    hand_close_time: float = Field(default=0.30, ge=0.0, le=2.0)  # [s] fingers' closing time
    hold_after_catch: float = Field(default=0.05, ge=0.0, le=1.0)  # [s] catch_time -> HOLD
    # [s] a valid free-flight estimate that puts the catch this much later than the plan
    # postpones the closing and HOLD (not yet stable: no re-plan); 0 turns it off
    catch_slip_s: float = Field(default=0.03, ge=0.0, le=1.0)
    hold_duration: float = Field(default=1.0, ge=0.0, le=30.0)  # [s] HOLD -> RETURN
    return_min_duration: float = Field(default=1.5, gt=0.0, le=60.0)  # [s] RETURN at least
    home_tolerance: float = Field(default=0.02, gt=0.0, le=1.0)  # [m or rad] "at home"
    measurement_timeout: float = Field(default=0.10, gt=0.0, le=5.0)  # [s] INTERCEPT -> STOP
    joint_state_timeout: float = Field(default=0.02, gt=0.0, le=5.0)  # [s] any -> STOPPED
    intercept_timeout: float = Field(default=2.0, gt=0.0, le=30.0)  # [s] INTERCEPT at most

    @model_validator(mode="after")
    def _check_order(self) -> ControllerConfig:
        """Eq. (6) needs e_b3 > e_b2 > e_b1 > 0."""
        if not (self.e_b3_px > self.e_b2_px > self.e_b1_px):
            raise ValueError(
                f"need e_b3_px > e_b2_px > e_b1_px, got {self.e_b3_px}, {self.e_b2_px}, "
                f"{self.e_b1_px}"
            )
        if any(k <= 0.0 for k in (*self.k_sp, *self.k_p)):
            raise ValueError("k_sp and k_p must be positive")
        return self

    @property
    def e_b1_norm(self) -> float:
        """e_b1 of (5) in normalised image units."""
        return self.e_b1_px / self.focal_px

    @property
    def e_b2_norm(self) -> float:
        """e_b2 of (6) in normalised image units."""
        return self.e_b2_px / self.focal_px

    @property
    def e_b3_norm(self) -> float:
        """e_b3 of (6) in normalised image units."""
        return self.e_b3_px / self.focal_px


def paper_config() -> ControllerConfig:
    """The paper's tuning (section 5.1): its laws and gains, three readings chosen here.

    Laws (4)-(7), (12)-(15) and the gains K_sp = 50 I2, k_o = 6.77, e_b1/e_b2/e_b3 =
    10/100/300 px, beta_o = 1, K_p = 50 I3 are kept. Where a printed form or an unstated
    detail broke the loop, the most plausible reading is used (docs/paper_profile.md has
    the measurements; seeds 0-9, paper estimator):

    - (4a) without the ball-velocity component along the optical ray
      (``radial_compensation=False``). As printed, p_dot_o - S(-p_o) w_o equals exactly
      the ball's radial velocity (the tangential part cancels against w_o): it lies in
      the null space of L_sp, so it does not move the image and drops out of Appendix A's
      analysis, but it asks the camera to back away at ~8 m/s to keep the range constant,
      the opposite of "a motion feasible with the interception". Alone: 0/10 -> 0/10;
      with the next reading it is what separates 0/10 from 8/10 interceptions.
    - K_sp = 50 is read as a gain on the pixel-unit interaction matrix (f L_sp) applied to
      the normalised error (``k_sp_pixel_matrix=True``, effective 50 / f = 0.1 1/s).
      With consistent units K_sp = 50 asks for z K_sp |e_s| ~ 6 m * 50 * 0.1 = 30 m/s at
      release; the uniform joint scaling then also throttles the rotation (4b) (scale
      ~0.01), the ball drifts to 200 px and the camera follows the ball's current height
      instead of the catch point. The paper's unit of e_s is not stated; this is the only
      unit mix that gives a command the Smart-Six can execute. 0/10 -> 8/10 intercepted.
    - The close command leaves 0.10 s before the estimated catch time
      (``hand_close_time=0.10``), not a full closing time: the paper starts closing "in
      advance on the basis of the estimated catching time" without a number; 0.30 s
      closes the simulated fingers (0.27 s) into a cage before the ball arrives
      (intercepted 8/10, caught 0/10); 0.10 s lies in the measured catching window
      (0.12 s before to 0.08 s after arrival). Caught 0/10 -> 9/10.

    The estimator's z_hat before the first estimate comes from the statistical prior
    (``prior_release_pos``/``prior_release_vel``) and the switch to (14)-(15) happens on
    the paper's stability test, both unchanged. The null-space interception term along
    the ray (``approach_gain`` = 3 1/s, capped at 1.5 m/s; not in the paper) is the
    config default and is kept: it fills the freedom the dropped radial term leaves.
    """
    return ControllerConfig(
        radial_compensation=False,
        k_sp_pixel_matrix=True,
        hand_close_time=0.10,
    )


def best_config() -> ControllerConfig:
    """The tuning preferred here (closed-loop runs with the real kinematics, perfect tracking).

    - the ball-velocity component along the optical ray is dropped from (4a): it cannot
      move the image and, at ~8 m/s, it drove the camera backwards and saturated the
      joint scaling, which then also slowed the rotation that keeps the ball in view;
    - K_sp = 1 I2 instead of 50 I2: with z ~ 6 m the image term asked for tens of m/s
      and chased the ball's current height (up to ~2.3 m) instead of the arrival point;
    - the interception term acts in 3-D towards the predicted palm target (prior, then
      the estimate), gain 6 1/s, capped at 2 m/s, so that the arm is already near the
      catch point when the (much shorter than 0.4 s) quintic of the CATCH phase starts
      (gain 12 and 3 m/s chased early, biased estimates: the camera overshot by 0.3 m and
      the quintic could not bring it back in time; on 10 seeds with 5 such misses, 9/10
      were caught with 6 and 2 m/s against 5/10);
    - the close command leaves 0.05 s before the catch time instead of a full closing time
      (0.27 s in the simulated hand): the simulated fingers, once closed, form a cage in
      front of the palm that the ball would hit; the padded palm stops the ball and the
      fingers close over it (caught for closing starts from 0.12 s before to 0.08 s after
      arrival, measured in sim_service tests);
    - the switch to CATCH waits for the covariance-based stability test (catch-point
      standard deviation under 2 cm) instead of the paper's (two successive catch points
      within 5.5 cm): early estimates can be consistent yet biased, and a late re-plan of
      0.2 m in 0.35 s exceeds the arm's accelerations (seeds 0-19: 16/20 caught with the
      paper's test, 17/20 with this one; seeds 100-119: 17/20);
    - K_p = 15 I3 in (14) instead of 50 I3: (14) closes a position loop on the measured
      camera pose through the acceleration-limited joints and the robot's own servo; once
      the command saturates (a late CATCH far from its target), 50 1/s made the camera
      overshoot the target (light seed 2006 of seed 2000: 17 cm) or oscillate about it
      (blur seed 2053: +-7 cm). Judged on seeds the choice was not made on (seed 4000): light
      200/200 against 199/200, blur 200/200 against 199/200; the standard campaign 200/200
      both, median miss 3.16 cm both (docs/benchmarks.md).
    """
    return ControllerConfig(
        profile="best",
        k_p=(15.0, 15.0, 15.0),
        radial_compensation=False,
        k_sp=(1.0, 1.0),
        approach_along_ray_only=False,
        approach_gain=6.0,
        approach_max_speed=2.0,
        hand_close_time=0.05,
        stability_test="cov",
    )
