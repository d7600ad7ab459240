"""Tests of Eq. (12)-(13): the quintic."""

from __future__ import annotations

import numpy as np
import pytest

from services.quintic import PlanningError, Quintic, paper_system, rest_to_rest_duration

RNG = np.random.default_rng(11)


@pytest.mark.parametrize("trial", range(5))
def test_six_boundary_conditions(trial: int) -> None:
    """p, v, a equal the start state at t_i and (p_f, 0, 0) at t_f, on every axis."""
    t_i, t_f = RNG.uniform(0, 2), 0.0
    t_f = t_i + RNG.uniform(0.05, 1.0)
    p_i, v_i, a_i, p_f = (RNG.normal(size=3) for _ in range(4))
    qn = Quintic.plan(t_i, t_f, p_i, v_i, a_i, p_f)
    for got, want in zip(qn.evaluate(t_i), (p_i, v_i, a_i), strict=True):
        np.testing.assert_allclose(got, want, atol=1e-10)
    for got, want in zip(qn.evaluate(t_f), (p_f, 0 * p_f, 0 * p_f), strict=True):
        np.testing.assert_allclose(got, want, atol=1e-8)


def test_matches_the_papers_linear_system() -> None:
    """The closed form equals the solution of the paper's 6x6 system in absolute time."""
    t_i, t_f = 0.4, 0.9
    p_i, v_i, a_i, p_f = np.array([0.9]), np.array([0.5]), np.array([-2.0]), np.array([1.3])
    a = np.linalg.solve(paper_system(t_i, t_f), [p_i[0], p_f[0], v_i[0], 0, a_i[0], 0])
    qn = Quintic.plan(t_i, t_f, p_i, v_i, a_i, p_f)
    for t in np.linspace(t_i, t_f, 7):
        p_paper = np.polyval(a, t)
        v_paper = np.polyval(np.polyder(a), t)
        p, v, _ = qn.evaluate(t)
        assert p[0] == pytest.approx(p_paper, abs=1e-9)
        assert v[0] == pytest.approx(v_paper, abs=1e-7)


def test_derivatives_are_consistent() -> None:
    """Velocity and acceleration are the time derivatives of position (finite differences)."""
    qn = Quintic.plan(0.0, 0.7, np.zeros(7), np.ones(7), -np.ones(7), np.arange(7.0))
    h = 1e-6
    for t in (0.1, 0.35, 0.6):
        p1, v1, _ = qn.evaluate(t - h)
        p2, v2, _ = qn.evaluate(t + h)
        _, v, a = qn.evaluate(t)
        np.testing.assert_allclose((p2 - p1) / (2 * h), v, atol=1e-5)
        np.testing.assert_allclose((v2 - v1) / (2 * h), a, atol=1e-4)


def test_short_horizon_guard_and_clamping() -> None:
    """t_f - t_i below the minimum is extended; after t_f the plan rests at p_f."""
    qn = Quintic.plan(
        1.0, 1.001, np.zeros(3), np.zeros(3), np.zeros(3), np.ones(3), min_duration=0.05
    )
    assert qn.t_f == pytest.approx(1.05)
    p, v, a = qn.evaluate(5.0)
    np.testing.assert_allclose(p, 1.0)
    assert np.all(v == 0) and np.all(a == 0)
    with pytest.raises(PlanningError):
        Quintic.plan(0.0, 1.0, np.zeros(3), np.zeros(2), np.zeros(3), np.ones(3))
    with pytest.raises(PlanningError):
        Quintic.plan(0.0, float("nan"), np.zeros(3), np.zeros(3), np.zeros(3), np.ones(3))


def test_rest_to_rest_duration_respects_limits() -> None:
    """The minimal duration keeps the sampled velocity and acceleration within the limits."""
    d = np.array([0.5, -2.0, 1.0])
    vm, am = np.array([1.0, 2.0, 3.0]), np.array([3.0, 7.0, 9.0])
    t = rest_to_rest_duration(d, vm, am, 0.1)
    qn = Quintic.plan(0.0, t, np.zeros(3), np.zeros(3), np.zeros(3), d)
    ts = np.linspace(0, t, 2001)
    v = np.array([qn.evaluate(x)[1] for x in ts])
    a = np.array([qn.evaluate(x)[2] for x in ts])
    assert np.all(np.abs(v) <= vm * (1 + 1e-6)) and np.all(np.abs(a) <= am * (1 + 1e-4))
    assert np.max(np.abs(v) / vm) > 0.99 or np.max(np.abs(a) / am) > 0.99


def test_closed_form_equals_the_six_by_six_boundary_system() -> None:
    """The closed form of Eq. (12)-(13) solves the 6x6 system of the six boundary states."""
    rng = np.random.default_rng(3)
    for _ in range(20):
        T = float(rng.uniform(0.05, 2.0))
        p0, v0, a0, p1, v1, a1 = (rng.normal(size=3) for _ in range(6))
        m = np.array([
            [1, 0, 0, 0, 0, 0],
            [0, 1, 0, 0, 0, 0],
            [0, 0, 2, 0, 0, 0],
            [1, T, T**2, T**3, T**4, T**5],
            [0, 1, 2 * T, 3 * T**2, 4 * T**3, 5 * T**4],
            [0, 0, 2, 6 * T, 12 * T**2, 20 * T**3],
        ], dtype=np.float64)
        want = np.linalg.solve(m, np.stack([p0, v0, a0, p1, v1, a1]))
        got = Quintic.plan(0.0, T, p0, v0, a0, p1, v1, a1).coeffs
        np.testing.assert_allclose(got, want, rtol=1e-9, atol=1e-9)
