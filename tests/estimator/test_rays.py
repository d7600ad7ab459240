"""Tests of the joint history, camera rays and the ray buffer."""

from __future__ import annotations

import numpy as np
import pytest

from estimator_service.rays import (
    HistoryOrderError,
    JointHistory,
    Observation,
    OutOfHistoryError,
    RayBuffer,
    camera_ray,
)
from schemas.errors import BallCatchError


class FakeKinematics:
    """Camera at (q0, q1, q2), rotated about world z by q3, optical axis +x at q3 = 0."""

    def camera_pose(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Pose (R world<-camera, c) for the fake 7-joint vector."""
        a = q[3]
        Rz = np.array([[np.cos(a), -np.sin(a), 0], [np.sin(a), np.cos(a), 0], [0, 0, 1]])
        R0 = np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])  # x_c=-y, y_c=-z
        return Rz @ R0, np.array(q[:3], dtype=float)


def _history() -> JointHistory:
    h = JointHistory(capacity=50)
    for i in range(100):  # 2 ms samples, only the newest 50 kept
        t = 0.002 * i
        h.push(t, np.array([0.9, t, 1.3, 0.1 * t, 0, 0, 0]))
    return h


def test_interpolation_is_linear_between_samples() -> None:
    """Q at a time between two samples is the linear blend; the oldest samples are dropped."""
    h = _history()
    assert len(h) == 50
    q = h.interpolate(0.1501)
    np.testing.assert_allclose(q[1], 0.1501, atol=1e-12)
    np.testing.assert_allclose(q[3], 0.01501, atol=1e-12)
    t0, t1 = h.span()
    assert t0 == pytest.approx(0.1) and t1 == pytest.approx(0.198)


def test_times_outside_history_raise_a_specific_error() -> None:
    """A stale or future exposure time raises OutOfHistoryError (a BallCatchError)."""
    h = _history()
    for t in (0.05, 0.2):
        with pytest.raises(OutOfHistoryError):
            h.interpolate(t)
    assert issubclass(OutOfHistoryError, BallCatchError)
    with pytest.raises(OutOfHistoryError):
        JointHistory().interpolate(0.0)
    with pytest.raises(HistoryOrderError):
        h.push(0.1, np.zeros(7))


def test_camera_ray_points_at_the_image_point() -> None:
    """The ray of (X, Y) from the interpolated pose passes through the projected point."""
    h = _history()
    obs = camera_ray(h, FakeKinematics(), 0.17, 0.1, -0.05)
    assert isinstance(obs, Observation)
    np.testing.assert_allclose(obs.c, [0.9, 0.17, 1.3], atol=1e-12)
    q = obs.R.T @ (obs.c + 3.0 * obs.direction() - obs.c)
    np.testing.assert_allclose(q[:2] / q[2], [0.1, -0.05], atol=1e-12)


def test_ray_buffer_basis_is_orthonormal_and_perpendicular() -> None:
    """U rows are unit, orthogonal to each other and to the ray; r = c + R s~."""
    buf = RayBuffer(capacity=10)
    rng = np.random.default_rng(0)
    R = np.linalg.qr(rng.normal(size=(3, 3)))[0]
    R = R * np.sign(np.linalg.det(R))
    for i in range(25):
        buf.append(Observation(t=float(i), c=rng.normal(size=3), R=R, s=(0.1 * i % 0.3, -0.2)))
    assert buf.n == 10 and buf.t[0] == 15.0
    for k in range(buf.n):
        M = np.vstack((buf.U[k], buf.d[k]))
        np.testing.assert_allclose(M @ M.T, np.eye(3), atol=1e-12)
        np.testing.assert_allclose(np.cross(buf.r[k] - buf.c[k], buf.d[k]), 0.0, atol=1e-12)
