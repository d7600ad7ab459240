"""The "best" fit: ray-perpendicular residuals (``ray_fit``), a start that cannot diverge.

The flight model (``propagate``): Eq. (9), or a = g - k |v| v with k known or estimated (the
configured k as a Gaussian prior), plus an optional Magnus term w x v. The residuals are in
units of the image noise, and

- **the start is data-driven**: the paper's linear ray solve, Eq. (10)-(11), on the samples at
  hand (in a goal frame whose x axis is the mean ray direction, so that the planes of Eq. (8)
  do not degenerate), and its depth-normalised refinement (rows U_i [I, tau_i I] x / rho_i);
  the one with the smaller cost starts ``scipy.optimize.least_squares`` (Levenberg-Marquardt),
  the other too when the first ends more than 3 sigma rms. Never a fixed throw: the prior of
  App. B is only law (4)'s estimate before the first fit;
- **the ball stays in front of the camera**: a barrier residual (d_min - rho_i)_+ /
  (d_min sigma) for every sample, so no accepted LM step puts a sample behind the camera
  (the step is accepted only when the cost falls), and a solution with one is refused;
- **a warm start** (the previous solution propagated to the new sample, Gauss-Newton steps)
  is kept only while it keeps fitting: its robust residual scale within
  ``warm_max_rms_growth`` of the previous one. The newest sample first passes an innovation
  gate (it has the most leverage on the state at t_ref). While the caller marks the estimate
  unusable and the warm solution fits poorly, the linear start competes every few updates;
- **spin** (``spin="auto"``): an F-test (score test: one linearised Gauss-Newton step with w
  free) switches the Magnus term on; until then w = 0 is a *considered* parameter: its
  prior enters the covariance, not the solution.

Outliers are gated: a sample whose residual exceeds ``outlier_gate_sigma`` times the noise
(the larger of the configured pixel noise and a robust MAD estimate) is left out.

Covariance: s^2 (J^T J)^-1 (priors and considered parameters included), with s^2 the
residual variance per degree of freedom in units of the configured noise, floored at 1, and
multiplied by (1 + r1) / (1 - r1), r1 the lag-1 autocorrelation of the residuals (clipped to
[0, 0.9]): white noise leaves it at about 1, a model that is short (spin not modelled, wrong
drag) leaves smooth, correlated residuals, and the factor is the long-run variance of such
errors relative to white noise.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import numpy.typing as npt
from scipy.optimize import least_squares
from scipy.special import fdtri  # the F quantile (scipy.stats.f.isf's, without its 0.8 s import)

from estimator_service.config import EstimatorConfig
from estimator_service.ray_fit import gate, linear_start, robust_sigma
from estimator_service.rays import RayBuffer
from services.ballistics import drag_state_at, model_positions, vacuum_positions
from services.world import WorldConfig

FloatArray = npt.NDArray[np.float64]
BoolArray = npt.NDArray[np.bool_]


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
    w: FloatArray = field(default_factory=lambda: np.zeros(3))  # [1/s] spin (Magnus) vector
    cov_full: FloatArray = field(default_factory=lambda: np.full((6, 6), np.nan))  # all params
    spin: bool = False  # the Magnus term is fitted (F-test passed)
    k_col: bool = False  # k is a column of cov_full (index 6)
    w_cols: bool = False  # w is in cov_full (last 3): fitted, or considered at w = 0
    cost: float = math.nan  # [-] sum of squared residuals, noise units (data, barrier, priors)
    rss: float = math.nan  # [-] data part of ``cost``
    dof: int = 0  # data residuals minus parameters


def _fail(reason: str, cond: float = math.inf) -> RayFit:
    nan6 = np.full((6, 6), np.nan)
    return RayFit(False, reason, np.full(6, np.nan), math.nan, nan6, math.nan, math.nan, 0, cond)


@dataclass(frozen=True)
class _Model:
    """The parameters: [p0, v0] always, then k (est_k), then w (w_cols).

    With ``w_cols`` and not ``spin`` w is held at 0 but kept as a *considered* parameter:
    its prior enters the covariance (the catch point's uncertainty allows for an undetected
    spin), not the solution.
    """

    drag: bool  # k > 0 in the model (known or estimated)
    est_k: bool
    spin: bool  # w fitted
    w_cols: bool  # w in the parameter vector (fitted or considered)

    @property
    def npar(self) -> int:
        return 6 + int(self.est_k) + 3 * int(self.w_cols)

    @property
    def free(self) -> npt.NDArray[np.int64]:
        """Indices of the fitted parameters."""
        n = 6 + int(self.est_k) + (3 if self.spin else 0)
        return np.arange(n)


class _Problem:
    """Residuals r(theta) in noise units and their Jacobian, for ``least_squares``.

    r = [e_i / sigma (inliers), barrier_i (inliers), radius_j (inliers with a usable apparent
    radius), (k - k_prior) / k_std, w / w_std].

    The apparent radius: with the ball's radius R and the sample's depth along its ray
    rho_j = d_j . (p(t_j) - c_j), the ball's image has the radius R / rho_j (normalised image
    units; f R / rho_j in pixels, the pinhole's small-angle form of f tan(asin(R / |p - c|)),
    within 0.1 % beyond 0.6 m for a 2 cm ball), so radius_j = (R / rho_j - r_j) / sigma_r,j
    with sigma_r,j = (radius_sigma_px + radius_rel_sigma r_j,px) / f: a depth measurement
    along the ray, which the rays alone see only through gravity and the camera's motion.
    """

    def __init__(
        self, buf: RayBuffer, t_ref: float, g: FloatArray, mask: BoolArray, model: _Model,
        k_fixed: float, cfg: EstimatorConfig, ball_radius: float = math.nan,
        rows: tuple[npt.NDArray[np.int64], FloatArray, FloatArray] | None = None,
    ) -> None:
        self.buf, self.tau, self.g, self.mask = buf, buf.t - t_ref, g, mask
        self.model, self.k_fixed, self.cfg = model, k_fixed, cfg
        self.sigma = cfg.sigma_norm
        self.all_in = bool(mask.all())
        self.Q = np.concatenate((buf.U, buf.d[:, None, :]), axis=1)  # (n, 3, 3) rows u1, u2, d
        self.n_in = int(mask.sum())
        self.dmin = max(cfg.min_depth_m, 1e-3)
        self.ball_radius = ball_radius  # [m]
        if rows is None:  # (the fitter passes its cached rows for this buffer and mask)
            rows = radius_rows(buf.radius, mask, cfg, ball_radius) if buf.has_radius else _NO_ROWS
        self.r_idx, self.r_meas, self.r_sig = rows
        # every sample's radius enters (the common case): views, not fancy-indexed copies
        self.r_all = self.r_idx.size == buf.n
        # the priors' rows of the Jacobian (constant): k, then w
        self._J_prior = _prior_rows(model.npar, model.est_k, model.w_cols,
                                    cfg.drag_k_prior_std, cfg.spin_prior_std)
        self._J3_vac: FloatArray | None = None
        self._key: bytes = b""
        self._r = np.zeros(0)
        self._J = np.zeros((0, 0))
        self.e = np.zeros((0, 2))
        self.rho = np.zeros(0)

    def split(self, theta: FloatArray) -> tuple[FloatArray, float, FloatArray | None]:
        """(x, k, w) of a parameter vector."""
        m = self.model
        k = float(theta[6]) if m.est_k else (self.k_fixed if m.drag else 0.0)
        w = theta[6 + int(m.est_k) :][:3] if m.w_cols else None
        return theta[:6], k, w

    def _eval(self, theta: FloatArray) -> None:
        key = theta.tobytes()
        if key == self._key:
            return
        m, cfg, buf, mask = self.model, self.cfg, self.buf, self.mask
        x, k, w = self.split(theta)
        if m.drag or m.w_cols:
            P, J3 = model_positions(
                x, k, w, self.g, self.tau, cfg.rk4_step_s, m.est_k, m.w_cols
            )
        else:
            P = vacuum_positions(x, self.g, self.tau)
            if self._J3_vac is None:  # Eq. (9)'s d p / d [p0, v0] = [I, tau I]: constant
                J3 = np.zeros((self.tau.size, 3, 6))
                J3[:, :, :3] = np.eye(3)
                J3[:, :, 3:] = np.eye(3)[None] * self.tau[:, None, None]
                self._J3_vac = J3
            J3 = self._J3_vac
        dmin = self.dmin
        dp = P - buf.c
        q = np.matmul(self.Q, dp[:, :, None])[:, :, 0]  # (n, 3): U dp, then d . dp
        rho_raw = q[:, 2]
        front = rho_raw >= dmin
        all_front = bool(front.all())
        rho = rho_raw if all_front else np.where(front, rho_raw, dmin)
        e = q[:, :2] / rho[:, None]
        ef = e if all_front else e * front[:, None]
        G = (buf.U - ef[:, :, None] * buf.d[:, None, :]) / rho[:, None, None]
        Je = np.matmul(G, J3)  # (n, 2, npar)
        if not self.all_in:
            Je = Je[mask]
        n_in, npar = self.n_in, m.npar
        nd = 2 * n_in
        # rows: the data (2 per inlier), the barrier (1 per inlier), the priors
        n_rad = self.r_idx.size
        r = np.empty(3 * n_in + n_rad + self._J_prior.shape[0])
        J = np.empty((r.size, npar))
        np.divide(Je.reshape(-1, npar), self.sigma, out=J[:nd])
        np.divide((e if self.all_in else e[mask]).reshape(-1), self.sigma, out=r[:nd])
        if all_front:
            r[nd : nd + n_in] = 0.0
            J[nd : nd + n_in] = 0.0
        else:  # the barrier and its gradient, where a sample is behind
            r[nd : nd + n_in] = np.where(front, 0.0, dmin - rho_raw)[mask] / (dmin * self.sigma)
            behind = (~front[mask])[:, None] / (dmin * self.sigma)
            J[nd : nd + n_in] = -np.einsum("ni,nij->nj", buf.d, J3)[mask] * behind
        tail = nd + n_in
        if n_rad:  # the apparent radius: (R / rho - r) / sigma_r, d/dtheta = -R / rho^2 drho
            if self.r_all:
                rr, d_r, J3_r = rho, buf.d, J3
            else:
                ir = self.r_idx
                rr, d_r, J3_r = rho[ir], buf.d[ir], J3[ir]
            r[tail : tail + n_rad] = (self.ball_radius / rr - self.r_meas) / self.r_sig
            drho = np.einsum("ni,nij->nj", d_r, J3_r)
            J[tail : tail + n_rad] = drho * (-self.ball_radius / (rr * rr) / self.r_sig)[:, None]
            tail += n_rad
        n_prior_start = tail
        if m.est_k:
            r[tail] = (k - self.k_fixed) / cfg.drag_k_prior_std
            tail += 1
        if m.w_cols and w is not None:
            r[tail : tail + 3] = w / cfg.spin_prior_std
        J[n_prior_start:] = self._J_prior
        self._r, self._J = r, J
        self.e, self.rho = e, rho_raw
        self._key = key

    def fun(self, theta: FloatArray) -> FloatArray:
        """The residual vector."""
        self._eval(theta)
        return self._r

    def jac(self, theta: FloatArray) -> FloatArray:
        """Its Jacobian (all parameters, considered ones included)."""
        self._eval(theta)
        return self._J

    def n_data(self) -> int:
        """Number of data residuals (two per inlier)."""
        return 2 * self.n_in


@functools.cache
def _prior_rows(npar: int, est_k: bool, w_cols: bool, k_std: float, w_std: float) -> FloatArray:
    """The priors' rows of :class:`_Problem`'s Jacobian (k, then w), read-only: constant."""
    rows = []
    if est_k:
        rows.append(np.eye(1, npar, 6) / k_std)
    if w_cols:
        rows.append(np.eye(npar)[6 + int(est_k) :] / w_std)
    out = np.vstack(rows) if rows else np.zeros((0, npar))
    out.flags.writeable = False
    return out


_NO_ROWS: tuple[npt.NDArray[np.int64], FloatArray, FloatArray] = (
    np.zeros(0, np.int64), np.zeros(0), np.zeros(0))


def radius_rows(
    radius: FloatArray, mask: BoolArray, cfg: EstimatorConfig, ball_radius: float
) -> tuple[npt.NDArray[np.int64], FloatArray, FloatArray]:
    """The samples whose apparent radius enters the fit, their radii and noise [-].

    Used where measured (finite), at least ``radius_min_px``, on an inlier of the ray fit,
    with ``use_radius`` and a known ball radius. The detector's measured bias
    r_meas = r + radius_bias_px + radius_bias_rel r is taken off, r = (r_meas -
    radius_bias_px) / (1 + radius_bias_rel); the noise model: sigma_r = radius_sigma_px +
    radius_rel_sigma r_px, in normalised image units.
    """
    if not (cfg.use_radius and math.isfinite(ball_radius) and ball_radius > 0.0):
        return _NO_ROWS
    f = cfg.focal_px
    use = radius >= cfg.radius_min_px / f  # NaN (not measured): False
    if not use.any():
        return _NO_ROWS
    idx = np.nonzero(use & mask)[0]
    meas = (radius[idx] - cfg.radius_bias_px / f) / (1.0 + cfg.radius_bias_rel)
    return idx, meas, (cfg.radius_sigma_px + cfg.radius_rel_sigma * meas * f) / f


def radius_start(
    buf: RayBuffer, t_ref: float, g: FloatArray, mask: BoolArray, cfg: EstimatorConfig,
    ball_radius: float,
) -> FloatArray | None:
    """A drag-free start [p0; v0] at t_ref from the rays and the depths of the apparent radius.

    Linear weighted least squares on Eq. (9): per inlier the two ray rows
    U_i (p(tau_i) - c_i) / (rho_i sigma) = 0, and where the radius is usable the depth row
    (d_i . (p(tau_i) - c_i) - rho_i) / sigma_rho,i = 0 with rho_i = R / r_i and
    sigma_rho,i = rho_i sigma_r,i / r_i; the depths of samples without one are interpolated.
    None when fewer than 4 samples carry a radius or the system is degenerate.
    """
    if not buf.has_radius:
        return None
    idx, meas, sig = radius_rows(buf.radius, mask, cfg, ball_radius)
    if idx.size < 4:
        return None
    tau = buf.t - t_ref
    depth = ball_radius / meas  # [m]
    rho = np.interp(tau, tau[idx], depth)  # [m] every sample's depth, for the ray rows' scale
    m = np.nonzero(mask)[0]
    gt = 0.5 * g[None, :] * (tau * tau)[:, None]  # [m] (n, 3)
    phi = np.concatenate((np.broadcast_to(np.eye(3), (tau.size, 3, 3)),
                          np.eye(3)[None] * tau[:, None, None]), axis=2)  # (n, 3, 6)
    w_ray = 1.0 / (rho[m] * cfg.sigma_norm)
    A_ray = np.matmul(buf.U[m], phi[m]) * w_ray[:, None, None]
    b_ray = np.einsum("nij,nj->ni", buf.U[m], buf.c[m] - gt[m]) * w_ray[:, None]
    w_d = meas / (depth * sig)  # 1 / sigma_rho
    A_d = np.einsum("ni,nij->nj", buf.d[idx], phi[idx]) * w_d[:, None]
    b_d = (depth + np.einsum("ni,ni->n", buf.d[idx], buf.c[idx] - gt[idx])) * w_d
    A = np.vstack((A_ray.reshape(-1, 6), A_d))
    b = np.concatenate((b_ray.reshape(-1), b_d))
    scale = np.sqrt(np.einsum("ij,ij->j", A, A))
    if not np.all(np.isfinite(A)) or not np.all(scale > 0.0):
        return None
    sol, _, rank, sv = np.linalg.lstsq(A / scale, b, rcond=None)
    if rank < 6 or not sv[0] <= cfg.max_cond * sv[-1]:
        return None
    x = np.asarray(sol / scale, np.float64)
    return x if np.all(np.isfinite(x)) else None


def _autocorr_factor(e: FloatArray) -> float:
    """(1 + r1) / (1 - r1) with r1 the lag-1 autocorrelation of the residuals, r1 in [0, 0.9]."""
    if e.shape[0] < 4:
        return 1.0
    num = float(np.sum(e[1:] * e[:-1]))
    den = float(np.sum(e * e))
    r1 = min(max(num / den if den > 0.0 else 0.0, 0.0), 0.9)
    return (1.0 + r1) / (1.0 - r1)


@dataclass
class BestFitter:
    """Stateful ray fit; ``update`` after every new sample of the buffer (see the module doc)."""

    cfg: EstimatorConfig
    world: WorldConfig = field(default_factory=WorldConfig)
    _theta: FloatArray | None = None  # the previous good solution (all parameters)
    _model: _Model | None = None
    _k: float = 0.0
    _t_ref: float = 0.0
    _prev_rms_sig: float = 1.0  # [-] the previous solution's residual rms, noise units
    _mask: BoolArray = field(default_factory=lambda: np.ones(0, dtype=bool))
    _last_e: FloatArray = field(default_factory=lambda: np.zeros((0, 2)))  # last residuals
    _spin_on: bool = False  # the F-test switched the Magnus term on for this throw
    _since_spin_test: int = 0
    _since_cold: int = 0  # updates since the last linear start
    _cov_prev: FloatArray = field(default_factory=lambda: np.full((6, 6), np.nan))
    _scale: float = 1.0  # cache of _robust_scale, for fit number _scale_of
    _scale_of: int = -1
    _n_finished: int = 0  # fits finished (their residuals are _last_e)
    _unreliable: bool = False  # the last solution was judged unusable by the caller
    _rows_key: tuple[Any, ...] = ()  # the buffer and mask of the cached radius rows
    _rows: tuple[npt.NDArray[np.int64], FloatArray, FloatArray] = (
        np.zeros(0, np.int64), np.zeros(0), np.zeros(0))
    n_cold: int = 0  # cold (linear) starts so far
    n_warm_rejected: int = 0  # warm solutions that no longer fitted

    def reset(self) -> None:
        """Forget the warm start, the spin selection and the outlier flags."""
        self._theta = None
        self._model = None
        self._mask = np.ones(0, dtype=bool)
        self._unreliable = False
        self._spin_on = False
        self._since_spin_test = 0
        self._prev_rms_sig = 1.0
        self._cov_prev = np.full((6, 6), np.nan)
        self._rows_key = ()

    def _radius_rows(
        self, buf: RayBuffer, mask: BoolArray
    ) -> tuple[npt.NDArray[np.int64], FloatArray, FloatArray]:
        """:func:`radius_rows` of the buffer and mask, once per (samples, mask)."""
        if not buf.has_radius:
            return _NO_ROWS
        key = (buf.n, float(buf.t[0]), float(buf.t[-1]), mask.tobytes())
        if key != self._rows_key:
            self._rows = radius_rows(buf.radius, mask, self.cfg, self.world.ball.radius_m)
            self._rows_key = key
        return self._rows

    def mark_unreliable(self, flag: bool) -> None:
        """Tell the fitter whether its last solution was usable (e.g. catch point uncertain).

        While it is not and the warm solution fits poorly (residual variance above
        ``restart_min_chi2`` times the noise), every ``unreliable_restart_every``-th update
        also starts from the linear solve and keeps the solution with the smaller cost, so a
        warm start cannot stay in a wrong basin (an estimate that is only uncertain, from a
        short baseline, is not restarted: the linear start would find the same).
        """
        self._unreliable = flag

    def _base_model(self, spin: bool) -> _Model:
        cfg = self.cfg
        return _Model(drag=cfg.drag != "off", est_k=cfg.drag == "estimate", spin=spin,
                      w_cols=cfg.spin == "auto")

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
            t_release: release time (unused by the fit: the start is data-driven; kept for
                callers).
        """
        cfg = self.cfg
        g = self.world.g
        t_ref = float(buf.t[-1])
        mask = self._grow_mask(buf.n)
        if int(mask.sum()) < 4:
            mask[:] = True
        fit: RayFit | None = None
        theta_w = self._warm_theta(t_ref, g)
        if theta_w is not None and self._model is not None:
            if not self._unreliable and self._innovation_outlier(buf, theta_w, t_ref):
                mask[-1] = False  # the gate may take it back once the fit has moved
            fit = self._step(buf, t_ref, g, mask, self._model, theta_w)
            if not self._keeps_fitting(fit):
                self.n_warm_rejected += 1
                fit = None
        self._since_cold += 1
        retry = (
            self._unreliable
            and self._since_cold >= cfg.unreliable_restart_every
            and (fit is None or not fit.ok or fit.rss > cfg.restart_min_chi2 * fit.dof)
        )
        if fit is None or retry:
            self._since_cold = 0
            cold = self._cold(buf, t_ref, g, mask, self._base_model(self._spin_on), None)
            if fit is None or (cold.ok and cold.cost < fit.cost):
                fit = cold
        if fit.ok:
            fit = self._regate(buf, t_ref, g, fit)
        if fit.ok and cfg.spin == "auto" and not fit.spin:
            fit = self._spin_test(buf, t_ref, g, fit)
        if fit.ok:
            self._model = self._base_model(fit.spin)
            self._theta = self._pack(fit)
            self._k, self._t_ref = fit.k, t_ref
            self._prev_rms_sig = self._robust_scale()
            self._cov_prev = fit.cov
        else:
            self._theta = None
            self._model = None
        return fit

    # ------------------------------------------------------------------------------------
    def _innovation_outlier(self, buf: RayBuffer, theta_w: FloatArray, t_ref: float) -> bool:
        """The newest sample, predicted by the previous solution, lies beyond the gate.

        Its residual e = U (p - c) / rho at the predicted position p (theta_w is the state at
        its time) against outlier_gate_sigma times the combined scale: the noise (the previous
        robust scale) and the prediction's own covariance, propagated over the frame.
        A newest sample has the largest leverage on the state at t_ref, so an outlier there
        would pull the warm step before the gate could see it.
        """
        cfg = self.cfg
        if cfg.outlier_gate_sigma <= 0.0 or not np.isfinite(self._cov_prev).all():
            return False
        c, d, U = buf.c[-1], buf.d[-1], buf.U[-1]
        dp = theta_w[:3] - c
        rho = float(d @ dp)
        if rho < cfg.min_depth_m:
            return False  # the warm step's checks deal with it
        e = U @ dp / rho
        dt = t_ref - self._t_ref
        Ur = U / rho
        Je = np.hstack((Ur, dt * Ur))  # (2, 6): (U / rho) [I, dt I]
        noise = (self._prev_rms_sig * cfg.sigma_norm) ** 2
        S = Je @ self._cov_prev @ Je.T
        S[0, 0] += noise
        S[1, 1] += noise
        det = float(S[0, 0] * S[1, 1] - S[0, 1] * S[1, 0])
        if not det > 0.0:
            return False
        m2 = (S[1, 1] * e[0] ** 2 - 2.0 * S[0, 1] * e[0] * e[1] + S[0, 0] * e[1] ** 2) / det
        return bool(m2 > cfg.outlier_gate_sigma**2)

    def _pack(self, fit: RayFit) -> FloatArray:
        parts = [fit.x]
        if self.cfg.drag == "estimate":
            parts.append(np.array([fit.k]))
        if self.cfg.spin == "auto":
            parts.append(fit.w if fit.spin else np.zeros(3))
        return np.concatenate(parts)

    def _warm_theta(self, t_ref: float, g: FloatArray) -> FloatArray | None:
        if self._theta is None or self._model is None:
            return None
        m = self._model
        dt = t_ref - self._t_ref
        w = self._theta[6 + int(m.est_k) :][:3] if m.spin else None
        k = self._k if m.drag else 0.0
        x = drag_state_at(self._theta[:6], k, g, dt, self.cfg.rk4_step_s, w)
        return np.concatenate((x, self._theta[6:]))

    def _keeps_fitting(self, fit: RayFit) -> bool:
        """The warm solution still fits: its robust residual scale within the allowed growth.

        The scale is 1.4826 MAD of the inlier residuals in noise units (at least 1), so a
        single new outlier, which the gate removes next, does not count as a misfit.
        """
        if not fit.ok:
            return False
        return self._robust_scale() <= self.cfg.warm_max_rms_growth * self._prev_rms_sig

    def _robust_scale(self) -> float:
        """1.4826 MAD of the last inlier residuals in units of the configured noise (>= 1)."""
        if self._scale_of != self._n_finished:  # once per fit
            cfg = self.cfg
            self._scale = robust_sigma(self._last_e, self._mask, cfg.sigma_norm) / cfg.sigma_norm
            self._scale_of = self._n_finished
        return self._scale

    def _cold(
        self, buf: RayBuffer, t_ref: float, g: FloatArray, mask: BoolArray, model: _Model,
        theta_prev: FloatArray | None = None,
    ) -> RayFit:
        """Start from the linear solves (the one with the smaller cost under the model).

        The previous solution propagated to t_ref (``theta_prev``), when there is one,
        competes with them on the same cost: late in a flight, with the ball close to the
        camera and the drag-free linear model biased, it can be the better start.
        """
        self.n_cold += 1
        starts = linear_start(buf, t_ref, g, mask, self.cfg)
        x_r = radius_start(buf, t_ref, g, mask, self.cfg, self.world.ball.radius_m)
        if x_r is not None:
            starts.append(x_r)
        if not starts:
            return _fail("rays nearly parallel")
        prob = _Problem(buf, t_ref, g, mask, model, self._k_fixed(), self.cfg,
                        self.world.ball.radius_m, self._radius_rows(buf, mask))
        extra = []
        if model.est_k:
            extra.append(np.array([self.world.ball.drag_k]))
        if model.w_cols:
            extra.append(np.zeros(3))
        thetas = [np.concatenate([x, *extra]) for x in starts]
        if theta_prev is not None and theta_prev.size == model.npar:
            thetas.append(theta_prev)
        costs = [float(np.sum(prob.fun(th) ** 2)) for th in thetas]
        order = np.argsort(costs)
        fit = self._solve(buf, t_ref, g, mask, model, thetas[order[0]], self.cfg.gn_iterations_cold)
        if len(order) > 1 and (not fit.ok or fit.rss > 9.0 * fit.dof):  # rms > 3 sigma: try next
            other = self._solve(
                buf, t_ref, g, mask, model, thetas[order[1]], self.cfg.gn_iterations_cold
            )
            if other.ok and (not fit.ok or other.cost < fit.cost):
                fit = other
        return fit

    def _regate(self, buf: RayBuffer, t_ref: float, g: FloatArray, fit: RayFit) -> RayFit:
        """Outlier gate on the residuals of ``fit``; re-fit once when the inlier set changes."""
        cfg = self.cfg
        mask = self._mask
        sigma = self._robust_scale() * cfg.sigma_norm
        new_mask = gate(self._last_e, sigma, cfg.outlier_gate_sigma)
        if int(new_mask.sum()) >= max(4, mask.size // 2) and not np.array_equal(new_mask, mask):
            self._mask = new_mask
            model = self._base_model(fit.spin)
            refit = self._step(buf, t_ref, g, new_mask, model, self._pack(fit))
            if refit.ok:
                return refit
        return fit

    def _spin_test(self, buf: RayBuffer, t_ref: float, g: FloatArray, fit: RayFit) -> RayFit:
        """F-test of the Magnus term: switch it on when it lowers the residual significantly.

        F = ((RSS_0 - RSS_1) / 3) / (RSS_1 / dof_1), against the F(3, dof_1) quantile at
        ``1 - spin_alpha``, where RSS_1 is the residual after one Gauss-Newton step with w
        free from the drag-only solution, linearised (the score test of w = 0: one model
        evaluation); tested every ``spin_test_every`` updates from ``spin_min_samples``
        inliers on. Once on it stays on for the throw (the next warm updates converge).

        Where at least 4 samples carry a usable apparent radius the depth is measured and the
        term can be told apart on short windows: the test then uses ``spin_alpha_radius``,
        ``spin_test_every_radius`` and ``spin_min_samples_radius`` instead.
        """
        cfg = self.cfg
        self._since_spin_test += 1
        alpha, every, min_n = cfg.spin_alpha, cfg.spin_test_every, cfg.spin_min_samples
        if self._radius_rows(buf, self._mask)[0].size >= 4:
            alpha = cfg.spin_alpha_radius
            every, min_n = cfg.spin_test_every_radius, cfg.spin_min_samples_radius
        if fit.n_inliers < min_n or self._since_spin_test < every:
            return fit
        self._since_spin_test = 0
        model = self._base_model(True)
        sp = self._step(buf, t_ref, g, self._mask, model, self._pack(fit), iters=1)
        if not sp.ok or sp.dof <= 0 or not sp.rss > 0.0:
            return fit
        f_stat = ((fit.rss - sp.rss) / 3.0) / (sp.rss / sp.dof)
        f_crit = float(fdtri(3, sp.dof, 1.0 - alpha))  # = f(3, dof).isf(alpha)
        if f_stat > f_crit:
            self._spin_on = True
            return sp
        return fit

    def _solve(
        self,
        buf: RayBuffer,
        t_ref: float,
        g: FloatArray,
        mask: BoolArray,
        model: _Model,
        theta0: FloatArray,
        iters: int,
    ) -> RayFit:
        """Levenberg-Marquardt (``least_squares``) from theta0; covariance at the solution."""
        prob = _Problem(buf, t_ref, g, mask, model, self._k_fixed(), self.cfg,
                        self.world.ball.radius_m, self._radius_rows(buf, mask))
        free = model.free
        full = np.array(theta0, np.float64)

        def embed(th: FloatArray) -> FloatArray:
            out = full.copy()
            out[free] = th
            return out

        if not np.isfinite(prob.fun(theta0)).all():
            return _fail("non-finite fit")
        try:
            sol = least_squares(
                lambda th: prob.fun(embed(th)), theta0[free],
                jac=lambda th: prob.jac(embed(th))[:, free], method="lm", x_scale="jac",
                max_nfev=iters + 1, ftol=1e-10, xtol=1e-10, gtol=1e-12,
            )
        except (ValueError, np.linalg.LinAlgError):
            return _fail("non-finite fit")
        theta = embed(np.asarray(sol.x, np.float64))
        return self._checked(prob, theta)

    def _checked(self, prob: _Problem, theta: FloatArray) -> RayFit:
        """Clamp k at 0, reject non-finite solutions, and finish at theta (one evaluation)."""
        if prob.model.est_k and theta[6] < 0.0:  # unphysical: k at its bound, 0
            theta[6] = 0.0
        if not np.isfinite(theta).all() or float(np.max(np.abs(theta[:6]))) > 1e4:
            return _fail("non-finite fit")
        r = prob.fun(theta)
        return self._finish(prob, theta, r, prob.jac(theta), prob.e, prob.rho)

    def _step(
        self,
        buf: RayBuffer,
        t_ref: float,
        g: FloatArray,
        mask: BoolArray,
        model: _Model,
        theta0: FloatArray,
        iters: int | None = None,
    ) -> RayFit:
        """Warm update: Gauss-Newton steps (one, more while the step exceeds one sigma).

        The residuals after the last step are its linearisation (no further model
        evaluation): the warm start is next to the solution, and the next update evaluates
        the model at this one. Up to ``iters`` (default ``gn_iterations_warm``) steps.
        """
        cfg = self.cfg
        prob = _Problem(buf, t_ref, g, mask, model, self._k_fixed(), cfg,
                        self.world.ball.radius_m, self._radius_rows(buf, mask))
        free = model.free
        nd = prob.n_data()
        theta = np.array(theta0, np.float64)
        r = J = np.zeros(0)
        e, rho = prob.e, prob.rho
        for _ in range(cfg.gn_iterations_warm if iters is None else iters):
            r, J = prob.fun(theta), prob.jac(theta)
            e, rho = prob.e, prob.rho
            if not np.isfinite(r).all() or not np.isfinite(J).all():
                return _fail("non-finite fit")
            Jf = J[:, free]
            scale = np.sqrt(np.einsum("ij,ij->j", Jf, Jf))
            if not (scale > 0.0).all():
                return _fail("non-finite fit")
            Jn = Jf / scale
            try:
                step = -np.linalg.solve(Jn.T @ Jn, Jn.T @ r) / scale  # normal equations
            except np.linalg.LinAlgError:
                return _fail("rays nearly parallel")
            theta[free] += step
            Js = Jf @ step
            r = r + Js
            e = e.copy()
            e[mask] += (Js[:nd] * prob.sigma).reshape(-1, 2)  # outliers keep theirs
            if float(Js @ Js) <= max(float(r[:nd] @ r[:nd]) / max(nd - model.npar, 1), 1.0):
                break  # the step is within one sigma (Mahalanobis^2 < 1)
        if model.est_k and theta[6] < 0.0:
            theta[6] = 0.0
        if not np.isfinite(theta).all() or float(np.max(np.abs(theta[:6]))) > 1e4:
            return _fail("non-finite fit")
        return self._finish(prob, theta, r, J, e, rho)

    def _k_fixed(self) -> float:
        return self.world.ball.drag_k if self.cfg.drag != "off" else 0.0

    def _finish(
        self, prob: _Problem, theta: FloatArray, r: FloatArray, J: FloatArray,
        e: FloatArray, rho: FloatArray,
    ) -> RayFit:
        """RayFit from residuals r and Jacobian J at theta (e: per-sample residuals)."""
        model, cfg, mask = prob.model, self.cfg, prob.mask
        if float(np.min(rho[mask])) < cfg.min_depth_m:
            return _fail("fit diverged (ball behind the camera)")
        scale = np.sqrt(np.einsum("ij,ij->j", J, J))
        if not np.isfinite(J).all() or not (scale > 0.0).all():
            return _fail("non-finite fit")
        Js = J / scale
        try:
            lam, Q = np.linalg.eigh(Js.T @ Js)
        except np.linalg.LinAlgError:
            return _fail("rays nearly parallel")
        cond = math.sqrt(float(lam[-1] / lam[0])) if lam[0] > 0.0 else math.inf
        if not cond <= cfg.max_cond:
            return _fail("rays nearly parallel", cond)
        Hinv = (Q / lam) @ Q.T / np.outer(scale, scale)
        nd = prob.n_data()
        rss = float(r[:nd] @ r[:nd])
        dof = max(nd - len(model.free), 1)
        e_in = e[mask]
        s2 = max(rss / dof, 1.0) * _autocorr_factor(e_in)
        cov_full = s2 * Hinv
        x, k, w = prob.split(theta)
        self._last_e = e
        self._n_finished += 1
        rms = float(np.sqrt(np.mean(e_in * e_in))) if e_in.size else math.nan
        return RayFit(
            ok=True, reason="", x=np.array(x), k=k, cov=cov_full[:6, :6],
            k_var=float(cov_full[6, 6]) if model.est_k else 0.0, rms=rms,
            n_inliers=int(mask.sum()), cond=cond,
            w=np.zeros(3) if w is None else np.array(w), cov_full=cov_full, spin=model.spin,
            k_col=model.est_k, w_cols=model.w_cols, cost=float(r @ r), rss=rss, dof=dof,
        )
