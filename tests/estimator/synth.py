"""Synthetic rays for the estimator tests (noise-free unless asked)."""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
import numpy.typing as npt

from ballcatch.bench.estimator import look_at
from estimator_service.rays import Observation

FloatArray = npt.NDArray[np.float64]
G = np.array([0.0, 0.0, -9.81])


def parabola(p0: FloatArray, v0: FloatArray, g: FloatArray = G) -> Callable[[float], FloatArray]:
    """Eq. (9) as a function of time (t = 0 at p0)."""
    return lambda t: p0 + v0 * t + 0.5 * g * t * t


def observe(
    traj: Callable[[float], FloatArray],
    times: FloatArray,
    camera: Callable[[float], FloatArray] | None = None,
    sigma: float = 0.0,
    seed: int = 0,
    off_axis: float = 0.02,
) -> list[Observation]:
    """Observations of traj at times from a camera (default: moving 0.5 m/s along +y).

    The camera looks at a point slightly off the ball (so X, Y are not zero) and the image
    point gets Gaussian noise ``sigma`` in normalised units.
    """
    rng = np.random.default_rng(seed)
    cam = camera if camera is not None else (lambda t: np.array([0.9, 0.5 * t, 1.3 + 0.2 * t]))
    out = []
    for t in times:
        p, c = traj(float(t)), cam(float(t))
        R = look_at(c, p + off_axis * np.array([0.0, np.sin(7 * t), np.cos(5 * t)]))
        q = R.T @ (p - c)
        X, Y = q[0] / q[2] + rng.normal(0, sigma), q[1] / q[2] + rng.normal(0, sigma)
        out.append(Observation(t=float(t), c=c, R=R, s=(float(X), float(Y))))
    return out
