"""Fakes for the controller tests: a gantry-wrist robot, a perfect estimate, a ball."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

Arr = npt.NDArray[np.float64]

R_HOME = np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])
"""World <- camera at home: optical axis world +x, camera x = world -y, y = world -z."""
G = np.array([0.0, 0.0, -9.81])


def rot(axis: int, a: float) -> Arr:
    """Elementary rotation about x (0), y (1) or z (2)."""
    c, s = np.cos(a), np.sin(a)
    if axis == 0:
        return np.array([[1, 0, 0], [0, c, -s], [0, s, c]])
    if axis == 1:
        return np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]])
    return np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])


class FakeKinematics:
    """q = [track y, x, y, z, yaw, pitch, roll]: camera c = base + (x, track + y, z).

    R_wc = Rz(yaw) Ry(pitch) Rx(roll) R_HOME; analytic Jacobian in world axes. The track
    and the y slide do the same thing (redundancy); pitch = +-pi/2 is a singularity.
    """

    def __init__(self) -> None:
        """Limits roughly of the real robot's order of magnitude."""
        self.nq = 7
        self.base = np.array([0.9, 0.0, 1.3])
        self.q_min = np.array([-1.0, -0.6, -0.8, -0.7, -2.5, -1.5, -2.5])
        self.q_max = -self.q_min
        self.qd_max = np.array([1.0, 2.5, 2.5, 2.5, 6.0, 6.0, 6.0])
        self.qdd_max = np.array([3.0, 25.0, 25.0, 25.0, 60.0, 60.0, 60.0])
        self.home_q = np.zeros(7)

    def camera_pose(self, q: Arr) -> tuple[Arr, Arr]:
        """(R_wc, c_w)."""
        r = rot(2, q[4]) @ rot(1, q[5]) @ rot(0, q[6]) @ R_HOME
        c = self.base + np.array([q[1], q[0] + q[2], q[3]])
        return r, c

    def camera_jacobian(self, q: Arr) -> Arr:
        """(6, 7) [v; w] in world axes."""
        j = np.zeros((6, 7))
        j[1, 0] = 1.0
        j[0, 1] = j[1, 2] = j[2, 3] = 1.0
        rz = rot(2, q[4])
        j[3:, 4] = [0.0, 0.0, 1.0]
        j[3:, 5] = rz @ np.array([0.0, 1.0, 0.0])
        j[3:, 6] = rz @ rot(1, q[5]) @ np.array([1.0, 0.0, 0.0])
        return j


@dataclass(frozen=True)
class Ball:
    """Drag-free ball: p(t) = p0 + v0 (t - t0) + g (t - t0)^2 / 2."""

    p0: Arr
    v0: Arr
    t0: float

    def state(self, t: float) -> tuple[Arr, Arr]:
        """(p, v) at t."""
        tau = t - self.t0
        return self.p0 + self.v0 * tau + 0.5 * G * tau**2, self.v0 + G * tau

    def crossing(self, x_plane: float) -> tuple[Arr, float]:
        """(point, time) where x = x_plane."""
        tau = (x_plane - self.p0[0]) / self.v0[0]
        return self.state(self.t0 + tau)[0], self.t0 + tau

    @staticmethod
    def aimed(release: Arr, arrival: Arr, flight: float, t0: float) -> Ball:
        """The ball leaving ``release`` at t0 that reaches ``arrival`` after ``flight`` s."""
        v0 = (arrival - release - 0.5 * G * flight**2) / flight
        return Ball(p0=release, v0=v0, t0=t0)


@dataclass(frozen=True)
class FakeEstimate:
    """An EstimateResult-like object computed from the true (or a perturbed) ball."""

    valid: bool
    p0: Arr
    v0: Arr
    t_ref: float
    drag_k: float
    catch_point: Arr | None
    catch_time: float | None
    stable_paper: bool
    stable_cov: bool
    free_flight: bool = True  # the fit's samples are the ball's free flight

    def predict(self, t: float) -> tuple[Arr, Arr]:
        """(p, v) at t (drag-free)."""
        tau = t - self.t_ref
        return self.p0 + self.v0 * tau + 0.5 * G * tau**2, self.v0 + G * tau

    @staticmethod
    def of(ball: Ball, x_plane: float, stable: bool, offset: Arr | None = None) -> FakeEstimate:
        """Estimate of ``ball`` (its start shifted by ``offset``)."""
        p0 = ball.p0 + (np.zeros(3) if offset is None else offset)
        b = Ball(p0=p0, v0=ball.v0, t0=ball.t0)
        point, time = b.crossing(x_plane)
        return FakeEstimate(True, p0, ball.v0, ball.t0, 0.0, point, time, stable, stable)


def project(p_w: Arr, r_wc: Arr, c_w: Arr) -> tuple[Arr, float]:
    """Normalised image coordinates and depth of a world point."""
    pc = r_wc.T @ (p_w - c_w)
    return pc[:2] / pc[2], float(pc[2])
