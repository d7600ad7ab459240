"""The compiled RK4 loops (services/rk4_jit.py) against a textbook RK4 and finite differences."""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest

from services.ballistics import drag_state_at, model_positions, rk4_nodes, rk4_to_plane
from tests.estimator.synth import G

RNG = np.random.default_rng(7)


def textbook_rk4(p: np.ndarray, v: np.ndarray, k: float, w: np.ndarray | None, tau: float,
                 m: int) -> tuple[np.ndarray, np.ndarray]:
    """The classical four-stage RK4 of y' = f(y), y = [p; v], f = [v; g - k |v| v + w x v]."""

    def f(y: np.ndarray) -> np.ndarray:
        a = G - k * np.linalg.norm(y[3:]) * y[3:]
        if w is not None:
            a = a + np.cross(w, y[3:])
        return np.concatenate((y[3:], a))

    y, dt = np.concatenate((p, v)), tau / m
    for _ in range(m):
        k1 = f(y)
        k2 = f(y + 0.5 * dt * k1)
        k3 = f(y + 0.5 * dt * k2)
        k4 = f(y + dt * k3)
        y = y + dt / 6.0 * (k1 + 2 * k2 + 2 * k3 + k4)
    return y[:3], y[3:]


@pytest.mark.parametrize("spin", [False, True])
@pytest.mark.parametrize("tau_end", [0.73, -0.41])
def test_batch_rk4_is_the_textbook_rk4(spin: bool, tau_end: float) -> None:
    """Every row and node of a batch equals the textbook RK4 of that row (to rounding)."""
    B = 6
    P0 = RNG.normal(size=(B, 3))
    V0 = RNG.normal(size=(B, 3)) * 4.0 + np.array([-8.0, 0.0, 3.0])
    k = RNG.uniform(0.0, 0.25 if tau_end > 0 else 0.05, (B, 1))  # backwards drag grows
    W = RNG.normal(size=(B, 3)) if spin else None
    dt, P, V = rk4_nodes(P0, V0, k, G, tau_end, 0.1, W)
    m = P.shape[0] - 1
    assert m == 8 if tau_end > 0 else m == 5
    assert dt == pytest.approx(tau_end / m)
    for b in range(B):
        for j in (1, m // 2, m):
            p, v = textbook_rk4(P0[b], V0[b], float(k[b, 0]), None if W is None else W[b],
                                j * dt, j)
            np.testing.assert_allclose(P[j, b], p, rtol=1e-12, atol=1e-12)
            np.testing.assert_allclose(V[j, b], v, rtol=1e-12, atol=1e-12)


@pytest.mark.parametrize("forward", [True, False])
def test_the_grid_ends_at_the_first_node_past_the_plane(forward: bool) -> None:
    """rk4_to_plane: the whole grid's nodes (the same bits), up to the first across the plane."""
    P0 = np.array([[6.0, 0.1, 1.7], [6.0, 0.1, 1.7]])
    V0 = np.array([[-8.0, 0.2, 3.3], [-8.0, 0.2, 3.4]])
    k = np.array([[0.05], [0.05]])
    point, normal = np.array([1.0, 0.0, 0.0]), np.array([1.0, 0.0, 0.0])
    if not forward:  # start beyond the plane and integrate back towards it
        P0[:, 0] = 0.2
    tau = 1.5 if forward else -1.5
    dt, P, V, f = rk4_to_plane(P0, V0, k, G, tau, 0.05, None, point, normal)
    dt_all, P_all, V_all = rk4_nodes(P0, V0, k, G, tau, 0.05)
    n = P.shape[0]
    assert dt == dt_all and n < P_all.shape[0]
    np.testing.assert_array_equal(P, P_all[:n])
    np.testing.assert_array_equal(V, V_all[:n])
    np.testing.assert_allclose(f, (P[:, 0] - point) @ normal, rtol=0, atol=1e-15)
    if forward:
        assert np.all(f[:-1] >= 0.0) and f[-1] < 0.0
    else:
        assert np.all(f[:-1] < 0.0) and f[-1] >= 0.0


def test_model_jacobian_matches_central_differences() -> None:
    """The model Jacobian (p0, v0, k and w columns) against central differences."""
    x = np.array([6.0, 0.2, 1.8, -8.0, -0.3, 3.5])
    k, w = 0.1, np.array([0.4, -1.0, 2.0])
    tau = np.linspace(-0.5, 0.0, 11)
    _, J = model_positions(x, k, w, G, tau, 0.1, True, True)
    assert J.shape == (11, 3, 10)

    def pos(th: np.ndarray) -> np.ndarray:
        return model_positions(th[:6], float(th[6]), th[7:], G, tau, 0.1, False, False)[0]

    theta = np.concatenate((x, [k], w))
    for j, h in enumerate([1e-4] * 6 + [1e-5] + [1e-4] * 3):
        d = np.eye(10)[j] * h
        num = (pos(theta + d) - pos(theta - d)) / (2 * h)
        # forward differences (steps EPS_*): relative error ~1e-5 on k, the most curved
        np.testing.assert_allclose(J[:, :, j], num, rtol=2e-5, atol=1e-6, err_msg=f"column {j}")


def test_the_compiled_single_flight_is_rk4_single_to_the_bit() -> None:
    """``drag_state_at(compiled=True)`` (the controller's predict) against ``rk4_single``.

    The same IEEE operations in the same order, in one process: the same numbers, with and
    without spin, forwards and backwards, at tau = 0.
    """
    rng = np.random.default_rng(31)
    for i in range(400):
        x = rng.normal(size=6) * np.array([1, 1, 1, 8, 8, 8])
        k = abs(float(rng.normal())) * 0.05
        w = rng.normal(size=3) if i % 2 else None
        tau = 0.0 if i % 50 == 0 else float(rng.uniform(-1.0, 1.0))
        np.testing.assert_array_equal(drag_state_at(x, k, G, tau, 0.01, w, compiled=True),
                                      drag_state_at(x, k, G, tau, 0.01, w))


def test_only_the_estimator_and_the_controller_load_numba() -> None:
    """Vision and the simulator propagate estimates without Numba.

    The controller's modules import without it, and its core (the 2 ms loop's compiled
    Eq. (7)) loads it; so does the estimator.
    """
    head = ("import sys, numpy as np\n"
            "import controller_service.service, vision_service.service, sim_service.driver\n"
            "import estimator_service.service\n"
            "from services.ballistics import ballistic_state\n"
            "from services.world import WorldConfig\n"
            "ballistic_state(np.zeros(3), np.ones(3), 0.02, np.array([0, 0, -9.81]), 0.3)\n"
            "assert 'numba' not in sys.modules, 'numba imported'\n")
    loads = {
        "controller": ("from controller_service.config import ControllerConfig\n"
                       "from controller_service.core import ControllerCore\n"
                       "from services.robot.kinematics import RobotKinematics\n"
                       "ControllerCore(ControllerConfig(), RobotKinematics(), WorldConfig())\n"),
        "estimator": ("from estimator_service.core import TrajectoryEstimator\n"
                      "TrajectoryEstimator(world=WorldConfig())\n"),
    }
    for who, code in loads.items():
        out = subprocess.run([sys.executable, "-c", head + code
                              + "assert 'numba' in sys.modules\n"],
                             capture_output=True, text=True, timeout=120)
        assert out.returncode == 0, (who, out.stderr)
