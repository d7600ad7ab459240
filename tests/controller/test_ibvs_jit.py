"""The compiled visual laws (``controller_service.ibvs_jit``) against the numpy reference.

``ibvs.ball_relative``, ``ibvs.intercept_law`` and ``ibvs.partitioned_rotation`` with
``compiled=False`` are the numpy code of Eq. (3)-(6), (15) and Appendix B; every case runs
both and compares every output. The cases are drawn to reach each branch: an image error
inside the dead zone of Eq. (5), between e_b1 and e_b2, in the exponential part of Eq. (6)
and beyond e_b3; a ball nearer than ``min_depth`` (the depth clamped, no angular term);
with and without the approach term; the paper's profile (no radial compensation, K_sp on
pixels) and the default one.
"""

from __future__ import annotations

import numpy as np
import pytest

from controller_service import ibvs
from controller_service.config import ControllerConfig, paper_config

RNG = np.random.default_rng(2612)
CONFIGS = {"default": ControllerConfig(), "paper": paper_config()}
TOL = {"rtol": 1e-12, "atol": 1e-12}


def _rotation(t: float) -> np.ndarray:
    """A rotation about a drawn axis (Rodrigues)."""
    axis = RNG.normal(size=3)
    axis /= np.linalg.norm(axis)
    k = ibvs.skew(axis)
    return np.eye(3) + np.sin(t) * k + (1.0 - np.cos(t)) * k @ k


def _ball(cfg: ControllerConfig, near: bool) -> tuple[np.ndarray, ...]:
    """(p_w, v_w, r_wc, c_w): a ball 0.05-6 m from the camera (nearer than min_depth: near)."""
    r_wc, c_w = _rotation(RNG.uniform(-np.pi, np.pi)), RNG.normal(size=3)
    dist = RNG.uniform(0.01, 0.9 * cfg.min_depth) if near else RNG.uniform(0.5, 6.0)
    d = RNG.normal(size=3)
    p_w = c_w + dist * d / np.linalg.norm(d)
    return p_w, RNG.normal(scale=5.0, size=3), r_wc, c_w


def _image_point(cfg: ControllerConfig, band: int) -> np.ndarray:
    """An image point s with |e_s| in one of Eq. (5)-(6)'s bands (0 dead zone, 3 beyond e_b3)."""
    lo, hi = [(0.0, cfg.e_b1_norm), (cfg.e_b1_norm, cfg.e_b2_norm),
              (cfg.e_b2_norm, cfg.e_b3_norm), (cfg.e_b3_norm, 3.0 * cfg.e_b3_norm)][band]
    a = RNG.uniform(-np.pi, np.pi)
    r = RNG.uniform(lo, hi)
    return np.array([r * np.cos(a), r * np.sin(a)])


def _same_ball(a: ibvs.BallRelative, b: ibvs.BallRelative) -> None:
    for x, y in ((a.p_o, b.p_o), (a.pd_o, b.pd_o), (a.w_o, b.w_o)):
        np.testing.assert_allclose(x, y, **TOL)


def _same_gains(a: ibvs.VisualGains, b: ibvs.VisualGains) -> None:
    np.testing.assert_allclose([a.error_px, a.k_so, a.tau_norm],
                               [b.error_px, b.k_so, b.tau_norm], **TOL)


@pytest.mark.parametrize("profile", sorted(CONFIGS))
def test_ball_relative_matches_the_reference(profile: str) -> None:
    """Appendix B's relative state, far and nearer than min_depth (no angular term)."""
    cfg = CONFIGS[profile]
    for i in range(200):
        args = (*_ball(cfg, near=i % 4 == 0), cfg.min_depth)
        ref, jit = ibvs.ball_relative(*args), ibvs.ball_relative(*args, compiled=True)
        _same_ball(ref, jit)
        if i % 4 == 0:
            assert np.all(jit.w_o == 0.0)


@pytest.mark.parametrize("profile", sorted(CONFIGS))
def test_intercept_law_matches_the_reference(profile: str) -> None:
    """Eq. (4a)-(4b) in every band of the error, a clamped depth, with and without approach."""
    cfg = CONFIGS[profile]
    for i in range(400):
        ball = ibvs.ball_relative(*_ball(cfg, near=i % 5 == 0), cfg.min_depth)
        s = _image_point(cfg, i % 4)
        app = RNG.normal(size=3) if i % 2 else None
        p_ref, w_ref, g_ref = ibvs.intercept_law(s, ball, cfg, app)
        p_jit, w_jit, g_jit = ibvs.intercept_law(s, ball, cfg, app, compiled=True)
        np.testing.assert_allclose(p_jit, p_ref, **TOL)
        np.testing.assert_allclose(w_jit, w_ref, **TOL)
        _same_gains(g_jit, g_ref)
        if i % 4 == 0:  # inside the dead zone of Eq. (5): no rotation term
            assert g_jit.tau_norm == 0.0


@pytest.mark.parametrize("profile", sorted(CONFIGS))
def test_partitioned_rotation_matches_the_reference(profile: str) -> None:
    """Eq. (15) in every band of the error and with a clamped depth."""
    cfg = CONFIGS[profile]
    for i in range(400):
        ball = ibvs.ball_relative(*_ball(cfg, near=i % 5 == 0), cfg.min_depth)
        s, p_dot = _image_point(cfg, i % 4), RNG.normal(scale=2.0, size=3)
        w_ref, g_ref = ibvs.partitioned_rotation(s, ball, p_dot, cfg)
        w_jit, g_jit = ibvs.partitioned_rotation(s, ball, p_dot, cfg, compiled=True)
        np.testing.assert_allclose(w_jit, w_ref, **TOL)
        _same_gains(g_jit, g_ref)


def test_a_zero_ball_and_the_camera_frame_layouts() -> None:
    """The no-compensation ball, and a Fortran-ordered rotation (Pinocchio's), both agree."""
    cfg = CONFIGS["default"]
    p_w, v_w, r_wc, c_w = _ball(cfg, near=False)
    _same_ball(ibvs.ball_relative(p_w, v_w, np.asfortranarray(r_wc), c_w, cfg.min_depth,
                                  compiled=True),
               ibvs.ball_relative(p_w, v_w, r_wc, c_w, cfg.min_depth))
    s = _image_point(cfg, 2)
    ref = ibvs.intercept_law(s, ibvs.zero_ball(cfg.depth_prior), cfg)
    jit = ibvs.intercept_law(s, ibvs.zero_ball(cfg.depth_prior), cfg, compiled=True)
    np.testing.assert_allclose(jit[0], ref[0], **TOL)
    np.testing.assert_allclose(jit[1], ref[1], **TOL)
