"""Throws: the shooting solver and the throw generator (the flight model: services.ballistics).

A throw is fixed by its release point, the point where it crosses the goal plane and the flight
time to that plane. The release velocity that makes the ball (with drag, a = g - k |v| v) reach
the arrival point at exactly the flight time is found by a shooting method (Newton on the ODE,
docs/design.md section 7). World frame, z up, SI units.
"""

from __future__ import annotations

from typing import Annotated

import numpy as np
import numpy.typing as npt
from pydantic import Field, model_validator
from scipy.optimize import root

from schemas.base import FrozenModel, Vec3
from schemas.errors import BallCatchError
from schemas.throw import ThrowConditions
from services.ballistics import propagate
from services.world import WorldConfig

FloatArray = npt.NDArray[np.float64]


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
    """The throw distribution; the defaults are the standard campaign of docs/design.md section 7.

    The release x is ``camera_home_x`` plus the release distance; the release lateral offset is
    relative to the camera's home y (= 0); arrival points are uniform over a window of the goal
    plane (the world's, ``WorldConfig.goal``, any point and normal not parallel to x): the
    window is of world y and z, the arrival point the plane's point there
    (:meth:`~services.world.GoalPlane.point_at`).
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
    windup_s: Annotated[float, Field(ge=0.0, le=5.0)] = 0.4  # [s] pitcher's wind-up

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
        return self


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

    def __init__(self, dist: ThrowDistribution | None = None, *,
                 world: WorldConfig) -> None:
        """Keep the distribution (default: the standard campaign) and the world.

        The world gives the goal plane, gravity and the ball's drag (no default: the run's).

        Raises:
            ThrowError: the nearest release lies behind the goal plane.
        """
        self.dist = dist if dist is not None else ThrowDistribution()
        self.world = world
        self.goal = self.world.goal
        self.goal_x = self.goal.x  # [m] x of the goal plane's point
        try:
            self.goal.point_at(0.0, 0.0)
        except ValueError as exc:
            raise ThrowError(str(exc)) from exc
        if self.dist.camera_home_x + self.dist.release_distance_min <= self.goal_x:
            raise ThrowError("release_distance_min puts the release behind the goal plane")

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
            distance: release to goal plane along x [m], at the release's y and z (as in
                ExplicitThrow; note that the distribution's release distance is measured
                from the camera's home x).
            flight_time: release to goal plane [s].
            arrival_y: arrival y on the goal plane [m].
            arrival_z: arrival z on the goal plane [m].
            release_height: release z [m].
            release_lateral: release y [m].
            seed: recorded in the spec, not used.
        """
        plane_x = self.goal.point_at(release_lateral, release_height)[0]
        release = (plane_x + distance, release_lateral, release_height)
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
        k = self.world.ball.drag_k
        arrival = self.goal.point_at(float(arrival_y), float(arrival_z))
        v0 = solve_release_velocity(np.array(release), np.array(arrival), flight_time, k,
                                    self.world.g)
        return ThrowSpec(
            seed=seed,
            release_pos=(float(release[0]), float(release[1]), float(release[2])),
            release_vel=(float(v0[0]), float(v0[1]), float(v0[2])),
            arrival_point=arrival,
            flight_time=float(flight_time),
            drag_k=k,
            windup_s=d.windup_s,
        )
