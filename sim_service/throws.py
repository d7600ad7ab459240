"""Throws: the ballistic model with quadratic drag, the shooting solver and the throw generator.

A throw is fixed by its release point, the point where it crosses the goal plane and the flight
time to that plane. The release velocity that makes the ball (with drag, a = g - k |v| v) reach
the arrival point at exactly the flight time is found by a shooting method (Newton on the ODE,
DESIGN.md section 7). World frame, z up, SI units.
"""

from __future__ import annotations

from typing import Annotated

import numpy as np
import numpy.typing as npt
from pydantic import Field, model_validator
from scipy.integrate import solve_ivp
from scipy.optimize import root

from schemas.base import FrozenModel, Vec3
from schemas.errors import BallCatchError
from schemas.throw import ThrowConditions

FloatArray = npt.NDArray[np.float64]

GRAVITY: Vec3 = (0.0, 0.0, -9.81)  # [m/s^2] world z up
DRAG_K = 0.0213  # [1/m] rho Cd A / (2 m) for the 6 cm, 150 g ball (DESIGN.md section 5)


class ThrowError(BallCatchError):
    """A throw could not be built (no convergence, or a release speed no pitcher reaches)."""


class ThrowSpec(FrozenModel):
    """One throw, fully determined: where and how the ball leaves the pitcher's hand."""

    seed: int | None
    release_pos: Vec3  # [m] world, ball centre at release
    release_vel: Vec3  # [m/s] world
    arrival_point: Vec3  # [m] nominal crossing of the goal plane
    flight_time: float  # [s] release -> goal plane (nominal, with drag)
    drag_k: float  # [1/m]
    windup_s: float  # [s] pitcher's wind-up before release
    # what the scene is like during this throw (light, blur, noise, frame drops, ball
    # radius) and the values drawn for it; None: the simulator's config as it is
    conditions: ThrowConditions | None = None


class ThrowDistribution(FrozenModel):
    """The throw distribution; the defaults are the standard campaign of DESIGN.md section 7.

    The release x is ``camera_home_x`` plus the release distance; the release lateral offset is
    relative to the camera's home y (= 0); arrival points are uniform over a window of the goal
    plane x = ``goal_plane_x``.
    """

    camera_home_x: float = 0.90  # [m] x of the camera at the home pose
    release_distance_min: Annotated[float, Field(gt=0.5, le=20.0)] = 6.0  # [m] from camera home
    release_distance_max: Annotated[float, Field(gt=0.5, le=20.0)] = 6.5  # [m] from camera home
    release_height_min: Annotated[float, Field(gt=0.0, le=4.0)] = 1.6  # [m] world z
    release_height_max: Annotated[float, Field(gt=0.0, le=4.0)] = 2.0  # [m] world z
    release_lateral_max: Annotated[float, Field(ge=0.0, le=3.0)] = 0.3  # [m] |y| at release
    flight_time_min: Annotated[float, Field(gt=0.1, le=5.0)] = 0.7  # [s] release -> goal plane
    flight_time_max: Annotated[float, Field(gt=0.1, le=5.0)] = 0.9  # [s]
    arrival_y_min: Annotated[float, Field(ge=-5.0, le=5.0)] = -0.5  # [m] on the goal plane
    arrival_y_max: Annotated[float, Field(ge=-5.0, le=5.0)] = 0.5  # [m]
    arrival_z_min: Annotated[float, Field(ge=0.0, le=5.0)] = 0.9  # [m]
    arrival_z_max: Annotated[float, Field(ge=0.0, le=5.0)] = 1.7  # [m]
    goal_plane_x: float = 1.0  # [m] goal plane x = const, normal +x
    drag_k: Annotated[float, Field(ge=0.0, le=1.0)] = DRAG_K  # [1/m] quadratic drag constant
    windup_s: Annotated[float, Field(ge=0.0, le=5.0)] = 0.4  # [s] pitcher's wind-up
    gravity: Vec3 = GRAVITY  # [m/s^2]

    @model_validator(mode="after")
    def _ranges(self) -> ThrowDistribution:
        for lo, hi in (
            ("release_distance_min", "release_distance_max"),
            ("release_height_min", "release_height_max"),
            ("flight_time_min", "flight_time_max"),
            ("arrival_y_min", "arrival_y_max"),
            ("arrival_z_min", "arrival_z_max"),
        ):
            if getattr(self, lo) > getattr(self, hi):
                raise ValueError(f"{lo} must not exceed {hi}")
        if self.camera_home_x + self.release_distance_min <= self.goal_plane_x:
            raise ValueError("release_distance_min puts the release behind the goal plane")
        return self


def ballistic_accel(v: FloatArray, k: float, g: FloatArray) -> FloatArray:
    """Acceleration of the ball with quadratic drag: a = g - k |v| v.

    Args:
        v: velocity [m/s], shape (..., 3).
        k: drag constant rho Cd A / (2 m) [1/m].
        g: gravity vector [m/s^2], shape (3,).

    Returns:
        The acceleration [m/s^2], same shape as ``v``.
    """
    speed = np.sqrt(np.sum(v * v, axis=-1, keepdims=True))  # [m/s]
    return np.asarray(np.asarray(g, dtype=np.float64) - k * speed * v, np.float64)


def _rhs(_t: float, y: FloatArray, k: float, g: FloatArray) -> FloatArray:
    return np.concatenate((y[3:], ballistic_accel(y[3:], k, g)))


def propagate(
    p0: FloatArray, v0: FloatArray, k: float, g: FloatArray, t: float
) -> tuple[FloatArray, FloatArray]:
    """Position and velocity after ``t`` seconds (negative: backwards) under drag and gravity.

    Integrated with DOP853 at rtol = atol = 1e-12.

    Args:
        p0: initial position [m] (3,).
        v0: initial velocity [m/s] (3,).
        k: drag constant [1/m].
        g: gravity [m/s^2] (3,).
        t: elapsed time [s].

    Returns:
        (p, v) at time t.
    """
    y0 = np.concatenate((np.asarray(p0, np.float64), np.asarray(v0, np.float64)))
    if t == 0.0:
        return y0[:3].copy(), y0[3:].copy()
    g_arr = np.asarray(g, np.float64)
    sol = solve_ivp(_rhs, (0.0, t), y0, method="DOP853", rtol=1e-12, atol=1e-12, args=(k, g_arr))
    y = sol.y[:, -1]
    return np.array(y[:3]), np.array(y[3:])


def sample_trajectory(
    p0: FloatArray, v0: FloatArray, k: float, g: FloatArray, times: FloatArray
) -> tuple[FloatArray, FloatArray]:
    """Positions and velocities at the sorted, non-negative ``times`` after release.

    Args:
        p0: initial position [m] (3,).
        v0: initial velocity [m/s] (3,).
        k: drag constant [1/m].
        g: gravity [m/s^2] (3,).
        times: sample times after release [s], sorted ascending, (n,).

    Returns:
        (P, V), each (n, 3).
    """
    times = np.asarray(times, np.float64)
    y0 = np.concatenate((np.asarray(p0, np.float64), np.asarray(v0, np.float64)))
    t_end = float(max(times[-1], 1e-9))
    sol = solve_ivp(
        _rhs,
        (0.0, t_end),
        y0,
        method="DOP853",
        rtol=1e-12,
        atol=1e-12,
        args=(k, np.asarray(g, np.float64)),
        t_eval=times,
    )
    return np.array(sol.y[:3].T), np.array(sol.y[3:].T)


def vacuum_release_velocity(
    p_release: FloatArray, p_arrival: FloatArray, flight_time: float, g: FloatArray
) -> FloatArray:
    """Drag-free release velocity reaching ``p_arrival`` after ``flight_time``: Eq. (9) inverted."""
    return (np.asarray(p_arrival) - np.asarray(p_release)) / flight_time - 0.5 * np.asarray(
        g
    ) * flight_time


def solve_release_velocity(
    p_release: FloatArray,
    p_arrival: FloatArray,
    flight_time: float,
    k: float,
    g: FloatArray,
    tol: float = 1e-9,
) -> FloatArray:
    """Release velocity so that the ball with drag is at ``p_arrival`` exactly at ``flight_time``.

    Shooting method: the root of p(flight_time; v0) - p_arrival in v0, solved by MINPACK's
    hybrid Newton method from the drag-free solution.

    Args:
        p_release: release position [m] (3,).
        p_arrival: arrival point [m] (3,).
        flight_time: time of flight [s] (> 0).
        k: drag constant [1/m].
        g: gravity [m/s^2] (3,).
        tol: required position accuracy at arrival [m].

    Returns:
        The release velocity [m/s] (3,).

    Raises:
        ThrowError: the flight time is not positive or the solver did not converge.
    """
    if not flight_time > 0.0:
        raise ThrowError(f"flight_time must be positive, got {flight_time}")
    p_r = np.asarray(p_release, np.float64)
    p_a = np.asarray(p_arrival, np.float64)
    v_guess = vacuum_release_velocity(p_r, p_a, flight_time, g)
    if k == 0.0:
        return v_guess

    def miss(v0: FloatArray) -> FloatArray:
        return propagate(p_r, v0, k, g, flight_time)[0] - p_a

    sol = root(miss, v_guess, method="hybr", tol=1e-13)
    v0 = np.asarray(sol.x, np.float64)
    err = float(np.linalg.norm(miss(v0)))
    if not err <= tol:
        raise ThrowError(f"shooting method missed the arrival point by {err:.3g} m")
    return v0


MAX_RELEASE_SPEED = 20.0
"""[m/s] the fastest release an explicit throw may ask for (a hard human throw; the
standard campaign's are 8-9 m/s): a faster one cannot come from the simulated pitcher."""


class ThrowGenerator:
    """Draws throws from a :class:`ThrowDistribution`, deterministically per seed."""

    def __init__(self, dist: ThrowDistribution | None = None) -> None:
        """Keep the distribution (default: the standard campaign)."""
        self.dist = dist if dist is not None else ThrowDistribution()

    def draw(self, seed: int) -> dict[str, float]:
        """The values the throw of ``seed`` is drawn with (uniform over each range).

        Keys: ``distance`` (from the camera's home x), ``height``, ``lateral``,
        ``flight_time``, ``arrival_y``, ``arrival_z``.
        """
        d = self.dist
        rng = np.random.default_rng(seed)
        return {
            "distance": float(rng.uniform(d.release_distance_min, d.release_distance_max)),
            "height": float(rng.uniform(d.release_height_min, d.release_height_max)),
            "lateral": float(rng.uniform(-d.release_lateral_max, d.release_lateral_max)),
            "flight_time": float(rng.uniform(d.flight_time_min, d.flight_time_max)),
            "arrival_y": float(rng.uniform(d.arrival_y_min, d.arrival_y_max)),
            "arrival_z": float(rng.uniform(d.arrival_z_min, d.arrival_z_max)),
        }

    def sample(self, seed: int) -> ThrowSpec:
        """The throw of ``seed``: uniform release point, flight time and arrival point."""
        v = self.draw(seed)
        release = (self.dist.camera_home_x + v["distance"], v["lateral"], v["height"])
        return self._build(release, v["flight_time"], v["arrival_y"], v["arrival_z"], seed)

    def explicit(
        self,
        distance: float,
        flight_time: float,
        arrival_y: float,
        arrival_z: float,
        release_height: float = 1.8,
        release_lateral: float = 0.0,
        seed: int | None = None,
    ) -> ThrowSpec:
        """A throw given by its parameters (the fields of ``schemas.throw.ExplicitThrow``).

        Args:
            distance: release to goal plane along x [m] (as in ExplicitThrow; note that the
                distribution's release distance is measured from the camera's home x).
            flight_time: release to goal plane [s].
            arrival_y: arrival y on the goal plane [m].
            arrival_z: arrival z on the goal plane [m].
            release_height: release z [m].
            release_lateral: release y [m].
            seed: recorded in the spec, not used.
        """
        release = (self.dist.goal_plane_x + distance, release_lateral, release_height)
        spec = self._build(release, flight_time, arrival_y, arrival_z, seed)
        speed = float(np.linalg.norm(spec.release_vel))
        if speed > MAX_RELEASE_SPEED:
            raise ThrowError(
                f"release speed {speed:.1f} m/s ({distance:g} m in {flight_time:g} s): at most "
                f"{MAX_RELEASE_SPEED:g} m/s, a hard human throw (the standard throw: 8-9 m/s); "
                "give a longer --flight-time or a shorter --distance")
        return spec

    def mean_throw(self) -> ThrowSpec:
        """The throw at the centre of every range of the distribution (the prior of App. B)."""
        d = self.dist
        release = (
            d.camera_home_x + 0.5 * (d.release_distance_min + d.release_distance_max),
            0.0,
            0.5 * (d.release_height_min + d.release_height_max),
        )
        return self._build(
            release,
            0.5 * (d.flight_time_min + d.flight_time_max),
            0.5 * (d.arrival_y_min + d.arrival_y_max),
            0.5 * (d.arrival_z_min + d.arrival_z_max),
            None,
        )

    def _build(
        self,
        release: tuple[float, float, float],
        flight_time: float,
        arrival_y: float,
        arrival_z: float,
        seed: int | None,
    ) -> ThrowSpec:
        d = self.dist
        arrival = (d.goal_plane_x, float(arrival_y), float(arrival_z))
        v0 = solve_release_velocity(
            np.array(release), np.array(arrival), flight_time, d.drag_k, np.array(d.gravity)
        )
        return ThrowSpec(
            seed=seed,
            release_pos=(float(release[0]), float(release[1]), float(release[2])),
            release_vel=(float(v0[0]), float(v0[1]), float(v0[2])),
            arrival_point=arrival,
            flight_time=float(flight_time),
            drag_k=d.drag_k,
            windup_s=d.windup_s,
        )


def goal_plane_crossing(
    p0: FloatArray,
    v0: FloatArray,
    k: float,
    g: FloatArray,
    plane_x: float,
    t_max: float = 5.0,
) -> tuple[float, FloatArray] | None:
    """First time and point where the ball's centre crosses x = ``plane_x`` moving towards -x.

    Args:
        p0: release position [m] (3,).
        v0: release velocity [m/s] (3,).
        k: drag constant [1/m].
        g: gravity [m/s^2] (3,).
        plane_x: the goal plane's x [m].
        t_max: longest flight considered [s].

    Returns:
        (t, p) of the crossing, or None if the ball does not cross within ``t_max``.
    """

    def event(_t: float, y: FloatArray, _k: float, _g: FloatArray) -> float:
        return float(y[0] - plane_x)

    event.terminal = True  # type: ignore[attr-defined]
    event.direction = -1.0  # type: ignore[attr-defined]
    y0 = np.concatenate((np.asarray(p0, np.float64), np.asarray(v0, np.float64)))
    sol = solve_ivp(
        _rhs,
        (0.0, t_max),
        y0,
        method="DOP853",
        rtol=1e-12,
        atol=1e-12,
        args=(k, np.asarray(g, np.float64)),
        events=event,
    )
    if len(sol.t_events[0]) == 0:
        return None
    return float(sol.t_events[0][0]), np.array(sol.y_events[0][0][:3])
