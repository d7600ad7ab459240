"""The world every service shares: gravity, the goal plane, the ball, the throw prior.

One :class:`WorldConfig` is loaded once per process (``--world FILE`` and ``--world-set
field=value``, the same for every process of a run: the launcher passes them on) and handed
to each service that needs a world fact; no service config re-declares one. The estimates
the estimator publishes carry the gravity and drag constant they were fitted with, so a
consumer propagates an estimate with the model that produced it, whatever its own world.

The defaults are the standard campaign of docs/design.md section 7: the world z axis up, the goal
plane x = 1 m facing the pitcher (+x), a 0.15 kg ball of 6 cm radius with quadratic drag
k = rho Cd A / (2 m), and Appendix B's statistical prior: the mean release point and velocity
of the standard throws (with drag) and their spread.
"""

from __future__ import annotations

import argparse
import hashlib
from pathlib import Path
from typing import Annotated

import numpy as np
import numpy.typing as npt
from pydantic import Field, model_validator

from schemas.base import FrozenModel, Vec3
from services.ballistics import ballistic_state, plane_crossing, plane_distance, segment_crossing
from services.config_io import load_config
from services.robot.description import RobotConfig

FloatArray = npt.NDArray[np.float64]


class GoalPlane(FrozenModel):
    """The plane on which the catch point is sought (paper section 4.1)."""

    point: Vec3 = (1.0, 0.0, 0.0)  # [m] a point of the plane, world frame
    normal: Vec3 = (1.0, 0.0, 0.0)  # [-] plane normal, towards the pitcher

    @model_validator(mode="after")
    def _nonzero(self) -> GoalPlane:
        if float(np.linalg.norm(self.normal)) < 1e-9:
            raise ValueError("goal.normal must be non-zero")
        return self

    @property
    def unit_normal(self) -> FloatArray:
        """The plane's normal, unit length."""
        n = np.asarray(self.normal, np.float64)
        return n / np.linalg.norm(n)

    @property
    def origin(self) -> FloatArray:
        """The plane's point as an array [m]."""
        return np.asarray(self.point, np.float64)

    @property
    def x(self) -> float:
        """World x of the plane's point (the plane's x where it is x = const, the standard)."""
        return float(self.point[0])

    def distance(self, p: npt.ArrayLike) -> float:
        """Signed distance [m] of ``p`` from the plane, positive on the pitcher's side."""
        return plane_distance(p, self.origin, self.unit_normal)

    def segment_crossing(self, t0: float, p0: FloatArray, t1: float,
                         p1: FloatArray) -> tuple[float, FloatArray] | None:
        """Where two samples of a flight cross the plane (ballistics.segment_crossing)."""
        return segment_crossing(t0, p0, t1, p1, self.origin, self.unit_normal)

    def flight_crossing(self, p0: FloatArray, v0: FloatArray, k: float, g: FloatArray,
                        t_max: float = 5.0) -> tuple[float, FloatArray] | None:
        """Where a flight from (p0, v0) crosses the plane (ballistics.plane_crossing)."""
        return plane_crossing(p0, v0, k, g, self.origin, self.unit_normal, t_max)

    def point_at(self, y: float, z: float) -> tuple[float, float, float]:
        """The plane's point with world ``y`` and ``z`` [m] (its x solved from the plane).

        Raises:
            ValueError: the plane is parallel to x (no point of it has a single x).
        """
        n = self.unit_normal
        if abs(float(n[0])) < 1e-9:
            raise ValueError("goal.normal has no x component: the plane has no x for (y, z)")
        px, py, pz = self.point
        x = px - (float(n[1]) * (y - py) + float(n[2]) * (z - pz)) / float(n[0])
        return float(x), float(y), float(z)


class Ball(FrozenModel):
    """The thrown ball as the world knows it (its colour and contact are the simulator's)."""

    radius_m: Annotated[float, Field(gt=0.0, le=0.5)] = 0.06  # [m]
    mass_kg: Annotated[float, Field(gt=0.0, le=10.0)] = 0.15  # [kg]
    drag_k: Annotated[float, Field(ge=0.0, le=1.0)] = 0.0213  # [1/m] a = g - k |v| v


class ThrowPrior(FrozenModel):
    """Appendix B's statistical prior: the mean throw and its spread (at the release)."""

    release_pos: Vec3 = (7.15, 0.0, 1.8)  # [m] mean release point
    release_vel: Vec3 = (-8.2305, 0.0, 3.3496)  # [m/s] mean release velocity (with drag)
    pos_std_m: Annotated[float, Field(gt=0.0, le=10.0)] = 0.2  # [m] per axis
    vel_std: Annotated[float, Field(gt=0.0, le=50.0)] = 0.8  # [m/s] per axis


class WorldConfig(FrozenModel):
    """The facts of the world, shared by every service (frozen, validated)."""

    gravity: Vec3 = (0.0, 0.0, -9.81)  # [m/s^2] world frame, z up
    goal: GoalPlane = GoalPlane()
    ball: Ball = Ball()
    prior: ThrowPrior = ThrowPrior()
    # the robot on its track: the simulator's body and every service's kinematics
    robot: RobotConfig = RobotConfig()

    @property
    def g(self) -> FloatArray:
        """Gravity as an array [m/s^2]."""
        return np.asarray(self.gravity, np.float64)

    def identity(self) -> str:
        """A short digest of the whole world (equal worlds, equal digests)."""
        return hashlib.sha256(self.model_dump_json().encode()).hexdigest()[:12]

    def prior_state(self, tau: float, drag: bool = True) -> tuple[FloatArray, FloatArray]:
        """The prior's mean ball (p, v) tau [s] after the release (with the ball's drag)."""
        k = self.ball.drag_k if drag else 0.0
        return ballistic_state(np.asarray(self.prior.release_pos, np.float64),
                               np.asarray(self.prior.release_vel, np.float64), k, self.g, tau)


def load_world(path: Path | None = None, overrides: list[str] | None = None) -> WorldConfig:
    """The world from an optional JSON5 file and ``field=value`` overrides (dotted fields).

    Raises:
        ConfigError: unreadable file, unknown field or value out of range (named).
    """
    return load_config(WorldConfig, path, overrides)


def add_world_flags(p: argparse.ArgumentParser) -> None:
    """``--world FILE`` and ``--world-set FIELD=VALUE`` (the same for every process)."""
    p.add_argument("--world", type=Path, default=None, metavar="FILE",
                   help="JSON5 world file (gravity, goal plane, ball, prior; "
                   "default: the standard world of docs/config.md)")
    p.add_argument("--world-set", action="append", default=[], metavar="FIELD=VALUE",
                   help="override one world field, e.g. ball.drag_k=0.02")


def world_from(ns: argparse.Namespace) -> WorldConfig:
    """The world the flags of :func:`add_world_flags` name."""
    return load_world(ns.world, list(ns.world_set))


def world_args(path: Path | None, overrides: list[str]) -> list[str]:
    """The command-line flags that give a child process the same world."""
    out: list[str] = [] if path is None else ["--world", str(path)]
    for item in overrides:
        out += ["--world-set", item]
    return out
