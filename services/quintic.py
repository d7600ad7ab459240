"""Eq. (12)-(13): the fifth-order polynomial from one state to another at t_f.

Shared: the controller's catch and return, and the simulated pitcher's glove path.

The paper writes p(t) = a5 t^5 + ... + a0 with absolute time and a 6x6 system per axis;
here the same polynomial is written in local time tau = t - t_i (better conditioned) and
solved in closed form. Works per axis for any dimension (Cartesian (3,) or joints (7,)).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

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
    # the coefficients per axis as floats: the polynomial in float arithmetic is the same
    # numbers as numpy's on the arrays (the same operations in the same order), at a
    # fraction of the cost for 3 to 7 axes (the controller's 2 ms loop evaluates it each step)
    _axes: tuple[tuple[float, ...], ...] = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        """Keep the coefficients per axis as floats for :meth:`evaluate`."""
        cols = np.asarray(self.coeffs, dtype=np.float64).reshape(6, -1).T.tolist()
        object.__setattr__(self, "_axes", tuple(tuple(c) for c in cols))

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
        if min_duration <= 0.0 or not math.isfinite(t_i) or not math.isfinite(t_f):
            raise PlanningError(f"bad times t_i={t_i}, t_f={t_f}, min_duration={min_duration}")
        t_f = max(t_f, t_i + min_duration)
        T = t_f - t_i
        T2, T3, T4, T5 = T**2, T**3, T**4, T**5
        pil, vil, ail = p_i.ravel().tolist(), v_i.ravel().tolist(), a_i.ravel().tolist()
        c2, c3, c4, c5 = [], [], [], []
        # per axis in floats: the closed form's operations in numpy's order, so the same bits
        for pi, vi, ai, pf, vf, af in zip(pil, vil, ail, p_f.ravel().tolist(),
                                          v_f.ravel().tolist(), a_f.ravel().tolist(),
                                          strict=True):
            h = pf - pi
            c2.append(0.5 * ai)
            c3.append((20.0 * h - (8.0 * vf + 12.0 * vi) * T - (3.0 * ai - af) * T2)
                      / (2.0 * T3))
            c4.append((-30.0 * h + (14.0 * vf + 16.0 * vi) * T + (3.0 * ai - 2.0 * af) * T2)
                      / (2.0 * T4))
            c5.append((12.0 * h - 6.0 * (vf + vi) * T + (af - ai) * T2) / (2.0 * T5))
        coeffs = np.array([pil, vil, c2, c3, c4, c5], dtype=np.float64).reshape(
            (6, *p_i.shape))
        return Quintic(t_i=t_i, t_f=t_f, coeffs=coeffs)

    def evaluate(self, t: float) -> tuple[Arr, Arr, Arr]:
        """(p, v, a) at time t (Eq. (12), (13a), (13b)); clamped to [t_i, t_f].

        Before t_i the start position is returned with the start velocity/acceleration;
        after t_f the end state.
        """
        tau = min(max(t - self.t_i, 0.0), self.t_f - self.t_i)
        p, v, a = [], [], []
        for c0, c1, c2, c3, c4, c5 in self._axes:  # Horner, as on the arrays before
            p.append(c0 + tau * (c1 + tau * (c2 + tau * (c3 + tau * (c4 + tau * c5)))))
            v.append(c1 + tau * (2 * c2 + tau * (3 * c3 + tau * (4 * c4 + tau * 5 * c5))))
            a.append(2 * c2 + tau * (6 * c3 + tau * (12 * c4 + tau * 20 * c5)))
        shape = self.coeffs.shape[1:]
        return (
            np.reshape(np.array(p, dtype=np.float64), shape),
            np.reshape(np.array(v, dtype=np.float64), shape),
            np.reshape(np.array(a, dtype=np.float64), shape),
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
