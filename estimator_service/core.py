"""The estimator's pure core: rays in, trajectory, catch point and stability out (paper 4.1-4.2).

``TrajectoryEstimator.add(obs)`` re-solves the fit at every new sample (the paper's Eq. (11)
solved again, or the warm-started "best" fit) and returns an :class:`EstimateResult`; degenerate
input never raises, it gives ``valid=False`` with the reason. The catch point is the crossing
of the estimated trajectory with the goal plane (closed form for the parabola, root finding on
the drag ODE). ``prior_estimate`` is Appendix B's prior (the controller's own
:func:`controller_service.ibvs.ball_relative` turns it into the camera frame).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace

import numpy as np
import numpy.typing as npt

from estimator_service.config import EstimatorConfig
from estimator_service.fitter import BestFitter, RayFit
from estimator_service.free_flight import consistent, find_start
from estimator_service.paper import fit_paper
from estimator_service.ray_fit import ray_residuals
from estimator_service.rays import Observation, RayBuffer
from services.ballistics import (
    estimate_state,
    inverse_steps,
    perturbed_batch,
    plane_distance,
    rk4_nodes,
    rk4_single,
    rk4_to_plane,
    vacuum_positions,
    warm_up,
)
from services.world import WorldConfig

FloatArray = npt.NDArray[np.float64]

_NAN3 = np.full(3, np.nan)
_EYE3 = np.eye(3)  # read-only: shared by every update
_EYE3.flags.writeable = False


@dataclass(frozen=True)
class EstimateResult:
    """One estimate: the ball's state at ``t_ref`` and where/when it crosses the goal plane.

    All vectors in the world frame. When ``valid`` is False, ``reason`` says why; the numbers
    may still be filled (e.g. a fit whose catch point is too uncertain, or the prior).
    """

    valid: bool
    reason: str
    method: str  # "paper" | "best" | "prior"
    t_ref: float  # [s]
    p0: FloatArray  # [m] (3,) position at t_ref
    v0: FloatArray  # [m/s] (3,) velocity at t_ref
    drag_k: float  # [1/m] 0 for the drag-free model
    gravity: FloatArray  # [m/s^2] (3,)
    cov: FloatArray  # (6, 6) covariance of [p0; v0]
    residual_rms: float  # [-] normalised image units
    n_samples: int
    catch_point: FloatArray  # [m] (3,)
    catch_time: float  # [s]
    catch_cov: FloatArray  # [m^2] (3, 3)
    catch_time_std: float  # [s]
    stable_paper: bool  # successive catch points within stable_tol_m (paper 4.2)
    stable_cov: bool  # catch-point standard deviation below stable_max_std_m
    # [1/s] (3,) Magnus term w of a = g - k |v| v + w x v (zeros: none)
    spin: FloatArray = field(default_factory=lambda: np.zeros(3))
    # the fit's samples are the ball's free flight (estimator_service.free_flight): one
    # consistent arc, spanning free_flight_min_span_s or seen to leave the glove
    free_flight: bool = False
    t_free: float = math.nan  # [s] exposure of the first sample of the free flight in use

    def predict(self, t: float) -> tuple[FloatArray, FloatArray]:
        """Ball position [m] and velocity [m/s] at time t from this estimate's model.

        :func:`services.ballistics.estimate_state`, as every consumer of the published
        estimate propagates it (gravity, drag and spin).
        """
        return estimate_state(self, t)


@dataclass(frozen=True)
class Crossing:
    """Crossing of the goal plane: time (relative to t_ref), point and d(point, tau)/d(state)."""

    ok: bool
    tau: float  # [s] relative to t_ref
    point: FloatArray  # [m] (3,)
    velocity: FloatArray  # [m/s] (3,)
    jac_p: FloatArray  # (3, 6 + ...) d p(tau) / d [p0, v0 (, k) (, w)] at fixed tau


def _no_crossing() -> Crossing:
    return Crossing(False, math.nan, _NAN3, _NAN3, np.full((3, 6), np.nan))


def _vacuum_tau(
    x: FloatArray, g: FloatArray, point: FloatArray, normal: FloatArray
) -> tuple[bool, float]:
    """(crosses, tau [s]) of :func:`vacuum_crossing` alone."""
    a = float(normal @ g)
    b = float(normal @ x[3:])
    c = plane_distance(x[:3], point, normal)
    disc = b * b - 2.0 * a * c
    if disc < 0.0:
        return False, math.nan
    sq = math.sqrt(disc)
    den = -b + sq
    if abs(den) > 1e-12 * (abs(b) + 1.0):
        return True, 2.0 * c / den
    if a != 0.0:
        return True, (-b - sq) / a
    return False, math.nan  # moving away from (or along) the plane, no gravity along n


def vacuum_crossing(
    x: FloatArray, g: FloatArray, point: FloatArray, normal: FloatArray
) -> Crossing:
    """Closed-form crossing of the parabola (9) with the plane n . (p - point) = 0.

    f(tau) = n.g tau^2 / 2 + n.v0 tau + n.(p0 - point); the crossing towards -n is the root with
    f' = -sqrt(D) < 0: tau = (-b - sqrt(D)) / a = 2 c / (-b + sqrt(D)) (D = b^2 - 2 a c), the
    second form being stable for a -> 0.
    """
    ok, tau = _vacuum_tau(x, g, point, normal)
    if not ok:
        return _no_crossing()
    p = x[:3] + x[3:] * tau + 0.5 * g * tau * tau
    jac = np.hstack((_EYE3, tau * _EYE3))
    return Crossing(True, tau, p, x[3:] + g * tau, jac)


def _hermite_root(step: float, fs: float, fn: float, ds: float, dn: float) -> float:
    """Root in [0, step] of the cubic Hermite through (0, fs, ds) and (step, fn, dn).

    fs >= 0 > fn (a bracket); Newton on the cubic from the linear interpolation, kept in the
    bracket (the linear root when the cubic is not monotonic enough).
    """
    lin = step * fs / (fs - fn)
    t = lin
    for _ in range(4):
        u = t / step
        u2 = u * u
        u3 = u2 * u
        f = ((2 * u3 - 3 * u2 + 1) * fs + (u3 - 2 * u2 + u) * step * ds
             + (-2 * u3 + 3 * u2) * fn + (u3 - u2) * step * dn)
        d = ((6 * u2 - 6 * u) * (fs - fn) / step + (3 * u2 - 4 * u + 1) * ds
             + (3 * u2 - 2 * u) * dn)
        if not d < 0.0:
            return lin
        t_new = t - f / d
        if not 0.0 <= t_new <= step:
            return lin
        if abs(t_new - t) < 1e-12 * step:
            return t_new
        t = t_new
    return t


def drag_crossing(
    x: FloatArray,
    k: float,
    g: FloatArray,
    point: FloatArray,
    normal: FloatArray,
    horizon: float,
    h: float,
    with_k: bool = False,
    w: FloatArray | None = None,
    with_w: bool = False,
) -> Crossing:
    """Crossing of the drag (and spin) trajectory with the goal plane, towards -normal.

    The model is a = g - k |v| v (+ w x v). The trajectory is integrated (RK4, step h) from
    the state's time forwards (or backwards if the ball is already past the plane) until the
    signed distance changes sign; the root is started at the root of the cubic Hermite
    between the bracketing nodes and refined by Newton on single RK4 steps from the earlier
    node (the nominal trajectory first, then the whole batch: the Hermite start is within
    the interpolation error, about 1e-4 m at h = 0.1 s for the strongest drag, so one Newton
    step brings the time to 1e-9 s). The sensitivity of the position is from finite
    differences of a batch of perturbed trajectories (columns [p0, v0 (, k) (, w)]).
    """
    P0, V0, ks, W = perturbed_batch(x, k, w, with_k, with_w)
    f0 = plane_distance(x[:3], point, normal)
    forward = f0 >= 0.0
    vac_ok, tau_vac = _vacuum_tau(x, g, point, normal)  # the drag-free time: the first grid
    spans = [horizon]
    if forward and vac_ok and 0.0 < tau_vac < horizon:
        spans = [min(horizon, 1.3 * tau_vac + 0.1), horizon]
    for span in spans:  # each grid only up to the node past the plane
        dt, PP, VV, f = rk4_to_plane(P0, V0, ks, g, span if forward else -span, h, W, point,
                                     normal)
        f[0] = f0
        if forward:
            idx = np.nonzero((f[:-1] >= 0.0) & (f[1:] < 0.0))[0]
            start = int(idx[0]) if idx.size else -1
        else:
            idx = np.nonzero((f[1:] >= 0.0) & (f[:-1] < 0.0))[0]
            start = int(idx[0]) + 1 if idx.size else -1
        if start >= 0:
            break
    else:
        return _no_crossing()
    nxt = start + 1 if forward else start - 1
    step = abs(dt)
    fs, fn = float(f[start]), float(f[nxt])
    Ps, Vs = PP[start], VV[start]
    delta = _hermite_root(step, fs, fn, float(normal @ Vs[0]), float(normal @ VV[nxt, 0]))
    w1 = None if W is None else W[0]
    p = v = _NAN3
    Pd = Ps
    for rows in (1, Ps.shape[0]):  # Newton: the nominal, then every row (the sensitivities)
        if delta == 0.0:
            Pd, Vd = Ps[:rows], Vs[:rows]
            p, v = Pd[0], Vd[0]
        elif rows == 1:  # one RK4 step of the nominal, in floats
            xs = rk4_single(np.concatenate((Ps[0], Vs[0])), float(ks[0, 0]), g, delta,
                            step + 1.0, w1)
            p, v = np.array(xs[:3]), np.array(xs[3:])
        else:
            _, Pg, Vg = rk4_nodes(Ps, Vs, ks, g, delta, step + 1.0, W)
            Pd, Vd = Pg[-1], Vg[-1]
            p, v = Pd[0], Vd[0]
        vn = float(normal @ v)
        if not vn < 0.0:
            return _no_crossing()
        delta -= plane_distance(p, point, normal) / vn
    jac = np.empty((3, 6 + int(with_k) + 3 * int(with_w)))
    jac[:, :3] = _EYE3
    jac[:, 3:] = (Pd[1:] - Pd[0]).T * inverse_steps(with_k, with_w)
    return Crossing(True, start * dt + delta, p, v, jac)


def crossing_covariance(
    cr: Crossing, normal: FloatArray, cov: FloatArray, accel_sigma: float = 0.0
) -> tuple[FloatArray, float]:
    """Covariance of the catch point (3, 3) and std of the catch time [s], by propagation.

    With tau* defined by n . (p(tau*) - point) = 0: d tau* = -n^T dp / (n . v) and
    d p_c = (I - v n^T / (n . v)) dp, where dp = jac_p d[p0, v0 (, k) (, w)]; ``cov`` is the
    covariance of the parameters of jac_p's columns (its leading block when it has more).

    ``accel_sigma`` [m/s^2]: the model's error, an unmodelled constant acceleration of that
    standard deviation per axis from t_ref to the crossing (spin that decays, drag that is not
    the model's): dp gains sigma_a tau^2 / 2 per axis, independent of the fit.
    """
    vn = float(normal @ cr.velocity)
    proj = _EYE3 - np.outer(cr.velocity, normal) / vn
    npar = cr.jac_p.shape[1]
    Jp = cr.jac_p
    C = cov[:npar, :npar]
    Jc = proj @ Jp
    Jt = -(normal @ Jp) / vn
    cov_c = Jc @ C @ Jc.T
    var_t = float(Jt @ C @ Jt)
    if accel_sigma > 0.0:
        s2 = (0.5 * accel_sigma * cr.tau * cr.tau) ** 2  # [m^2] per axis
        cov_c = cov_c + s2 * (proj @ proj.T)
        var_t += s2 / (vn * vn)
    return np.asarray(0.5 * (cov_c + cov_c.T), np.float64), math.sqrt(max(var_t, 0.0))


def _invalid(reason: str, method: str, n: int, g: FloatArray) -> EstimateResult:
    return EstimateResult(
        valid=False,
        reason=reason,
        method=method,
        t_ref=math.nan,
        p0=_NAN3,
        v0=_NAN3,
        drag_k=math.nan,
        gravity=g,
        cov=np.full((6, 6), np.nan),
        residual_rms=math.nan,
        n_samples=n,
        catch_point=_NAN3,
        catch_time=math.nan,
        catch_cov=np.full((3, 3), np.nan),
        catch_time_std=math.nan,
        stable_paper=False,
        stable_cov=False,
    )


def _is_rotation(R: FloatArray) -> bool:
    if float(np.max(np.abs(R.T @ R - _EYE3))) > 1e-6:
        return False
    x, y, z = R[:, 0], R[:, 1], R[:, 2]
    det = (
        x[0] * (y[1] * z[2] - y[2] * z[1])
        - x[1] * (y[0] * z[2] - y[2] * z[0])
        + x[2] * (y[0] * z[1] - y[1] * z[0])
    )
    return bool(det > 0.0)


class TrajectoryEstimator:
    """Accumulates the rays of one throw and re-solves the trajectory at every new sample."""

    def __init__(self, cfg: EstimatorConfig | None = None, *, world: WorldConfig) -> None:
        """Build an estimator for ``cfg.method`` ("paper" or "best") in ``world``."""
        self.cfg = cfg if cfg is not None else EstimatorConfig()
        self.world = world
        self._g = self.world.g
        self._normal = self.world.goal.unit_normal
        self._point = np.asarray(self.world.goal.point, np.float64)
        self._buf = RayBuffer(self.cfg.max_samples)
        self._fitter = BestFitter(self.cfg, self.world)
        if self.cfg.method == "best":
            warm_up()  # the compiled RK4: at the start, not in the first update
        self._c_first = _NAN3
        self._baseline = 0.0
        self._last_catch: FloatArray | None = None
        self._streak = 0
        self._t_release: float | None = None
        self._since_search = 0  # updates since the last free-flight search
        self._separated = False  # the vision service saw the ball leave the glove
        self._t_consistent: float | None = None  # [s] newest sample of a consistent fit
        self.n_dropped = 0  # samples found glove-bound and dropped, this throw

    def set_release_time(self, t_release: float | None) -> None:
        """The release time of this throw if known (the prior's epoch; default: first sample)."""
        self._t_release = t_release

    def set_separated(self, flag: bool) -> None:
        """The vision service saw the ball leave the glove (it confirmed the release)."""
        self._separated = flag

    @property
    def t_consistent(self) -> float | None:
        """[s] newest sample of the last consistent fit of this throw (None: none yet)."""
        return self._t_consistent

    @property
    def n_samples(self) -> int:
        """Number of rays of the current throw."""
        return self._buf.n

    def reset(self) -> None:
        """Forget the current throw (call at every new throw)."""
        self._buf.clear()
        self._fitter.reset()
        self._c_first = _NAN3
        self._baseline = 0.0
        self._last_catch = None
        self._streak = 0
        self._t_release = None
        self._since_search = 0
        self._separated = False
        self._t_consistent = None
        self.n_dropped = 0

    def add(self, obs: Observation) -> EstimateResult:
        """Add one ray and return the estimate from all rays so far (never raises on bad data)."""
        method = self.cfg.method
        if not obs.is_finite():
            return _invalid("non-finite input", method, self._buf.n, self._g)
        R = np.asarray(obs.R, np.float64)
        if not _is_rotation(R):
            return _invalid("invalid rotation", method, self._buf.n, self._g)
        if self._buf.n and obs.t <= self._buf.t[-1]:
            return _invalid("out-of-order sample", method, self._buf.n, self._g)
        self._buf.append(obs)
        if self._buf.n == 1:
            self._c_first = np.asarray(obs.c, np.float64).copy()
        self._baseline = max(self._baseline, float(np.linalg.norm(obs.c - self._c_first)))
        with np.errstate(over="ignore", invalid="ignore", divide="ignore"):
            return self._with_stability(self._solve())

    # ------------------------------------------------------------------------------------
    def _solve(self) -> EstimateResult:
        cfg, buf, n = self.cfg, self._buf, self._buf.n
        t_ref = float(buf.t[-1])
        if cfg.method == "paper":
            if n < cfg.min_samples:
                return _invalid("too few samples", "paper", n, self._g)
            if self._baseline < cfg.min_baseline_m:
                return _invalid("no baseline", "paper", n, self._g)
            sol = fit_paper(buf.t, buf.c, buf.r, t_ref, cfg, self._g)
            if not sol.ok:
                return _invalid("rays nearly parallel", "paper", n, self._g)
            e, _ = ray_residuals(buf, vacuum_positions(sol.x, self._g, buf.t - t_ref))
            rms = float(np.sqrt(np.mean(e * e)))
            out = self._finish("paper", t_ref, sol.x, 0.0, None, sol.cov, (False, False), rms, n)
            # the paper's estimator has no free-flight search: its samples count as free
            # flight once the vision saw the ball leave the glove, or they span long enough
            t0 = float(buf.t[0])
            free = self._free_span(t_ref - t0)
            return replace(out, free_flight=free, t_free=t0)
        if n < cfg.best_min_samples:
            return _invalid("too few samples", "best", n, self._g)
        fit = self._fitter.update(buf, self._t_release)
        self._since_search += 1
        if not consistent(fit, cfg) and self._since_search >= cfg.free_flight_search_every:
            fit = self._drop_glove_bound(fit)
            n = buf.n
            if n < cfg.best_min_samples:
                return _invalid("too few samples", "best", n, self._g)
        if not fit.ok:
            return _invalid(fit.reason, "best", n, self._g)
        k = fit.k if cfg.drag != "off" else 0.0
        w = fit.w if fit.w_cols else None
        cols = (fit.k_col, fit.w_cols)
        out = self._finish("best", t_ref, fit.x, k, w, fit.cov_full, cols, fit.rms, n)
        self._fitter.mark_unreliable(not out.valid)
        return self._free_flight(out, fit)

    def _drop_glove_bound(self, fit: RayFit) -> RayFit:
        """Search the samples for the free flight; drop a glove-bound prefix and re-fit.

        Returns the fit to use (``fit`` itself when nothing is dropped).
        """
        cfg, buf = self.cfg, self._buf
        self._since_search = 0
        if buf.n < cfg.free_flight_min_samples + 2:
            return fit
        found = find_start(buf, cfg, self.world)
        if found is None or found.start == 0:
            return fit
        buf.drop_first(found.start)
        self.n_dropped += found.start
        self._fitter.reset()
        self._last_catch = None  # the stability test starts again on the free flight
        self._streak = 0
        self._c_first = buf.c[0].copy()
        self._baseline = float(np.max(np.linalg.norm(buf.c - self._c_first, axis=1)))
        if buf.n < cfg.best_min_samples:
            return fit
        return self._fitter.update(buf, self._t_release)

    def _free_span(self, span: float) -> bool:
        """Samples spanning ``span`` [s] are enough: a shorter span once seen to separate."""
        cfg = self.cfg
        if self._separated:
            return span >= cfg.free_flight_min_span_separated_s
        return span >= cfg.free_flight_min_span_s

    def _free_flight(self, out: EstimateResult, fit: RayFit) -> EstimateResult:
        """Mark an estimate whose samples are one consistent arc of the free flight."""
        cfg, buf = self.cfg, self._buf
        t0 = float(buf.t[0])
        if not consistent(fit, cfg):
            return replace(out, t_free=t0)
        self._t_consistent = float(buf.t[-1])
        span = float(buf.t[-1]) - t0
        free = self._free_span(span)
        if not free:
            return replace(out, t_free=t0)
        return replace(out, free_flight=True, t_free=t0)

    def _finish(
        self,
        method: str,
        t_ref: float,
        x: FloatArray,
        k: float,
        w: FloatArray | None,
        cov_full: FloatArray,
        cols: tuple[bool, bool],
        rms: float,
        n: int,
    ) -> EstimateResult:
        """The catch point and its covariance; ``cols``: (k, w) are columns of ``cov_full``."""
        cfg = self.cfg
        cov = cov_full[:6, :6]
        if k == 0.0 and w is None:
            cr = vacuum_crossing(x, self._g, self._point, self._normal)
        else:
            cr = drag_crossing(
                x,
                k,
                self._g,
                self._point,
                self._normal,
                cfg.max_horizon_s,
                cfg.rk4_step_s,
                with_k=cols[0],
                w=w,
                with_w=cols[1],
            )
        if not cr.ok or not np.isfinite(cov).all():
            reason = "never reaches the plane" if not cr.ok else "non-finite covariance"
            out = _invalid(reason, method, n, self._g)
            return replace(
                out, t_ref=t_ref, p0=x[:3], v0=x[3:], drag_k=k, cov=cov, residual_rms=rms
            )
        cov_c, t_std = crossing_covariance(cr, self._normal, cov_full,
                                           self._model_accel_sigma(x, k, w))
        std_max = math.sqrt(max(float(np.linalg.eigvalsh(cov_c)[-1]), 0.0))
        valid, reason = True, ""
        if method == "best" and not std_max <= cfg.best_max_catch_std_m:
            valid, reason = False, "catch point too uncertain"
        elif method == "best" and cfg.max_extrapolation_ratio > 0.0 and not (
            cr.tau <= cfg.max_extrapolation_ratio * (t_ref - float(self._buf.t[0]))
        ):  # the linearised covariance is not to be trusted that far beyond the samples
            valid, reason = False, "extrapolates too far"
        return EstimateResult(
            valid=valid,
            reason=reason,
            method=method,
            t_ref=t_ref,
            p0=x[:3].copy(),
            v0=x[3:].copy(),
            drag_k=k,
            gravity=self._g,
            cov=cov,
            residual_rms=rms,
            n_samples=n,
            catch_point=cr.point,
            catch_time=t_ref + cr.tau,
            catch_cov=cov_c,
            catch_time_std=t_std,
            stable_paper=False,
            stable_cov=valid and std_max < cfg.stable_max_std_m,
            spin=np.zeros(3) if w is None else np.array(w),
        )

    def _model_accel_sigma(self, x: FloatArray, k: float, w: FloatArray | None) -> float:
        """[m/s^2] the model's error per axis (config ``model_accel_*``), at the state x.

        model_accel_sigma_ms2 + model_accel_rel (k |v|^2 + |w x v|): a floor and a fraction of
        the modelled air forces (drag and Magnus) at t_ref.
        """
        cfg = self.cfg
        if cfg.method != "best" or cfg.model_accel_sigma_ms2 == cfg.model_accel_rel == 0.0:
            return 0.0
        vx, vy, vz = (float(c) for c in x[3:6])
        air = k * (vx * vx + vy * vy + vz * vz)  # [m/s^2] drag
        if w is not None:  # |w x v|, in floats (np.cross costs more than the rest)
            wx, wy, wz = (float(c) for c in w)
            air += math.sqrt((wy * vz - wz * vy) ** 2 + (wz * vx - wx * vz) ** 2
                             + (wx * vy - wy * vx) ** 2)
        return cfg.model_accel_sigma_ms2 + cfg.model_accel_rel * air

    def _with_stability(self, result: EstimateResult) -> EstimateResult:
        """Paper 4.2: stable when successive catch points move less than stable_tol_m."""
        if not result.valid:
            return result
        if (
            self._last_catch is not None
            and float(np.linalg.norm(result.catch_point - self._last_catch)) < self.cfg.stable_tol_m
        ):
            self._streak += 1
        else:
            self._streak = 0
        self._last_catch = result.catch_point
        if self._streak >= self.cfg.stable_consecutive:
            return replace(result, stable_paper=True)
        return result


def prior_estimate(t_release: float, cfg: EstimatorConfig | None = None, *,
                   world: WorldConfig) -> EstimateResult:
    """Appendix B's rough initial estimate before the first fit: the mean throw.

    The state at ``t_release`` is the world's prior (``WorldConfig.prior``: the mean release
    point and velocity of the standard campaign) with its per-axis spread as covariance.
    ``valid`` is False (reason "prior") so nothing catches on it, but every number is filled
    for the visual law (4).
    """
    cfg = cfg if cfg is not None else EstimatorConfig()
    pr = world.prior
    g = world.g
    x = np.concatenate((np.asarray(pr.release_pos), np.asarray(pr.release_vel)))
    k = world.ball.drag_k if cfg.drag != "off" else 0.0
    cov = np.diag([pr.pos_std_m**2] * 3 + [pr.vel_std**2] * 3)
    normal = world.goal.unit_normal
    point = np.asarray(world.goal.point, np.float64)
    if k == 0.0:
        cr = vacuum_crossing(x, g, point, normal)
    else:
        cr = drag_crossing(x, k, g, point, normal, cfg.max_horizon_s, cfg.rk4_step_s)
    if cr.ok:
        cov_c, t_std = crossing_covariance(cr, normal, cov)
        cp, ct = cr.point, t_release + cr.tau
    else:
        cov_c, t_std, cp, ct = np.full((3, 3), np.nan), math.nan, _NAN3, math.nan
    return EstimateResult(
        valid=False,
        reason="prior",
        method="prior",
        t_ref=t_release,
        p0=x[:3],
        v0=x[3:],
        drag_k=k,
        gravity=g,
        cov=cov,
        residual_rms=math.nan,
        n_samples=0,
        catch_point=cp,
        catch_time=ct,
        catch_cov=cov_c,
        catch_time_std=t_std,
        stable_paper=False,
        stable_cov=False,
    )

