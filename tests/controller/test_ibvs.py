"""Tests of the visual laws: Eq. (2)-(6), (14), (15), Appendix B."""

from __future__ import annotations

import numpy as np
import pytest

from controller_service import ibvs
from controller_service.config import ControllerConfig
from tests.controller.fakes import rot

RNG = np.random.default_rng(3)


def _random_pose() -> tuple[np.ndarray, np.ndarray]:
    r = rot(2, RNG.uniform(-3, 3)) @ rot(1, RNG.uniform(-1, 1)) @ rot(0, RNG.uniform(-3, 3))
    return r, RNG.normal(size=3)


def _image_rate(r, c, v_c, w_c, p_w, pd_w, h=1e-6):
    """Central difference of s for a camera moving with twist (v_c, w_c) (camera frame)."""

    def s_at(dt):
        r_t = r @ _expm(w_c * dt)
        c_t = c + r @ v_c * dt
        p = r_t.T @ (p_w + pd_w * dt - c_t)
        return p[:2] / p[2]

    return (s_at(h) - s_at(-h)) / (2 * h)


def _expm(w):
    th = np.linalg.norm(w)
    if th < 1e-15:
        return np.eye(3)
    k = ibvs.skew(w / th)
    return np.eye(3) + np.sin(th) * k + (1 - np.cos(th)) * k @ k


@pytest.mark.parametrize("trial", range(5))
def test_interaction_matrix_matches_finite_differences(trial: int) -> None:
    """Eq. (2)-(3): s_dot = L_s v_c + L_s Gamma(-p_o) v_o for a moving point and camera."""
    r, c = _random_pose()
    p_c = np.array([RNG.uniform(-0.5, 0.5), RNG.uniform(-0.4, 0.4), 1.0]) * RNG.uniform(0.5, 6)
    p_w = c + r @ p_c
    v_c, w_c = RNG.normal(size=3), RNG.normal(size=3)
    pd_w = RNG.normal(size=3) * 5
    s = p_c[:2] / p_c[2]
    ls = ibvs.interaction_matrix(s, p_c[2])
    pd_o = r.T @ pd_w
    for w_o in (np.cross(p_c, pd_o) / (p_c @ p_c), RNG.normal(size=3)):
        gamma = np.block([[-np.eye(3), ibvs.skew(-p_c)], [np.zeros((3, 3)), -np.eye(3)]])
        model = ls @ np.concatenate([v_c, w_c]) + ls @ gamma @ np.concatenate([pd_o, w_o])
        fd = _image_rate(r, c, v_c, w_c, p_w, pd_w)
        np.testing.assert_allclose(model, fd, atol=1e-6)
    np.testing.assert_allclose(ibvs.l_sp(s, p_c[2]) @ ibvs.ray_direction(s), 0.0, atol=1e-12)


def test_tau_eb1_dead_zone_and_continuity() -> None:
    """Eq. (5): zero inside e_b1, (1 - e_b1/|e|) e outside, continuous at the threshold."""
    eb1 = 0.02
    d = np.array([0.6, -0.8])
    assert np.all(ibvs.tau_eb1(d * 0.01, eb1) == 0.0)
    assert np.all(ibvs.tau_eb1(d * eb1, eb1) == 0.0)
    just = ibvs.tau_eb1(d * (eb1 + 1e-9), eb1)
    assert np.linalg.norm(just) < 1e-8
    np.testing.assert_allclose(ibvs.tau_eb1(d * 0.05, eb1), d * 0.03, atol=1e-15)


def test_k_so_thresholds_and_continuity() -> None:
    """Eq. (6): k_o up to e_b2, exponential barrier up to e_b3, constant beyond; continuous."""
    k_o, beta, eb2, eb3 = 6.77, 1.0, 0.2, 0.6
    d = np.array([1.0, 0.0])
    assert ibvs.k_so_gain(d * 0.1, k_o, beta, eb2, eb3) == k_o
    for e_th in (eb2, eb3):
        lo = ibvs.k_so_gain(d * (e_th - 1e-9), k_o, beta, eb2, eb3)
        hi = ibvs.k_so_gain(d * (e_th + 1e-9), k_o, beta, eb2, eb3)
        assert abs(hi - lo) < 1e-6
    mid = ibvs.k_so_gain(d * 0.4, k_o, beta, eb2, eb3)
    assert mid == pytest.approx(k_o * np.exp(1.0))
    top = k_o * np.exp(eb3 / eb2 - 1)
    assert ibvs.k_so_gain(d * 2.0, k_o, beta, eb2, eb3) == pytest.approx(top)
    gains = [ibvs.k_so_gain(d * e, k_o, beta, eb2, eb3) for e in np.linspace(0, 1, 200)]
    assert np.all(np.diff(gains) >= 0.0)


def test_config_converts_pixel_thresholds_once() -> None:
    """The pixel thresholds become normalised units with f = 500 px."""
    cfg = ControllerConfig()
    assert (cfg.e_b1_norm, cfg.e_b2_norm, cfg.e_b3_norm) == (0.02, 0.2, 0.6)
    with pytest.raises(ValueError, match="e_b3_px"):
        ControllerConfig(e_b2_px=400.0)


@pytest.mark.parametrize("radial", [True, False])
def test_intercept_law_gives_designed_image_dynamics(radial: bool) -> None:
    """With perfect estimates, (4a)-(4b) give s_dot = -(K_sp + K_so (1 - e_b1/|e|)) s."""
    cfg = ControllerConfig(radial_compensation=radial)
    r, c = _random_pose()
    p_c = np.array([0.15, -0.1, 1.0]) * 3.0
    pd_w = np.array([-8.0, 0.5, 2.0])
    ball = ibvs.ball_relative(c + r @ p_c, pd_w, r, c, cfg.min_depth)
    s = p_c[:2] / p_c[2]
    v, w, gains = ibvs.intercept_law(s, ball, cfg)
    fd = _image_rate(r, c, v, w, c + r @ p_c, pd_w)
    e = -s
    expected = 50.0 * e + gains.k_so * ibvs.tau_eb1(e, cfg.e_b1_norm)
    np.testing.assert_allclose(fd, expected, rtol=1e-5, atol=1e-7)
    assert gains.error_px == pytest.approx(np.linalg.norm(s) * 500.0)


def test_partitioned_rotation_cancels_translation() -> None:
    """Eq. (15): whatever translation (14) commands, s_dot = K_so tau_eb1(e_s)."""
    cfg = ControllerConfig()
    r, c = _random_pose()
    p_c = np.array([-0.3, 0.2, 1.0]) * 2.0
    pd_w = np.array([-7.0, 0.0, -1.0])
    ball = ibvs.ball_relative(c + r @ p_c, pd_w, r, c, cfg.min_depth)
    s = p_c[:2] / p_c[2]
    p_d = c + np.array([0.1, -0.2, 0.05])
    v = ibvs.partitioned_translation(np.array([0.3, 0.0, -0.2]), p_d, c, r, cfg)
    np.testing.assert_allclose(r @ v, [0.3 + 5.0, -10.0, -0.2 + 2.5], atol=1e-12)
    w, gains = ibvs.partitioned_rotation(s, ball, v, cfg)
    fd = _image_rate(r, c, v, w, c + r @ p_c, pd_w)
    np.testing.assert_allclose(fd, gains.k_so * ibvs.tau_eb1(-s, cfg.e_b1_norm), atol=1e-6)


def test_approach_term_moves_along_the_ray_only() -> None:
    """The null-space interception term does not move the image and points to the target."""
    cfg = ControllerConfig()
    r = np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])
    c = np.array([0.9, 0.0, 1.3])
    s = np.array([0.05, -0.08])
    v = ibvs.approach_velocity(np.array([0.94, 0.2, 1.1]), c, r, s, cfg)
    assert np.linalg.norm(ibvs.l_sp(s, 3.0) @ v) < 1e-12
    assert (r @ v)[0] > 0.0  # towards the goal plane
    far = ibvs.approach_velocity(np.array([5.0, 0.0, 1.3]), c, r, s, cfg)
    assert np.linalg.norm(far) == pytest.approx(cfg.approach_max_speed)


def test_ball_relative_appendix_b() -> None:
    """Appendix B: w_o is the line-of-sight rate; it is zeroed when the ball is too close."""
    r, c = _random_pose()
    p_w, v_w = c + r @ np.array([0.2, 0.1, 3.0]), np.array([-8.0, 1.0, 2.0])
    b = ibvs.ball_relative(p_w, v_w, r, c, 0.15)
    np.testing.assert_allclose(b.p_o, [0.2, 0.1, 3.0], atol=1e-12)
    radial = b.p_o * (b.p_o @ b.pd_o) / (b.p_o @ b.p_o)
    np.testing.assert_allclose(b.pd_o - radial, np.cross(b.w_o, b.p_o), atol=1e-12)
    near = ibvs.ball_relative(c + r @ np.array([0.0, 0.0, 0.1]), v_w, r, c, 0.15)
    assert np.all(near.w_o == 0.0)


def test_k_sp_pixel_matrix_divides_the_translational_gain_by_f() -> None:
    """With k_sp_pixel_matrix, (4a)'s image term acts as K_sp / f; (4b) is unchanged."""
    base = ControllerConfig(radial_compensation=False)
    pix = ControllerConfig(radial_compensation=False, k_sp_pixel_matrix=True)
    r, c = _random_pose()
    p_c = np.array([0.15, -0.1, 1.0]) * 3.0
    pd_w = np.array([-8.0, 0.5, 2.0])
    ball = ibvs.ball_relative(c + r @ p_c, pd_w, r, c, base.min_depth)
    s = p_c[:2] / p_c[2]
    v0, w0, _ = ibvs.intercept_law(s, ball, base)
    v1, w1, _ = ibvs.intercept_law(s, ball, pix)
    comp = ibvs.compensation_translation(ball)
    n = ibvs.ray_direction(s)
    comp = comp - n * float(n @ comp)
    np.testing.assert_allclose(v1 - comp, (v0 - comp) / 500.0, rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(w1, w0, rtol=1e-12)


def test_paper_config_keeps_the_paper_gains() -> None:
    """The paper profile keeps K_sp = 50, k_o = 6.77, the thresholds, beta_o and K_p."""
    from controller_service.config import paper_config

    cfg = paper_config()
    assert cfg.k_sp == (50.0, 50.0) and cfg.k_p == (50.0, 50.0, 50.0)
    assert (cfg.k_o, cfg.beta_o) == (6.77, 1.0)
    assert (cfg.e_b1_px, cfg.e_b2_px, cfg.e_b3_px) == (10.0, 100.0, 300.0)
    assert cfg.k_sp_pixel_matrix and not cfg.radial_compensation
