"""Tests of the paper's estimator, Eq. (8)-(11)."""

from __future__ import annotations

import numpy as np

from estimator_service.config import EstimatorConfig
from estimator_service.paper import fit_paper, paper_rows, paper_weights, plane_equations
from estimator_service.rays import RayBuffer
from tests.estimator.synth import G, observe, parabola


def _rays(n: int = 30) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(3)
    c = rng.normal(size=(n, 3)) + np.array([0.9, 0.0, 1.3])
    r = c + np.column_stack((np.ones(n), 0.3 * rng.normal(size=(n, 2))))
    return c, r


def test_each_plane_of_eq8_contains_its_ray() -> None:
    """Every point c + lambda (r - c) of a ray satisfies both plane equations (8)."""
    c, r = _rays()
    N, e = plane_equations(c, r)
    for lam in (-2.0, 0.0, 0.7, 5.0):
        p = c + lam * (r - c)
        np.testing.assert_allclose(np.einsum("nki,ni->nk", N, p) + e, 0.0, atol=1e-12)


def test_rows_of_eq10_equal_planes_of_eq8_on_the_parabola() -> None:
    """A_i x - b_i equals the plane residuals (8) at p(t_i) of Eq. (9), for any x and gravity."""
    c, r = _rays()
    tau = np.linspace(-0.5, 0.0, c.shape[0])
    x = np.array([6.0, 0.2, 1.9, -8.0, 0.1, 3.0])
    for g in (G, np.array([0.0, 9.81, 0.0]), np.array([0.3, -0.2, -9.8])):
        A, b = paper_rows(tau, c, r, g)
        p = x[:3] + tau[:, None] * x[3:] + 0.5 * (tau * tau)[:, None] * g
        N, e = plane_equations(c, r)
        np.testing.assert_allclose(
            (A @ x - b).reshape(-1, 2), np.einsum("nki,ni->nk", N, p) + e, atol=1e-10
        )


def test_b_reduces_to_the_papers_form_for_gravity_along_y() -> None:
    """With g = [0, g, 0] the rows are exactly the printed (10) (typo r_z - c_y fixed)."""
    c, r = _rays(5)
    tau = np.linspace(0.0, 0.2, 5)
    gy = 9.81
    A, b = paper_rows(tau, c, r, np.array([0.0, gy, 0.0]))
    for i in range(5):
        cx, cy, cz = c[i]
        rx, ry, rz = r[i]
        t = tau[i]
        A_i = np.array(
            [
                [ry - cy, cx - rx, 0, (ry - cy) * t, (cx - rx) * t, 0],
                [rz - cz, 0, cx - rx, (rz - cz) * t, 0, (cx - rx) * t],
            ]
        )
        b_i = np.array([ry * cx - rx * cy - 0.5 * (cx - rx) * gy * t * t, rz * cx - rx * cz])
        np.testing.assert_allclose(A[2 * i : 2 * i + 2], A_i, atol=1e-14)
        np.testing.assert_allclose(b[2 * i : 2 * i + 2], b_i, atol=1e-12)


def test_noise_free_rays_recover_the_parabola() -> None:
    """Noise-free rays of a known parabola give p0, v0 to 1e-9 with every weighting."""
    p0, v0 = np.array([7.0, 0.2, 1.8]), np.array([-8.0, -0.3, 3.5])
    times = np.arange(60) / 112.0
    obs = observe(parabola(p0, v0), times)
    buf = RayBuffer()
    for o in obs:
        buf.append(o)
    for weighting in ("exponential", "linear", "uniform"):
        cfg = EstimatorConfig(method="paper", paper_weighting=weighting)
        sol = fit_paper(buf.t, buf.c, buf.r, 0.0, cfg, G)
        assert sol.ok
        np.testing.assert_allclose(sol.x[:3], p0, atol=1e-9)
        np.testing.assert_allclose(sol.x[3:], v0, atol=1e-9)
        # the same trajectory expressed at the newest sample
        sol2 = fit_paper(buf.t, buf.c, buf.r, float(buf.t[-1]), cfg, G)
        t1 = float(buf.t[-1])
        np.testing.assert_allclose(sol2.x[:3], p0 + v0 * t1 + 0.5 * G * t1 * t1, atol=1e-9)


def test_weights_favour_recent_samples() -> None:
    """Exponential and linear weights grow with time and end at 1; uniform is flat."""
    t = np.linspace(0.0, 0.5, 20)
    for weighting in ("exponential", "linear"):
        w = paper_weights(t, EstimatorConfig(paper_weighting=weighting))
        assert np.all(np.diff(w) > 0) and abs(w[-1] - 1.0) < 1e-12
    np.testing.assert_allclose(paper_weights(t, EstimatorConfig(paper_weighting="uniform")), 1.0)
