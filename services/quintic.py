"""Eq. (12)-(13): the fifth-order polynomial from one state to another at t_f.

Shared: the controller's catch and return, and the simulated pitcher's glove path.

The paper writes p(t) = a5 t^5 + ... + a0 with absolute time and a 6x6 system per axis;
here the same polynomial is written in local time tau = t - t_i (better conditioned) and
solved in closed form. Works per axis for any dimension (Cartesian (3,) or joints (7,)).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from schemas.errors import BallCatchError

Arr = npt.NDArray[np.float64]


class PlanningError(BallCatchError):
    """A trajectory could not be planned (bad times or shapes)."""


@dataclass(frozen=True)
class Quintic:
    """p(t) = sum_h c_h (t - t_i)^h, h = 0..5, per axis; rests at p_f after t_f.

    Attributes:
        t_i: start time [s].
        t_f: end time [s] (t_f > t_i).
        coeffs: (6, dim) coefficients c_0..c_5 in local time.
    """

    t_i: float
    t_f: float
    coeffs: Arr

    @staticmethod
    def plan(
        t_i: float,
        t_f: float,
        p_i: Arr,
        v_i: Arr,
        a_i: Arr,
        p_f: Arr,
        v_f: Arr | None = None,
        a_f: Arr | None = None,
        min_duration: float = 1e-3,
    ) -> Quintic:
        """Solve Eq. (12)-(13) for the six boundary conditions of every axis.

        If t_f - t_i < ``min_duration`` the end time is pushed to t_i + min_duration (the
        arrival is late but the path stays bounded; the caller may log it).
        """
        p_i, v_i, a_i, p_f = (np.asarray(x, dtype=np.float64) for x in (p_i, v_i, a_i, p_f))
        v_f = np.zeros_like(p_f) if v_f is None else np.asarray(v_f, dtype=np.float64)
        a_f = np.zeros_like(p_f) if a_f is None else np.asarray(a_f, dtype=np.float64)
        if not (p_i.shape == v_i.shape == a_i.shape == p_f.shape == v_f.shape == a_f.shape):
            raise PlanningError(
                f"boundary conditions of different shapes: {p_i.shape}, {p_f.shape}"
            )
        if min_duration <= 0.0 or not np.isfinite(t_i) or not np.isfinite(t_f):
            raise PlanningError(f"bad times t_i={t_i}, t_f={t_f}, min_duration={min_duration}")
        t_f = max(t_f, t_i + min_duration)
        T = t_f - t_i
        h = p_f - p_i
        c3 = (20.0 * h - (8.0 * v_f + 12.0 * v_i) * T - (3.0 * a_i - a_f) * T**2) / (2.0 * T**3)
        c4 = (-30.0 * h + (14.0 * v_f + 16.0 * v_i) * T + (3.0 * a_i - 2.0 * a_f) * T**2) / (
            2.0 * T**4
        )
        c5 = (12.0 * h - 6.0 * (v_f + v_i) * T + (a_f - a_i) * T**2) / (2.0 * T**5)
        coeffs = np.stack([p_i, v_i, 0.5 * a_i, c3, c4, c5])
        return Quintic(t_i=t_i, t_f=t_f, coeffs=coeffs)

    def evaluate(self, t: float) -> tuple[Arr, Arr, Arr]:
        """(p, v, a) at time t (Eq. (12), (13a), (13b)); clamped to [t_i, t_f].

        Before t_i the start position is returned with the start velocity/acceleration;
        after t_f the end state.
        """
        tau = min(max(t - self.t_i, 0.0), self.t_f - self.t_i)
        c = self.coeffs
        p = c[0] + tau * (c[1] + tau * (c[2] + tau * (c[3] + tau * (c[4] + tau * c[5]))))
        v = c[1] + tau * (2 * c[2] + tau * (3 * c[3] + tau * (4 * c[4] + tau * 5 * c[5])))
        a = 2 * c[2] + tau * (6 * c[3] + tau * (12 * c[4] + tau * 20 * c[5]))
        return (
            np.asarray(p, dtype=np.float64),
            np.asarray(v, dtype=np.float64),
            np.asarray(a, dtype=np.float64),
        )

    @property
    def end(self) -> Arr:
        """The final position p_f."""
        return self.evaluate(self.t_f)[0]


def paper_system(t_i: float, t_f: float) -> Arr:
    """The 6x6 matrix of the paper's linear system (section 4.2), absolute time.

    Rows: p(t_i), p(t_f), v(t_i), v(t_f), a(t_i), a(t_f); columns a5..a0. Used in tests
    to check the closed form against the printed system.
    """

    def rows(t: float) -> list[list[float]]:
        return [
            [t**5, t**4, t**3, t**2, t, 1.0],
            [5 * t**4, 4 * t**3, 3 * t**2, 2 * t, 1.0, 0.0],
            [20 * t**3, 12 * t**2, 6 * t, 2.0, 0.0, 0.0],
        ]

    ri, rf = rows(t_i), rows(t_f)
    return np.array([ri[0], rf[0], ri[1], rf[1], ri[2], rf[2]])


def rest_to_rest_duration(delta: Arr, v_max: Arr, a_max: Arr, t_min: float) -> float:
    """Shortest duration of a rest-to-rest quintic over ``delta`` within the limits.

    A rest-to-rest quintic peaks at 1.875 |h| / T in velocity and 5.7735 |h| / T^2 in
    acceleration.
    """
    d = np.abs(np.asarray(delta, dtype=np.float64))
    t_v = float(np.max(1.875 * d / v_max))
    t_a = float(np.max(np.sqrt(5.7735 * d / a_max)))
    return max(t_min, t_v, t_a)
