"""The controller's pure core: one ``step`` every 2 ms, inputs in, references out.

Composes the phases (phases.py), the visual laws (ibvs.py: Eq. (4a), (4b), (14), (15)),
the quintic of Eq. (12)-(13) and the joint mapping of Eq. (7). No clock reads and no I/O:
the loop runner passes the time and the latest inputs and sends the outputs.

Time: every time (``t``, stamps, ``EstimateResult.catch_time`` and the argument of
``predict``) is in the one common time base [s].
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Protocol

import numpy as np
import numpy.typing as npt

from controller_service import ibvs, joint_map
from controller_service.config import ControllerConfig
from controller_service.joint_map import JointLimits, decelerate, map_twist
from controller_service.phases import Phase, PhaseEvents, next_phase
from services.quintic import Quintic, rest_to_rest_duration
from services.world import WorldConfig

CATCH_CONFIRM_ESTIMATES = 2
"""Valid estimates after entering CATCH that must still be free flight (else INTERCEPT);
the hand starts closing only once they have come (18 ms at 112 fps)."""

Arr = npt.NDArray[np.float64]


class Kinematics(Protocol):
    """What the core needs of ``services.robot.kinematics.RobotKinematics``."""

    @property
    def q_min(self) -> Arr:
        """Lower joint limits (7,)."""
        ...

    @property
    def q_max(self) -> Arr:
        """Upper joint limits (7,)."""
        ...

    @property
    def qd_max(self) -> Arr:
        """Joint speed limits (7,)."""
        ...

    @property
    def qdd_max(self) -> Arr:
        """Joint acceleration limits (7,)."""
        ...

    @property
    def home_q(self) -> Arr:
        """Home configuration (7,)."""
        ...

    def camera_pose(self, q: Arr) -> tuple[Arr, Arr]:
        """(R_wc, c_w) of the palm camera."""
        ...

    def camera_jacobian(self, q: Arr) -> Arr:
        """(6, 7) Jacobian [v; w] of the camera origin in world axes."""
        ...


class BallEstimate(Protocol):
    """What the core needs of ``estimator_service.core.EstimateResult``."""

    @property
    def valid(self) -> bool:
        """True when the fit produced a trajectory."""
        ...

    @property
    def catch_point(self) -> Any:
        """Crossing of the goal plane (3,) [m], world, or None."""
        ...

    @property
    def catch_time(self) -> Any:
        """Time of that crossing [s] (common time base), or None."""
        ...

    @property
    def stable_paper(self) -> bool:
        """The paper's stability test (successive catch points within 5.5 cm)."""
        ...

    @property
    def stable_cov(self) -> bool:
        """The covariance-based stability test."""
        ...

    @property
    def free_flight(self) -> bool:
        """The fit's samples are the ball's free flight (not the ball still in the glove)."""
        ...

    def predict(self, t: float) -> tuple[Any, Any]:
        """Ball (position, velocity) at time t, world."""
        ...


@dataclass(frozen=True)
class MeasuredPoint:
    """Latest ball measurement: normalised image coordinates (X, Y) at exposure ``stamp``."""

    found: bool
    X: float  # [-] normalised
    Y: float  # [-] normalised
    stamp: float  # [s] exposure time


@dataclass(frozen=True)
class ControllerInput:
    """Everything one step needs (None where nothing has arrived yet)."""

    t: float  # [s] now
    q: Arr | None = None  # joint positions (7,)
    qd: Arr | None = None  # joint velocities (7,)
    joint_stamp: float | None = None  # [s] sample time of q, qd
    ball: MeasuredPoint | None = None
    pitcher_thrown: bool | None = None  # False: held, True: thrown, None: unknown
    estimate: BallEstimate | None = None  # the estimator's latest fit, valid or not
    prior: BallEstimate | None = None  # the estimator's prior (Appendix B) of this throw
    # the robot does not follow the commands now (the bridge's joint state says "held": a
    # C4G axis in standby or monitor, its drives off): planned like a joint state gone
    # stale, so the controller stops, and plans from the measured pose when it follows again
    robot_held: bool = False


@dataclass(frozen=True)
class ControllerDiagnostics:
    """Per-step diagnostics for logs and the dashboard."""

    image_error_px: float = 0.0  # [px] |e_s| f (0 when not servoing)
    k_so: float = 0.0  # [1/s] gain of (6)
    tau_norm: float = 0.0  # [-] |tau_eb1(e_s)|
    scale: float = 1.0  # [-] joint command scaling
    saturated: bool = False
    manipulability: float = 0.0
    sigma_min: float = 0.0
    v_c: Arr = field(default_factory=lambda: np.zeros(6))  # camera twist, camera frame
    plan_p: Arr | None = None  # [m] quintic sample p_d(t), world
    plan_v: Arr | None = None  # [m/s] quintic sample p_dot_d(t), world
    camera_target: Arr | None = None  # [m] where the camera (palm centre) is sent
    catch_time: float | None = None  # [s] catch time in use


@dataclass(frozen=True)
class ControllerOutput:
    """References for the robot bridge and the hand."""

    t: float  # [s]
    q_ref: Arr  # joint position reference (7,)
    qd_ref: Arr  # joint velocity reference (7,)
    hand_close: bool
    phase: Phase
    valid: bool  # False only before the first joint state: do not send q_ref
    diag: ControllerDiagnostics


@dataclass
class _Catch:
    """The plan in use during CATCH."""

    quintic: Quintic
    point: Arr  # estimate's catch point the plan was made for
    time: float  # its catch time
    target: Arr  # camera target


class ControllerCore:
    """The 2 ms controller: phases, laws (4), (7), (12)-(15), hand timing."""

    def __init__(self, cfg: ControllerConfig, kin: Kinematics, world: WorldConfig) -> None:
        """Bind the configuration and the robot model; no state until the first step."""
        self.cfg = cfg
        self.kin = kin
        self.ball_radius = world.ball.radius_m
        self.lim = JointLimits.of(kin)
        joint_map.warm_up()  # the compiled Eq. (7) solve: at the start, not in the first step
        ibvs.warm_up()  # ... and the compiled visual laws
        self.home = np.asarray(kin.home_q, dtype=np.float64)
        self.phase = Phase.IDLE
        self.q_ref: Arr | None = None
        self.qd_ref = np.zeros(self.home.size)
        self._t_phase = 0.0
        self._armed = True
        self._t_throw = 0.0
        self._s: Arr | None = None  # last measured s
        self._s_stamp = -np.inf
        self._est: BallEstimate | None = None
        self._prior: BallEstimate | None = None  # Appendix B's mean throw, from the estimator
        self._catch: _Catch | None = None
        self._return: Quintic | None = None
        self._hand_close = False
        self._confirm_left = 0  # valid estimates still to confirm CATCH's free flight
        self._unconfirmed = False  # one of them was not free flight
        self._v_cam_prev: Arr | None = None  # [m/s] commanded camera velocity, world
        self._a_cam = np.zeros(3)  # [m/s^2] filtered commanded camera acceleration
        self._joint_seen = False

    # ------------------------------------------------------------------ step
    def step(self, inp: ControllerInput) -> ControllerOutput:
        """Advance one control period and return the references."""
        t = inp.t
        fresh = (
            inp.q is not None
            and inp.joint_stamp is not None
            and t - inp.joint_stamp <= self.cfg.joint_state_timeout
            and not inp.robot_held
        )
        if self.q_ref is None:
            if not fresh or inp.q is None:
                return self._output(t, valid=False, diag=ControllerDiagnostics())
            self.q_ref = np.asarray(inp.q, dtype=np.float64).copy()
            self._joint_seen = True
            self._t_phase = t
            if float(np.max(np.abs(self.q_ref - self.home))) > self.cfg.home_tolerance:
                self._enter(Phase.RETURN, t)
        self._observe(inp)
        ev = self._events(inp, t, fresh)
        new = next_phase(self.phase, ev)
        if new is not self.phase:
            self._enter(new, t, inp)
        q_meas = np.asarray(inp.q, dtype=np.float64) if fresh and inp.q is not None else None
        diag = self._command(t, q_meas)
        return self._output(t, valid=True, diag=diag)

    # ----------------------------------------------------------- bookkeeping
    def _observe(self, inp: ControllerInput) -> None:
        """Remember the latest found measurement, valid estimate and pitcher state.

        ``inp.estimate`` is the estimator's newest fit, valid or not. The last valid one is
        kept through invalid ones (a free-flight fit that fails once is still the best
        guess), except in INTERCEPT for a fit not on free flight: an invalid fit after it
        drops it, and the hand steers by the prior until the next valid fit.
        """
        b = inp.ball
        if b is not None and b.found and b.stamp >= self._s_stamp:
            self._s = np.array([b.X, b.Y])
            self._s_stamp = b.stamp
        e = inp.estimate
        if e is not None and e.valid:
            if e is not self._est and self.phase is Phase.CATCH and self._confirm_left > 0:
                self._confirm_left -= 1
                self._unconfirmed = self._unconfirmed or not e.free_flight
            self._est = e
        elif (e is not None and self.phase is Phase.INTERCEPT and self._est is not None
              and not self._est.free_flight):
            # the estimator no longer stands by a fit it had not found to be free flight
            # (a release declared in the wind-up: a fit of the ball in the glove): steer by
            # the prior again, not towards that fit's catch point (followed for 40 ms, such a
            # fit pulled the hand 30 cm low before the real release, seed 5200 of
            # tests/vision/test_early_release.py, missed by 14 cm)
            self._est = None
        if inp.prior is not None:
            self._prior = inp.prior
        if inp.pitcher_thrown is False and self.phase is Phase.IDLE:
            self._armed = True

    def _stable(self) -> bool:
        """The configured stability test on the latest valid estimate, on free flight.

        An estimate whose samples the estimator has not found to be the ball's free flight
        (one consistent arc, seen to leave the glove or long enough) never passes: no hand
        closes on a fit of the ball still in the pitcher's hand.
        """
        e = self._est
        if e is None or e.catch_point is None or e.catch_time is None or not e.free_flight:
            return False
        return bool(e.stable_paper if self.cfg.stability_test == "paper" else e.stable_cov)

    def _catch_time(self) -> float | None:
        """The catch time in effect: the plan's, or the newest valid estimate's when later.

        The plan follows only estimates that pass the stability test. When the newest valid
        estimate on free flight is not yet stable and puts the catch more than
        ``catch_slip_s`` later than the plan (the plan was made on a fit of a release
        declared early, say, and the flight now seen says the ball comes later), the hand's
        closing and HOLD wait for that time: the hand stays at the planned target, open,
        until the estimate is stable again and the catch is re-planned, or the time comes.
        """
        return None if self._catch is None else self._slipped(self._catch)

    def _slipped(self, c: _Catch) -> float:
        """:meth:`_catch_time` of the catch ``c``."""
        e = self._est
        slip = self.cfg.catch_slip_s
        if (slip > 0.0 and e is not None and e.free_flight and e.catch_time is not None
                and float(e.catch_time) > c.time + slip):
            return float(e.catch_time)
        return c.time

    def _retracted(self) -> bool:
        """CATCH's free flight not confirmed, and the hand still open.

        CATCH is planned on a free-flight estimate; when one of the next
        ``CATCH_CONFIRM_ESTIMATES`` valid estimates is not free flight (the estimator's
        newer fit no longer finds one arc in its samples), the one CATCH was planned on was
        likely of the ball still in the glove (a release declared early): no hand closes on
        it (the fingers start closing only after those estimates: a CATCH entered on a fit
        of the ball in the lunging glove, 30 ms before its catch time, closed the hand at
        once). Later ones are not asked: near the arrival a long fit may fail the consistency
        test (blur, a ball leaving the view) on a true flight, and a catch is not given up.
        """
        return self._unconfirmed and not self._hand_close

    def _events(self, inp: ControllerInput, t: float, fresh: bool) -> PhaseEvents:
        """Compute the booleans that drive :func:`next_phase`."""
        cfg = self.cfg
        in_phase = t - self._t_phase
        at_rest = not self.qd_ref.any()  # every joint exactly at rest (NaN is not)
        last_seen = max(self._s_stamp, self._t_throw)
        t_c = self._catch_time()
        catch_passed = t_c is not None and t >= t_c + cfg.hold_after_catch
        ret_done = (
            self._return is not None
            and t >= self._return.t_f
            and self.q_ref is not None
            and bool(np.all(self.q_ref == self.home))
        )
        return PhaseEvents(
            throw_reported=self._armed and inp.pitcher_thrown is True,
            throw_withdrawn=inp.pitcher_thrown is False and not self._hand_close,
            estimate_stable=self._stable(),
            estimate_retracted=self._retracted(),
            catch_time_passed=catch_passed,
            hold_done=in_phase >= cfg.hold_duration and at_rest,
            return_done=ret_done,
            joint_stale=not fresh,
            measurement_stale=t - last_seen > cfg.measurement_timeout,
            intercept_timeout=in_phase > cfg.intercept_timeout,
            at_rest=at_rest,
        )

    def _enter(self, phase: Phase, t: float, inp: ControllerInput | None = None) -> None:
        """On-entry actions of a phase."""
        if (phase is Phase.RETURN and self.phase is Phase.STOPPED and inp is not None
                and inp.q is not None):
            # the joint states stopped and came back: the robot may have been moved (a C4G
            # re-entering open mode after a jog) and the bridge holds it where it stands:
            # plan from the measured pose, not from the last command
            self.q_ref = np.asarray(inp.q, dtype=np.float64).copy()
            self.qd_ref = np.zeros_like(self.q_ref)
        self.phase = phase
        self._t_phase = t
        if phase is Phase.INTERCEPT:
            self._unconfirmed = False
            self._confirm_left = 0
            self._armed = False
            self._t_throw = t
            self._est = inp.estimate if inp is not None and inp.estimate is not None else None
            if self._est is not None and not self._est.valid:
                self._est = None
            self._catch = None
            self._v_cam_prev = None
            self._a_cam = np.zeros(3)
        elif phase is Phase.CATCH:
            self._confirm_left = CATCH_CONFIRM_ESTIMATES
            self._unconfirmed = False
            if inp is not None and inp.q is not None:
                self._plan_catch(t, np.asarray(inp.q, dtype=np.float64), first=True)
        elif phase is Phase.RETURN:
            q_start = self.q_ref if self.q_ref is not None else self.home
            dur = rest_to_rest_duration(
                self.home - q_start, self.lim.qd_max, self.lim.qdd_max, self.cfg.return_min_duration
            )
            self._return = Quintic.plan(
                t, t + dur, q_start, self.qd_ref, np.zeros_like(q_start), self.home
            )
        elif phase is Phase.IDLE:
            self._hand_close = False
            self._return = None
            self._catch = None
            self._est = None  # a withdrawn release's estimates are not this throw's

    # --------------------------------------------------------------- estimates
    def _ball_world(self, t: float) -> tuple[Arr, Arr] | None:
        """Ball (p, v) in the world from the estimate, else from the prior, else None."""
        if self._est is not None:
            p, v = self._est.predict(t)
            return np.asarray(p, dtype=np.float64), np.asarray(v, dtype=np.float64)
        if not self.cfg.use_prior or self._prior is None:
            return None
        p, v = self._prior.predict(t)
        return np.asarray(p, dtype=np.float64), np.asarray(v, dtype=np.float64)

    def _catch_guess(self) -> tuple[Arr, Arr] | None:
        """(catch point, incoming velocity) from the estimate or the prior."""
        e = self._est
        if e is not None and e.catch_point is not None and e.catch_time is not None:
            _, v = e.predict(float(e.catch_time))
            return np.asarray(e.catch_point, dtype=np.float64), np.asarray(v, dtype=np.float64)
        pr = self._prior
        if not self.cfg.use_prior or pr is None or pr.catch_point is None \
                or pr.catch_time is None or not np.all(np.isfinite(pr.catch_point)):
            return None
        _, v = pr.predict(float(pr.catch_time))
        return np.asarray(pr.catch_point, dtype=np.float64), np.asarray(v, dtype=np.float64)

    def _camera_target(self, catch_point: Arr, v_in: Arr) -> Arr:
        """Palm centre = catch point minus one ball radius along the approach axis.

        The approach axis (optical axis) points against the incoming velocity, so the
        palm sits one radius further along the ball's direction of travel.
        """
        n = ibvs.norm(v_in)
        d = v_in / n if n > 1e-9 else np.array([-1.0, 0.0, 0.0])
        return np.asarray(catch_point + self.ball_radius * d, dtype=np.float64)

    def _image_point(self, t: float, ball: ibvs.BallRelative | None) -> Arr | None:
        """Measured s if fresh, else s predicted from the estimate, else None."""
        if self._s is not None and t - self._s_stamp <= self.cfg.measurement_timeout:
            return self._s
        if ball is not None and ball.z > self.cfg.min_depth:
            return np.asarray(ball.p_o[:2] / ball.z, dtype=np.float64)
        return None

    def _relative(self, t: float, r_wc: Arr, c_w: Arr) -> ibvs.BallRelative | None:
        """Appendix B estimates in the camera frame at time t."""
        bw = self._ball_world(t)
        if bw is None:
            return None
        return ibvs.ball_relative(bw[0], bw[1], r_wc, c_w, self.cfg.min_depth, compiled=True)

    # --------------------------------------------------------------- planning
    def _plan_catch(self, t: float, q: Arr, first: bool) -> None:
        """Plan (or re-plan) Eq. (12)-(13) to the camera target at the catch time."""
        e = self._est
        if e is None or e.catch_point is None or e.catch_time is None:
            return
        point = np.asarray(e.catch_point, dtype=np.float64)
        t_c = float(e.catch_time)
        _, v_in = e.predict(t_c)
        target = self._camera_target(point, np.asarray(v_in, dtype=np.float64))
        if first or self._catch is None or self.cfg.replan_from_measured:
            _, c_w = self.kin.camera_pose(q)
            v0 = self.kin.camera_jacobian(q)[:3] @ self.qd_ref
            p0, a0 = np.asarray(c_w, dtype=np.float64), self._a_cam
        else:
            p0, v0, a0 = self._catch.quintic.evaluate(t)
        quintic = Quintic.plan(
            t, t_c, p0, v0, a0, target, min_duration=self.cfg.quintic_min_duration
        )
        self._catch = _Catch(quintic=quintic, point=point, time=t_c, target=target)

    def _maybe_replan(self, t: float, q: Arr) -> None:
        """Re-plan from the current state whenever a new catch estimate arrives."""
        e, c = self._est, self._catch
        if e is None or c is None or e.catch_point is None or e.catch_time is None:
            return
        if not self._stable():
            return
        same = float(e.catch_time) == c.time and np.array_equal(
            np.asarray(e.catch_point, dtype=np.float64), c.point
        )
        if not same:
            self._plan_catch(t, q, first=False)

    # ---------------------------------------------------------------- command
    def _command(self, t: float, q: Arr | None) -> ControllerDiagnostics:
        """The phase's command; updates q_ref, qd_ref and the hand."""
        ph = self.phase
        if ph in (Phase.INTERCEPT, Phase.CATCH) and q is not None:
            return self._servo(t, q)
        if ph is Phase.RETURN and self._return is not None:
            p, v, _ = self._return.evaluate(t)
            if t >= self._return.t_f:
                p, v = self.home.copy(), np.zeros_like(v)  # exactly home, not a rounding of it
            self.q_ref = np.clip(p, self.lim.q_min, self.lim.q_max)
            self.qd_ref = v
            return ControllerDiagnostics()
        if ph is Phase.HOLD:
            self._hand_close = True
        self._stop_step()
        return ControllerDiagnostics()

    def _stop_step(self) -> None:
        """Decelerate to rest within the acceleration limits and integrate q_ref."""
        self.qd_ref = decelerate(self.qd_ref, self.lim, self.cfg.dt)
        if self.q_ref is not None:
            self.q_ref = np.clip(
                self.q_ref + self.qd_ref * self.cfg.dt, self.lim.q_min, self.lim.q_max
            )

    def _servo(self, t: float, q: Arr) -> ControllerDiagnostics:
        """INTERCEPT: Eq. (4a)-(4b); CATCH: Eq. (14)-(15) on the quintic; then Eq. (7)."""
        cfg = self.cfg
        r_wc, c_w = self.kin.camera_pose(q)
        r_wc, c_w = np.asarray(r_wc, dtype=np.float64), np.asarray(c_w, dtype=np.float64)
        ball = self._relative(t, r_wc, c_w)
        s = self._image_point(t, ball)
        plan_p = plan_v = target = None
        t_c: float | None = None
        if self.phase is Phase.INTERCEPT:
            guess = self._catch_guess()
            target = self._camera_target(*guess) if guess is not None else None
            if s is None:
                p_dot, w, gains = np.zeros(3), np.zeros(3), ibvs.VisualGains(0.0, 0.0, 0.0)
            else:
                rel = ball if ball is not None else ibvs.zero_ball(cfg.depth_prior)
                app = (
                    ibvs.approach_velocity(target, c_w, r_wc, s, cfg)
                    if target is not None
                    else None
                )
                p_dot, w, gains = ibvs.intercept_law(s, rel, cfg, app, compiled=True)
        else:
            self._maybe_replan(t, q)
            cat = self._catch
            if cat is None:
                p_dot = np.zeros(3)
            else:
                plan_p, plan_v, _ = cat.quintic.evaluate(t)
                p_dot = ibvs.partitioned_translation(plan_v, plan_p, c_w, r_wc, cfg)
                target, t_c = cat.target, self._slipped(cat)
                if t >= t_c - cfg.hand_close_time and self._confirm_left == 0:
                    self._hand_close = True  # (not before CATCH's free flight is confirmed)
            if s is None or ball is None or ball.z < cfg.min_depth:
                w, gains = np.zeros(3), ibvs.VisualGains(0.0, 0.0, 0.0)
            else:
                w, gains = ibvs.partitioned_rotation(s, ball, p_dot, cfg, compiled=True)
        v_c = np.concatenate([p_dot, w])
        q_ref_prev = self.q_ref if self.q_ref is not None else q
        j = self.kin.camera_jacobian(q)
        cmd = map_twist(
            v_c, r_wc, self.kin.camera_jacobian, q, q_ref_prev, self.qd_ref, self.lim, cfg, j=j
        )
        self.q_ref, self.qd_ref = cmd.q, cmd.qd
        self._track_camera_accel(j)
        return ControllerDiagnostics(
            image_error_px=gains.error_px,
            k_so=gains.k_so,
            tau_norm=gains.tau_norm,
            scale=cmd.scale,
            saturated=cmd.saturated,
            manipulability=cmd.manipulability,
            sigma_min=cmd.sigma_min,
            v_c=v_c,
            plan_p=plan_p,
            plan_v=plan_v,
            camera_target=target,
            catch_time=t_c,
        )

    def _track_camera_accel(self, j: Arr) -> None:
        """Low-pass estimate of the commanded camera acceleration (for the quintic start).

        j: the camera Jacobian at the step's joint state.
        """
        v = j[:3] @ self.qd_ref
        if self._v_cam_prev is not None:
            raw = (v - self._v_cam_prev) / self.cfg.dt
            self._a_cam = self._a_cam + 0.2 * (raw - self._a_cam)
        self._v_cam_prev = v

    def _output(self, t: float, valid: bool, diag: ControllerDiagnostics) -> ControllerOutput:
        """Pack the references (copies, so callers cannot change the core's state)."""
        q_ref = self.q_ref.copy() if self.q_ref is not None else self.home.copy()
        return ControllerOutput(
            t=t,
            q_ref=q_ref,
            qd_ref=self.qd_ref.copy(),
            hand_close=self._hand_close,
            phase=self.phase,
            valid=valid,
            diag=diag,
        )
