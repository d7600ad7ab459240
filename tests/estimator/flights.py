"""Synthetic flights with drag and spin seen by a catcher's camera looking back along them.

The physics is written here, apart from the estimator's propagators: a = g - k |v| v + w x v
integrated by SciPy's DOP853 (rtol = atol = 1e-11). The camera sits where a catcher would be:
0.3-0.6 m beyond the point where the flight ends, moving 0.2-0.4 m sideways during the
flight and looking at the ball (pinhole, ``focal_px``, Gaussian pixel noise). The goal plane
goes through the ball's position at the end of the flight, its normal against the horizontal
velocity there, so the true catch point and time are the flight's end.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import numpy.typing as npt
from scipy.integrate import solve_ivp

from estimator_service.rays import Observation
from services.world import GoalPlane, WorldConfig

FloatArray = npt.NDArray[np.float64]
G = np.array([0.0, 0.0, -9.81])


@dataclass(frozen=True)
class Flight:
    """One observed flight: samples, the goal plane and the truth at the plane."""

    times: FloatArray  # [s] (n,)
    positions: FloatArray  # [m] (n, 3) true ball positions
    cameras: FloatArray  # [m] (n, 3) camera origins
    rotations: FloatArray  # (n, 3, 3) world <- OpenCV camera
    pixels: FloatArray  # [px] (n, 2) noisy measurements
    focal_px: float
    principal: tuple[float, float]
    goal_point: FloatArray  # [m] (3,)
    goal_normal: FloatArray  # (3,)
    catch_point: FloatArray  # [m] (3,) truth
    catch_time: float  # [s] truth

    def world(self) -> WorldConfig:
        """The standard world with this flight's goal plane."""
        return WorldConfig(goal=GoalPlane(point=tuple(self.goal_point),
                                          normal=tuple(self.goal_normal)))

    def observations(self) -> list[Observation]:
        """The samples as estimator observations (normalised image coordinates)."""
        cu, cv = self.principal
        return [
            Observation(
                t=float(t), c=c, R=R, s=(float((u - cu) / self.focal_px),
                                         float((v - cv) / self.focal_px)),
            )
            for t, c, R, (u, v) in zip(
                self.times, self.cameras, self.rotations, self.pixels, strict=True
            )
        ]


def integrate(
    p0: FloatArray, v0: FloatArray, k: float, w: FloatArray, times: FloatArray
) -> tuple[FloatArray, FloatArray]:
    """Positions and velocities at ``times`` (ascending, >= 0) of a = g - k |v| v + w x v."""

    def rhs(_t: float, y: FloatArray) -> FloatArray:
        v = y[3:]
        return np.concatenate((v, G - k * np.linalg.norm(v) * v + np.cross(w, v)))

    sol = solve_ivp(rhs, (0.0, float(times[-1])), np.concatenate((p0, v0)), method="DOP853",
                    t_eval=times, rtol=1e-11, atol=1e-11)
    return sol.y[:3].T, sol.y[3:].T


def look_at(c: FloatArray, target: FloatArray) -> FloatArray:
    """World <- OpenCV camera rotation with the optical axis from c to target (y down)."""
    z = (target - c) / np.linalg.norm(target - c)
    x = np.cross(z, np.array([0.0, 0.0, 1.0]))
    x /= np.linalg.norm(x)
    return np.column_stack((x, np.cross(z, x), z))


def make_flight(
    seed: int,
    duration: float,
    k: float,
    spin_accel: float = 0.0,
    heading: float | None = None,
    fps: float = 146.0,
    focal_px: float = 600.0,
    sigma_px: float = 0.2,
) -> Flight:
    """A seeded flight of ``duration`` s with drag ``k`` [1/m] and a Magnus term.

    ``spin_accel`` [m/s^2] is the size of w x v at release (w perpendicular to the release
    velocity, random direction); ``heading`` the horizontal direction of the flight [rad]
    (random if None).
    """
    rng = np.random.default_rng(seed)
    hd = rng.uniform(-np.pi, np.pi) if heading is None else heading
    u = np.array([np.cos(hd), np.sin(hd), 0.0])
    p0 = np.array([rng.uniform(-1, 1), rng.uniform(-1, 1), rng.uniform(0.9, 1.4)])
    rng_m = rng.uniform(2.5, 6.0)  # [m] horizontal range
    dz = rng.uniform(-0.4, 0.3)
    v0 = (rng_m / duration) * u + np.array([0.0, 0.0, (dz + 0.5 * 9.81 * duration**2) / duration])
    w = np.zeros(3)
    if spin_accel > 0.0:
        a = rng.normal(size=3)
        a -= v0 * (a @ v0) / (v0 @ v0)
        w = a / np.linalg.norm(a) * spin_accel / np.linalg.norm(v0)
    n = int(duration * fps)
    times = (np.arange(n) + rng.uniform(0, 1)) / fps
    times = times[times < duration]
    P, _ = integrate(p0, v0, k, w, np.append(times, duration))
    p_end = P[-1]
    _, Vend = integrate(p0, v0, k, w, np.array([duration]))
    vh = Vend[0] * np.array([1.0, 1.0, 0.0])
    uh = vh / np.linalg.norm(vh)
    side = np.cross(np.array([0.0, 0.0, 1.0]), uh)
    c_end = p_end + rng.uniform(0.3, 0.6) * uh + rng.uniform(-0.15, 0.15) * side
    c_end[2] += rng.uniform(-0.15, 0.15)
    move = rng.uniform(0.2, 0.4) * (side * rng.choice([-1.0, 1.0]) + 0.3 * rng.normal(size=3))
    cams, rots, pix = [], [], []
    principal = (300.0, 200.0)
    for t, p in zip(times, P[:-1], strict=True):
        s = t / duration
        c = c_end - move * (1.0 - s * s * (3.0 - 2.0 * s))
        R = look_at(c, p + 0.03 * rng.normal(size=3))
        q = R.T @ (p - c)
        uv = focal_px * q[:2] / q[2] + np.array(principal) + rng.normal(0.0, sigma_px, 2)
        cams.append(c)
        rots.append(R)
        pix.append(uv)
    return Flight(
        times=times, positions=P[:-1], cameras=np.array(cams), rotations=np.array(rots),
        pixels=np.array(pix), focal_px=focal_px, principal=principal,
        goal_point=p_end, goal_normal=-uh, catch_point=p_end, catch_time=duration,
    )
