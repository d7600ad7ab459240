"""Ray-perpendicular, depth-normalised residuals and the linear fits that start the "best" fit.

Residual of sample i for a predicted ball position p_i = p(t_i):

    e_i = U_i (p_i - c_i) / rho_i,    rho_i = d_i . (p_i - c_i)

where d_i is the unit ray direction and U_i (2, 3) an orthonormal basis perpendicular to it
(first row along the camera's x axis). U_i (p_i - c_i) are the components of the perpendicular
distance from p_i to the ray, and dividing by the depth rho_i turns them into (tangents of) the
angular, i.e. normalised-image, errors, which have the same noise for every sample.

The linear fits here (``linear_ray_fit``, ``linear_start``) start the nonlinear fit of
``fitter.BestFitter``, which also uses these residuals. The propagators are re-exported from
``propagate`` for the callers that import them from here (the controller and the vision
feedback use ``ballistic_state``).
"""

from __future__ import annotations

import numpy as np
import numpy.typing as npt

from estimator_service.config import EstimatorConfig
from estimator_service.paper import LinearSolution, paper_rows, paper_weights, solve_weighted
from estimator_service.rays import RayBuffer
from services.ballistics import (
    PREDICT_STEP_S,
    ballistic_state,
    drag_positions,
    drag_state_at,
    hermite,
    model_positions,
    rk4_grid,
    vacuum_positions,
)

__all__ = [
    "PREDICT_STEP_S",
    "ballistic_state",
    "drag_positions",
    "drag_state_at",
    "gate",
    "hermite",
    "linear_ray_fit",
    "linear_start",
    "model_positions",
    "ray_residuals",
    "rk4_grid",
    "robust_sigma",
    "vacuum_positions",
]

FloatArray = npt.NDArray[np.float64]
BoolArray = npt.NDArray[np.bool_]

_MIN_DEPTH = 0.05  # [m] depths are clipped below this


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
    n = vals.size
    if n == 0:
        return floor
    k = n // 2  # the median by one partition (np.median's value, without its overhead)
    if n % 2:
        med = float(np.partition(vals, k)[k])
    else:
        part = np.partition(vals, (k - 1, k))
        med = (float(part[k - 1]) + float(part[k])) / 2.0
    return max(floor, 1.4826 * med)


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


def linear_start(
    buf: RayBuffer, t_ref: float, g: FloatArray, mask: BoolArray, cfg: EstimatorConfig
) -> list[FloatArray]:
    """Data-driven starting states [p0; v0] at t_ref from the inlier rays (drag-free, linear).

    1. Eq. (10)-(11) (the paper's weighted pseudo-inverse) in a goal frame whose x axis is the
       mean ray direction: the plane pair of Eq. (8) degenerates for rays perpendicular to x,
       and rays along x are the best conditioned.
    2. The depth-normalised rows of :func:`linear_ray_fit` with the depths of 1 (clipped at
       ``min_depth_m``).

    Returns the solutions that exist (possibly none: rays nearly parallel).
    """
    d_mean = np.sum(buf.d[mask], axis=0)
    d_mean /= np.linalg.norm(d_mean)
    helper = np.eye(3)[int(np.argmin(np.abs(d_mean)))]
    e2 = np.cross(d_mean, helper)
    e2 /= np.linalg.norm(e2)
    Rm = np.vstack((d_mean, e2, np.cross(d_mean, e2)))  # rows: the rotated frame's axes
    tau = buf.t[mask] - t_ref
    A, b = paper_rows(tau, buf.c[mask] @ Rm.T, buf.r[mask] @ Rm.T, Rm @ g)
    w = np.repeat(paper_weights(buf.t[mask], cfg), 2)
    sol = solve_weighted(A, b, w, cfg.max_cond)
    out: list[FloatArray] = []
    if sol.ok:
        x = np.concatenate((Rm.T @ sol.x[:3], Rm.T @ sol.x[3:]))
        out.append(x)
        _, rho = ray_residuals(buf, vacuum_positions(x, g, buf.t - t_ref))
        ref = linear_ray_fit(buf, t_ref, g, np.maximum(rho, cfg.min_depth_m), mask, cfg.max_cond)
        if ref.ok:
            out.append(ref.x)
    return out
