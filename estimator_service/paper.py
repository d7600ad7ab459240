"""The paper's trajectory estimator, exactly (paper 4.1, Eq. (8)-(11)).

Generalisation to any gravity vector: the paper assumes g^g = [0, g, 0] (gravity along its y
axis). Eq. (8) and the matrix A_i of Eq. (10) do not depend on gravity, so they are kept as
printed (with the typo fixed: the second row uses r_z - c_z, not r_z - c_y). Substituting
p = p0 + v0 t + g t^2 / 2 for a general g into (8) gives

    b_i = [r_y c_x - r_x c_y,  r_z c_x - r_x c_z] - N_i g t_i^2 / 2,

where N_i (2, 3) is the first block of A_i (the plane normals of (8)). For g = [0, g, 0]
N_i g = [(c_x - r_x) g, 0] and this is the paper's b_i exactly. World x is the paper's x axis
(the throw direction), so the planes degenerate, as in the paper, for rays perpendicular to x.
Times are taken relative to ``t_ref`` (p0, v0 are the state at t_ref), which only
reparametrises the solution.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from estimator_service.config import EstimatorConfig

FloatArray = npt.NDArray[np.float64]


@dataclass(frozen=True)
class LinearSolution:
    """A linear least-squares solution for x = [p0; v0] at t_ref."""

    x: FloatArray  # (6,) [m, m/s]
    cov: FloatArray  # (6, 6)
    cond: float  # condition number of the (weighted) design matrix
    ok: bool  # False when the system is rank deficient / ill conditioned


def plane_equations(c: FloatArray, r: FloatArray) -> tuple[FloatArray, FloatArray]:
    """The two planes of Eq. (8) through each ray: N_i p + e_i = 0.

    Args:
        c: camera origins (n, 3).
        r: second ray points r = c + R s~ (n, 3).

    Returns:
        N (n, 2, 3) plane normals and e (n, 2) offsets.
    """
    n = c.shape[0]
    N = np.zeros((n, 2, 3))
    N[:, 0, 0] = r[:, 1] - c[:, 1]
    N[:, 0, 1] = c[:, 0] - r[:, 0]
    N[:, 1, 0] = r[:, 2] - c[:, 2]  # the paper prints r_z - c_y: typo
    N[:, 1, 2] = c[:, 0] - r[:, 0]
    e = np.empty((n, 2))
    e[:, 0] = r[:, 0] * c[:, 1] - r[:, 1] * c[:, 0]
    e[:, 1] = r[:, 0] * c[:, 2] - r[:, 2] * c[:, 0]
    return N, e


def paper_rows(
    tau: FloatArray, c: FloatArray, r: FloatArray, g: FloatArray
) -> tuple[FloatArray, FloatArray]:
    """Stacked rows A (2n, 6) and b (2n,) of Eq. (10)-(11), for times tau = t_i - t_ref.

    Args:
        tau: sample times relative to t_ref [s] (n,).
        c: camera origins (n, 3).
        r: second ray points (n, 3).
        g: gravity (3,) [m/s^2].
    """
    N, e = plane_equations(c, r)
    A = np.concatenate((N, N * tau[:, None, None]), axis=2)  # (n, 2, 6)
    b = -e - (N @ g) * (0.5 * tau * tau)[:, None]
    return A.reshape(-1, 6), b.reshape(-1)


def paper_weights(t: FloatArray, cfg: EstimatorConfig) -> FloatArray:
    """Recency weights of the weighted pseudo-inverse (Eq. (11)), 1 for the newest sample.

    "exponential": exp((t_i - t_n) / tau); "linear": from ``paper_linear_min_weight`` (oldest)
    to 1 (newest); "uniform": all 1.
    """
    if cfg.paper_weighting == "uniform" or t.size < 2:
        return np.ones_like(t)
    if cfg.paper_weighting == "exponential":
        return np.asarray(np.exp((t - t[-1]) / cfg.paper_weight_tau_s), np.float64)
    span = max(float(t[-1] - t[0]), 1e-12)
    w0 = cfg.paper_linear_min_weight
    return np.asarray(w0 + (1.0 - w0) * (t - t[0]) / span, np.float64)


def solve_weighted(A: FloatArray, b: FloatArray, w: FloatArray, max_cond: float) -> LinearSolution:
    """X = (A^T W A)^-1 A^T W b (the weighted pseudo-inverse) with its covariance.

    The covariance is s^2 (A^T W A)^-1 with s^2 = sum w r^2 / (m - 6), weights scaled to a
    maximum of 1 (the weights are treated as inverse variances).

    Args:
        A: design matrix (m, 6).
        b: right-hand side (m,).
        w: one weight per row (m,).
        max_cond: largest acceptable condition number of sqrt(W) A.
    """
    sw = np.sqrt(w / np.max(w))
    Aw = A * sw[:, None]
    bw = b * sw
    # column scaling keeps the condition number about geometry, not units
    scale = np.sqrt(np.einsum("ij,ij->j", Aw, Aw))
    bad = LinearSolution(np.full(6, np.nan), np.full((6, 6), np.nan), np.inf, False)
    if not np.all(scale > 0.0) or not np.all(np.isfinite(scale)):
        return bad
    As = Aw / scale
    H = As.T @ As  # normal matrix, unit diagonal
    try:
        lam, Q = np.linalg.eigh(H)
    except np.linalg.LinAlgError:
        return bad
    cond = float(np.sqrt(lam[-1] / lam[0])) if lam[0] > 0.0 else np.inf  # cond of As
    if not cond <= max_cond:
        return LinearSolution(bad.x, bad.cov, cond, False)
    Hinv = (Q / lam) @ Q.T
    xs = Hinv @ (As.T @ bw)
    res = As @ xs - bw
    xs = xs - Hinv @ (As.T @ res)  # one step of iterative refinement
    res = As @ xs - bw
    x = xs / scale
    dof = max(A.shape[0] - 6, 1)
    s2 = float(res @ res) / dof
    cov = s2 * Hinv / np.outer(scale, scale)
    return LinearSolution(np.asarray(x, np.float64), np.asarray(cov, np.float64), cond, True)


def fit_paper(
    t: FloatArray,
    c: FloatArray,
    r: FloatArray,
    t_ref: float,
    cfg: EstimatorConfig,
    g: FloatArray,
) -> LinearSolution:
    """The paper's estimate of [p0; v0] at t_ref from all rays so far (Eq. (10)-(11)).

    Args:
        t: sample times [s] (n,).
        c: camera origins (n, 3).
        r: second ray points (n, 3).
        t_ref: the time the state refers to [s].
        cfg: estimator configuration (weighting, conditioning bound).
        g: gravity [m/s^2] (3,).
    """
    A, b = paper_rows(t - t_ref, c, r, np.asarray(g, np.float64))
    w = np.repeat(paper_weights(t, cfg), 2)
    return solve_weighted(A, b, w, cfg.max_cond)
