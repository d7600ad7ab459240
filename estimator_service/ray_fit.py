"""The better estimator: ray-perpendicular, depth-normalised residuals and a drag-aware fit.

Residual of sample i for a predicted ball position p_i = p(t_i):

    e_i = U_i (p_i - c_i) / rho_i,    rho_i = d_i . (p_i - c_i)

where d_i is the unit ray direction and U_i (2, 3) an orthonormal basis perpendicular to it
(first row along the camera's x axis). U_i (p_i - c_i) are the components of the perpendicular
distance from p_i to the ray, and dividing by the depth rho_i turns them into (tangents of) the
angular, i.e. normalised-image, errors, which have the same noise for every sample. With rho_i
held at the current estimate, e_i is linear in [p0, v0] for the drag-free model (Eq. (9)), so
the first fit is a linear least squares (solved twice: unit depths, then depths from the first
solution). The drag-aware refinement (a = g - k |v| v, k known or estimated with a prior) is a
Gauss-Newton on the same residuals, with the trajectory from a fixed-step RK4 (the drag time
scale 1 / (k |v|) is about 5 s, so 50 ms steps are accurate to ~1e-9 m) interpolated at the
sample times by cubic Hermite, and the sensitivity to v0 (and k) by finite differences of a
batch of trajectories integrated together (dp/dp0 = I exactly: the ODE does not depend on p).
Outliers are gated: a sample whose residual exceeds ``outlier_gate_sigma`` times the noise
(the larger of the configured pixel noise and a robust MAD estimate) is left out.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
import numpy.typing as npt

from estimator_service.config import EstimatorConfig
from estimator_service.paper import LinearSolution, solve_weighted
from estimator_service.rays import RayBuffer

FloatArray = npt.NDArray[np.float64]
BoolArray = npt.NDArray[np.bool_]

_EPS_V = 1e-5  # [m/s] finite-difference step on v0
_EPS_K = 1e-6  # [1/m] finite-difference step on k
_MIN_DEPTH = 0.05  # [m] depths are clipped below this


# ---------------------------------------------------------------------------------------------
# trajectory models
# ---------------------------------------------------------------------------------------------
def vacuum_positions(x: FloatArray, g: FloatArray, tau: FloatArray) -> FloatArray:
    """Eq. (9): p(tau) = p0 + v0 tau + g tau^2 / 2 for x = [p0; v0], tau (n,) -> (n, 3)."""
    return np.asarray(x[:3] + tau[:, None] * x[3:] + (0.5 * tau * tau)[:, None] * g, np.float64)


def rk4_grid(
    P0: FloatArray, V0: FloatArray, k: FloatArray, g: FloatArray, tau_end: float, h: float
) -> tuple[float, FloatArray, FloatArray]:
    """Integrate a batch of drag trajectories on a uniform grid from 0 to ``tau_end``.

    Args:
        P0: initial positions (B, 3) [m].
        V0: initial velocities (B, 3) [m/s].
        k: drag constants (B, 1) [1/m].
        g: gravity (3,) [m/s^2].
        tau_end: end of the grid [s] (either sign).
        h: largest step [s].

    Returns:
        (step, P, V): the signed step [s] and positions, velocities at the m + 1 nodes,
        each (B, m + 1, 3).
    """
    m = max(1, math.ceil(abs(tau_end) / h - 1e-9))
    dt = tau_end / m if tau_end != 0.0 else h
    B = P0.shape[0]
    P = np.empty((B, m + 1, 3))
    V = np.empty((B, m + 1, 3))
    p, v = P0, V0
    P[:, 0], V[:, 0] = p, v
    half = 0.5 * dt
    for j in range(1, m + 1):
        a1 = g - k * np.sqrt(np.einsum("bi,bi->b", v, v))[:, None] * v
        v2 = v + half * a1
        a2 = g - k * np.sqrt(np.einsum("bi,bi->b", v2, v2))[:, None] * v2
        v3 = v + half * a2
        a3 = g - k * np.sqrt(np.einsum("bi,bi->b", v3, v3))[:, None] * v3
        v4 = v + dt * a3
        a4 = g - k * np.sqrt(np.einsum("bi,bi->b", v4, v4))[:, None] * v4
        p = p + (dt / 6.0) * (v + 2.0 * v2 + 2.0 * v3 + v4)
        v = v + (dt / 6.0) * (a1 + 2.0 * a2 + 2.0 * a3 + a4)
        P[:, j], V[:, j] = p, v
    return dt, P, V


def hermite(
    dt: float, P: FloatArray, V: FloatArray, tau: FloatArray
) -> tuple[FloatArray, FloatArray]:
    """Cubic Hermite interpolation of grid trajectories at times ``tau`` (within the grid).

    Args:
        dt: signed grid step [s].
        P: node positions (B, m + 1, 3).
        V: node velocities (B, m + 1, 3).
        tau: query times [s] (n,).

    Returns:
        Positions and velocities (B, n, 3).
    """
    m = P.shape[1] - 1
    s = tau / dt
    j = np.clip(np.floor(s).astype(np.int64), 0, m - 1)
    u = (s - j)[None, :, None]
    u2, u3 = u * u, u * u * u
    p = (
        (2 * u3 - 3 * u2 + 1) * P[:, j]
        + (u3 - 2 * u2 + u) * dt * V[:, j]
        + (-2 * u3 + 3 * u2) * P[:, j + 1]
        + (u3 - u2) * dt * V[:, j + 1]
    )
    v = (
        (6 * u2 - 6 * u) * P[:, j] / dt
        + (3 * u2 - 4 * u + 1) * V[:, j]
        + (-6 * u2 + 6 * u) * P[:, j + 1] / dt
        + (3 * u2 - 2 * u) * V[:, j + 1]
    )
    return np.asarray(p, np.float64), np.asarray(v, np.float64)


def _batch(x: FloatArray, k: float, with_k: bool) -> tuple[FloatArray, FloatArray, FloatArray]:
    """Nominal trajectory plus v0 (and k) perturbations, as one batch."""
    B = 5 if with_k else 4
    P0 = np.repeat(x[None, :3], B, axis=0)
    V0 = np.repeat(x[None, 3:], B, axis=0)
    V0[1:4] += _EPS_V * np.eye(3)
    ks = np.full((B, 1), k)
    if with_k:
        ks[4, 0] += _EPS_K
    return P0, V0, ks


def drag_positions(
    x: FloatArray, k: float, g: FloatArray, tau: FloatArray, h: float, with_k: bool
) -> tuple[FloatArray, FloatArray]:
    """Positions at ``tau`` (n,) of the drag trajectory with state x at tau = 0, and dp/dstate.

    Args:
        x: [p0; v0] at tau = 0.
        k: drag constant [1/m].
        g: gravity (3,).
        tau: sample times relative to the state's time [s], all <= 0 or all >= 0.
        h: RK4 step [s].
        with_k: also return dp/dk.

    Returns:
        P (n, 3) and J (n, 3, 6 or 7) = d p_i / d [p0, v0 (, k)].
    """
    P0, V0, ks = _batch(x, k, with_k)
    tau_end = float(tau[np.argmax(np.abs(tau))]) if tau.size else 0.0
    dt, PP, VV = rk4_grid(P0, V0, ks, g, tau_end, h)
    Pq, _ = hermite(dt, PP, VV, tau)
    n = tau.size
    J = np.zeros((n, 3, 7 if with_k else 6))
    J[:, :, :3] = np.eye(3)
    J[:, :, 3:6] = np.transpose((Pq[1:4] - Pq[0]) / _EPS_V, (1, 2, 0))
    if with_k:
        J[:, :, 6] = (Pq[4] - Pq[0]) / _EPS_K
    return Pq[0], J


def drag_state_at(x: FloatArray, k: float, g: FloatArray, tau: float, h: float) -> FloatArray:
    """The state [p; v] at tau of the drag trajectory with state x at 0 (RK4, steps <= h)."""
    _, P, V = rk4_grid(x[None, :3], x[None, 3:], np.array([[k]]), g, tau, h)
    return np.concatenate((P[0, -1], V[0, -1]))


PREDICT_STEP_S = 0.01  # [s] RK4 step of `ballistic_state` (what an estimate's predict uses)


def ballistic_state(
    p0: FloatArray, v0: FloatArray, k: float, g: FloatArray, tau: float,
    h: float = PREDICT_STEP_S,
) -> tuple[FloatArray, FloatArray]:
    """Ball position [m] and velocity [m/s] at tau [s] of the flight with (p0, v0) at 0.

    Eq. (9) when the drag constant k [1/m] is 0, else the drag model a = g - k |v| v (RK4,
    steps <= h): the model of a published estimate (``p0``, ``v0`` at ``t_ref``, ``drag_k``).
    """
    if k == 0.0:
        return p0 + v0 * tau + 0.5 * g * tau * tau, v0 + g * tau
    x = drag_state_at(np.concatenate((p0, v0)), k, g, tau, h)
    return x[:3], x[3:]


# ---------------------------------------------------------------------------------------------
# residuals
# ---------------------------------------------------------------------------------------------
def ray_residuals(buf: RayBuffer, P: FloatArray) -> tuple[FloatArray, FloatArray]:
    """Depth-normalised perpendicular residuals e (n, 2) and depths rho (n,) for positions P."""
    dp = P - buf.c
    rho = np.maximum(np.einsum("ni,ni->n", buf.d, dp), _MIN_DEPTH)
    e = np.einsum("nki,ni->nk", buf.U, dp) / rho[:, None]
    return e, rho


def robust_sigma(e: FloatArray, mask: BoolArray, floor: float) -> float:
    """Noise scale: the larger of ``floor`` and 1.4826 MAD of the inlier residual components."""
    vals = np.abs(e[mask]).ravel()
    if vals.size == 0:
        return floor
    return max(floor, 1.4826 * float(np.median(vals)))


def gate(e: FloatArray, sigma: float, gate_sigma: float) -> BoolArray:
    """Inlier mask: samples whose residual norm is within gate_sigma * sigma (0: all in)."""
    if gate_sigma <= 0.0:
        return np.ones(e.shape[0], dtype=bool)
    return np.asarray(np.sqrt(np.sum(e * e, axis=1)) <= gate_sigma * sigma, np.bool_)


def linear_ray_fit(
    buf: RayBuffer, t_ref: float, g: FloatArray, rho: FloatArray, mask: BoolArray, max_cond: float
) -> LinearSolution:
    """Weighted linear least squares of the drag-free model on the perpendicular residuals.

    Rows U_i [I, tau_i I] x / rho_i = U_i (c_i - g tau_i^2 / 2) / rho_i for the inliers.
    """
    tau = buf.t - t_ref
    U = buf.U[mask] / rho[mask, None, None]  # (m, 2, 3)
    tm = tau[mask]
    A = np.concatenate((U, U * tm[:, None, None]), axis=2).reshape(-1, 6)
    rhs = np.einsum("nki,ni->nk", U, buf.c[mask] - (0.5 * tm * tm)[:, None] * g).reshape(-1)
    return solve_weighted(A, rhs, np.ones(A.shape[0]), max_cond)


# ---------------------------------------------------------------------------------------------
# the fitter
# ---------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class RayFit:
    """Outcome of one update of the "best" fit."""

    ok: bool
    reason: str
    x: FloatArray  # (6,) [p0; v0] at t_ref
    k: float  # [1/m] drag constant used / estimated
    cov: FloatArray  # (6, 6) covariance of x
    k_var: float  # [1/m^2] variance of k (0 unless estimated)
    rms: float  # [-] residual rms over the inliers, normalised image units
    n_inliers: int
    cond: float


def _fail(reason: str, cond: float = math.inf) -> RayFit:
    return RayFit(
        False,
        reason,
        np.full(6, np.nan),
        math.nan,
        np.full((6, 6), np.nan),
        math.nan,
        math.nan,
        0,
        cond,
    )


@dataclass
class BestFitter:
    """Stateful (warm-started) ray fit; ``update`` after every new sample of the buffer.

    Cold start (first solve, or after a failure): the prior of Appendix B (the mean throw,
    released at ``t_release``, by default the first sample's time) propagated to t_ref and moved
    onto the newest ray at the prior's range, then ``gn_iterations_cold`` Gauss-Newton steps.
    (A linear fit with unit or frozen depths is not used to start: with a nearly static camera
    it is drawn to the degenerate trajectory through the camera centre, whose perpendicular
    distances are small; the angular residuals with the depth re-evaluated at every step are
    not.) Warm start: the previous solution propagated to the new t_ref, then
    ``gn_iterations_warm`` steps, more (up to the cold count) while the step is large compared
    with the state's standard deviation.
    """

    cfg: EstimatorConfig
    _x: FloatArray | None = None
    _k: float = 0.0
    _t_ref: float = 0.0
    _mask: BoolArray = field(default_factory=lambda: np.ones(0, dtype=bool))
    _last_e: FloatArray = field(default_factory=lambda: np.zeros((0, 2)))  # last residuals
    _last_step_big: bool = False
    _unreliable: bool = False  # the last solution was judged unusable by the caller

    def reset(self) -> None:
        """Forget the warm start and the outlier flags."""
        self._x = None
        self._mask = np.ones(0, dtype=bool)
        self._unreliable = False

    def mark_unreliable(self, flag: bool) -> None:
        """Tell the fitter whether its last solution was usable (e.g. catch point uncertain).

        While it is not, every update also re-starts from the prior and keeps the solution
        with the smaller residual, so a warm start cannot stay in a wrong basin.
        """
        self._unreliable = flag

    def _drag_on(self) -> bool:
        return self.cfg.drag != "off"

    def _grow_mask(self, n: int) -> BoolArray:
        if self._mask.size > n:  # oldest samples were dropped from the buffer
            self._mask = self._mask[self._mask.size - n :]
        if self._mask.size < n:
            self._mask = np.concatenate((self._mask, np.ones(n - self._mask.size, dtype=bool)))
        return self._mask

    def update(self, buf: RayBuffer, t_release: float | None = None) -> RayFit:
        """Re-fit all buffered rays with the state at the newest sample's time.

        Args:
            buf: the rays of the throw.
            t_release: release time for the cold-start prior [s] (default: first sample).
        """
        cfg = self.cfg
        g = np.asarray(cfg.gravity, np.float64)
        t_ref = float(buf.t[-1])
        mask = self._grow_mask(buf.n)
        if int(mask.sum()) < 4:
            mask[:] = True
        x0 = self._warm_start(t_ref, g)
        fit: RayFit | None = None
        if x0 is not None:
            fit = self._iterate(buf, t_ref, g, x0, mask, cfg.gn_iterations_warm)
            extra = cfg.gn_iterations_cold - cfg.gn_iterations_warm
            while fit.ok and self._last_step_big and extra > 0:
                fit = self._iterate(buf, t_ref, g, fit.x, mask, 1)
                extra -= 1
        if fit is None or not fit.ok or self._unreliable:
            # cold start from the prior; while the warm solution is unreliable both compete
            warm, warm_e = fit, self._last_e
            self._k = cfg.drag_k
            x0 = self._prior_start(
                buf, t_ref, g, float(buf.t[0]) if t_release is None else t_release
            )
            fit = self._iterate(buf, t_ref, g, x0, mask, cfg.gn_iterations_cold)
            if warm is not None and warm.ok and (not fit.ok or warm.rms <= fit.rms):
                fit, self._last_e = warm, warm_e
        if fit.ok:
            e_all = self._last_e
            sigma = robust_sigma(e_all, mask, cfg.sigma_norm)
            new_mask = gate(e_all, sigma, cfg.outlier_gate_sigma)
            if int(new_mask.sum()) >= max(4, mask.size // 2) and not np.array_equal(new_mask, mask):
                self._mask = new_mask
                fit = self._iterate(buf, t_ref, g, fit.x, new_mask, 1)
        if fit.ok:
            self._x, self._k, self._t_ref = fit.x, fit.k, t_ref
        else:
            self._x = None
        return fit

    def _warm_start(self, t_ref: float, g: FloatArray) -> FloatArray | None:
        if self._x is None:
            return None
        dt = t_ref - self._t_ref
        if self._drag_on():
            return drag_state_at(self._x, self._k, g, dt, self.cfg.rk4_step_s)
        x = self._x
        return np.concatenate((x[:3] + dt * x[3:] + 0.5 * dt * dt * g, x[3:] + dt * g))

    def _prior_start(
        self, buf: RayBuffer, t_ref: float, g: FloatArray, t_release: float
    ) -> FloatArray:
        """The mean throw at t_ref, moved onto the newest ray at the same range."""
        cfg = self.cfg
        x = np.concatenate((np.asarray(cfg.prior_release_pos), np.asarray(cfg.prior_release_vel)))
        dt = t_ref - t_release
        if dt != 0.0:
            x = drag_state_at(x, cfg.drag_k if self._drag_on() else 0.0, g, dt, cfg.rk4_step_s)
        c, d = buf.c[-1], buf.d[-1]
        rng = max(float(np.linalg.norm(x[:3] - c)), 0.5)
        return np.concatenate((c + rng * d, x[3:]))

    def _iterate(
        self,
        buf: RayBuffer,
        t_ref: float,
        g: FloatArray,
        x0: FloatArray,
        mask: BoolArray,
        iters: int,
    ) -> RayFit:
        """Gauss-Newton iterations (one linear solve each); covariance at the last Jacobian.

        Residuals e_i = U_i (p_i - c_i) / rho_i with rho_i = d_i . (p_i - c_i); their Jacobian
        (U_i - e_i d_i^T) dp_i / rho_i includes the depth's derivative. The covariance is
        s^2 (J^T J)^-1 with s^2 the residual variance, floored at the configured image noise.
        """
        cfg = self.cfg
        tau = buf.t - t_ref
        estimate_k = cfg.drag == "estimate"
        x = x0.copy()
        k = self._k if self._drag_on() else 0.0
        npar = 7 if estimate_k else 6
        cov = np.full((6, 6), np.nan)
        k_var = 0.0
        cond = math.inf
        for _ in range(iters):
            if self._drag_on():
                P, J3 = drag_positions(x, k, g, tau, cfg.rk4_step_s, estimate_k)
            else:
                P = vacuum_positions(x, g, tau)
                J3 = np.zeros((tau.size, 3, 6))
                J3[:, :, :3] = np.eye(3)
                J3[:, :, 3:] = np.eye(3)[None] * tau[:, None, None]
            dp = P - buf.c
            rho_raw = np.einsum("ni,ni->n", buf.d, dp)
            if float(np.min(rho_raw[mask])) < cfg.min_depth_m:
                return _fail("fit diverged (ball behind the camera)")
            rho = rho_raw
            e = np.einsum("nki,ni->nk", buf.U, dp) / rho[:, None]
            G = (buf.U - e[:, :, None] * buf.d[:, None, :]) / rho[:, None, None]  # (n, 2, 3)
            J = np.einsum("nki,nij->nkj", G, J3)  # (n, 2, npar)
            Jm = J[mask].reshape(-1, npar)
            em = e[mask].reshape(-1)
            if estimate_k:  # prior on k, in the residuals' noise units
                wk = cfg.sigma_norm / cfg.drag_k_prior_std
                Jm = np.vstack((Jm, np.eye(1, npar, 6) * wk))
                em = np.concatenate((em, [(k - cfg.drag_k) * wk]))
            scale = np.sqrt(np.einsum("ij,ij->j", Jm, Jm))
            if not np.all(np.isfinite(Jm)) or not np.all(scale > 0.0):
                return _fail("non-finite fit")
            Js = Jm / scale
            H = Js.T @ Js
            try:
                lam, Q = np.linalg.eigh(H)
            except np.linalg.LinAlgError:
                return _fail("rays nearly parallel")
            cond = math.sqrt(float(lam[-1] / lam[0])) if lam[0] > 0.0 else math.inf
            if not cond <= cfg.max_cond:
                return _fail("rays nearly parallel", cond)
            Hinv = (Q / lam) @ Q.T
            step_s = -(Hinv @ (Js.T @ em))
            step = step_s / scale
            x = x + step[:6]
            if not np.all(np.isfinite(x)) or float(np.max(np.abs(x))) > 1e4:
                return _fail("non-finite fit")
            if estimate_k:
                k = max(0.0, k + float(step[6]))
            res = em + Jm @ step  # linearised residuals after the step
            dof = max(res.size - npar, 1)
            s2 = max(float(res @ res) / dof, cfg.sigma_norm**2)
            cov_full = s2 * Hinv / np.outer(scale, scale)
            cov = cov_full[:6, :6]
            k_var = float(cov_full[6, 6]) if estimate_k else 0.0
            self._last_e = e + (J @ step).reshape(e.shape)
            self._last_step_big = float(step_s @ (H @ step_s)) / s2 > 1.0  # Mahalanobis^2 > 1
        if not np.all(np.isfinite(x)):
            return _fail("non-finite fit")
        r_in = self._last_e[mask]
        rms = float(np.sqrt(np.mean(r_in * r_in))) if r_in.size else math.nan
        return RayFit(True, "", x, k, cov, k_var, rms, int(mask.sum()), cond)
