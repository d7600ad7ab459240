"""Campaign conditions as data: what the throws and the scene are like, drawn per throw.

A conditions file (JSON5, ``ballcatch campaign --conditions FILE``, ``ballcatch up
--conditions FILE``) gives each field either a number (every throw gets it) or a range
``[lo, hi]`` (each throw draws a value uniformly from it, from the throw's seed). The
defaults are exactly the standard campaign (docs/design.md section 7): a campaign with the
default conditions is the campaign without a file, throw for throw.

The throw's fields (``distance_m``, ``flight_time_s``, ``arrival_y_m``, ``arrival_z_m``,
``release_height_m``) replace the ranges of :class:`~sim_service.throws.ThrowDistribution`
and are drawn by :class:`~sim_service.throws.ThrowGenerator` with the throw's seed as
before. The scene's fields (``light_scale``, ``blur_px``, ``pixel_noise``,
``frame_drop_prob``, ``ball_radius_m``) are drawn from a second stream of the same seed
(``numpy.random.default_rng([seed, SCENE_STREAM])``), so the throws are the same whatever
the scene, and the same in one process, in worker processes or over Zenoh.

What the scene's fields do in the simulator (:mod:`sim_service.core`,
:mod:`sim_service.camera`):

- ``light_scale``: multiplies the diffuse light of the varying scene lights (on top of
  their seeded +-``lighting.variation`` drift), as ``SimCore.render_window`` does;
- ``blur_px``: a Gaussian blur of each rendered window, sigma in pixels (after the
  supersampling, before the sensor noise) - a stand-in for motion blur and defocus:
  isotropic, the same for the ball and the background (not a blur along the image motion
  over an exposure time);
- ``pixel_noise``: the sigma of the Gaussian sensor noise [grey levels] (replaces
  ``camera.pixel_noise_sigma``);
- ``frame_drop_prob``: each frame is, with this probability, never delivered (not
  rendered, not published: the vision service sees a gap in the frame numbers);
- ``ball_radius_m``: the ball's radius (its collision and visual sphere, and the judge's),
  the mass, inertia and drag constant unchanged.

The lab's delays (``camera_latency_ms``, ``link_latency_ms``, ``latency_jitter_ms``) are
not the simulator's: lockstep delivers the delayed streams that many control steps later
(:mod:`services.link_delay`), in one process and over Zenoh alike; on the wall clock
(``--clock wall``) the delays are the machine's and the network's own, and these fields
are not applied. All three are 0 in the standard campaign.
"""

from __future__ import annotations

import itertools
from pathlib import Path
from typing import Any

import numpy as np
from pydantic import Field, field_validator, model_validator
from pydantic.config import JsonDict

from schemas.base import Finite, FrozenModel
from schemas.throw import ThrowConditions
from services.config_io import load_config
from services.world import WorldConfig
from sim_service.config import SimConfig
from sim_service.throws import (
    MAX_RELEASE_SPEED,
    ThrowDistribution,
    ThrowGenerator,
    ThrowSpec,
    vacuum_release_velocity,
)

Range = Finite | tuple[Finite, Finite]
"""A number, or ``[lo, hi]`` drawn uniformly per throw."""

SCENE_STREAM = 0x5CE11E
"""Second entropy word of the scene's random stream (the first is the throw's seed)."""

_STANDARD = ThrowDistribution()


def _limits(lo: float, hi: float) -> JsonDict:
    """A field's allowed values (ends included), read by the validator and the docs."""
    return {"lo": lo, "hi": hi}


class Conditions(FrozenModel):
    """What a campaign's throws and scene are like; each field a number or ``[lo, hi]``."""

    # [m] release distance along x from the camera's home x (0.9 m; the goal plane is
    # 0.1 m nearer), as ThrowDistribution.release_distance_min/max (at most 9.5 m: the
    # back wall stands 3.5 m behind the pitcher)
    distance_m: Range = Field(
        (_STANDARD.release_distance_min, _STANDARD.release_distance_max),
        json_schema_extra=_limits(2.0, 9.5))
    # [s] release -> goal plane
    flight_time_s: Range = Field((_STANDARD.flight_time_min, _STANDARD.flight_time_max),
                                 json_schema_extra=_limits(0.3, 2.0))
    # [m] arrival y on the goal plane
    arrival_y_m: Range = Field((_STANDARD.arrival_y_min, _STANDARD.arrival_y_max),
                               json_schema_extra=_limits(-2.0, 2.0))
    # [m] arrival z on the goal plane
    arrival_z_m: Range = Field((_STANDARD.arrival_z_min, _STANDARD.arrival_z_max),
                               json_schema_extra=_limits(0.2, 2.5))
    # [m] world z of the release
    release_height_m: Range = Field(
        (_STANDARD.release_height_min, _STANDARD.release_height_max),
        json_schema_extra=_limits(0.5, 3.0))
    # [-] the varying scene lights' diffuse light, times this
    light_scale: Range = Field(1.0, json_schema_extra=_limits(0.05, 5.0))
    # [px] sigma of a Gaussian blur of each frame (a stand-in for motion blur)
    blur_px: Range = Field(0.0, json_schema_extra=_limits(0.0, 10.0))
    # [grey levels] sigma of the sensor noise; None: camera.pixel_noise_sigma (2)
    pixel_noise: Range | None = Field(None, json_schema_extra=_limits(0.0, 100.0))
    # [-] probability that a frame is never delivered (a gap in the frame numbers)
    frame_drop_prob: Range = Field(0.0, json_schema_extra=_limits(0.0, 0.9))
    # [m] the ball's radius (mass and drag unchanged); None: the world's ball.radius_m
    ball_radius_m: Range | None = Field(None, json_schema_extra=_limits(0.02, 0.2))
    # [ms] exposure -> the frame at the vision service (lockstep: whole 2 ms steps,
    # services.link_delay)
    camera_latency_ms: Range = Field(0.0, json_schema_extra=_limits(0.0, 200.0))
    # [ms] each message between the vision PC's and the control PC's services
    link_latency_ms: Range = Field(0.0, json_schema_extra=_limits(0.0, 200.0))
    # [ms] each control step's delay of every delayed stream gets a uniform 0 ... this more
    latency_jitter_ms: Range = Field(0.0, json_schema_extra=_limits(0.0, 200.0))

    @field_validator("*")
    @classmethod
    def _in_limits(cls, v: Any, info: Any) -> Any:
        if v is None:
            return v
        extra = cls.model_fields[info.field_name].json_schema_extra
        if not isinstance(extra, dict):  # pragma: no cover - every field has its limits
            return v
        lo_ok, hi_ok = float(extra["lo"]), float(extra["hi"])  # type: ignore[arg-type]
        lo, hi = bounds(v)
        if lo > hi:
            raise ValueError(f"range [{lo:g}, {hi:g}]: lo must not exceed hi")
        if lo < lo_ok or hi > hi_ok:
            raise ValueError(f"{list(v) if isinstance(v, tuple) else v}: expected values "
                             f"from {lo_ok:g} to {hi_ok:g}")
        return v

    @model_validator(mode="after")
    def _throwable(self) -> Conditions:
        """Refuse ranges whose fastest throw no pitcher throws (as an explicit throw is).

        The drag-free release speed (Eq. (9) inverted) at the corners of the ranges, the
        standard world's gravity and goal plane; drag asks a few per cent more.
        """
        world, d = WorldConfig(), self.distribution()
        worst, at = 0.0, (0.0, 0.0)
        for dist, t, h, y, z, lat in itertools.product(
                bounds(self.distance_m), bounds(self.flight_time_s)[:1],
                bounds(self.release_height_m), bounds(self.arrival_y_m),
                bounds(self.arrival_z_m), (-d.release_lateral_max, d.release_lateral_max)):
            v = vacuum_release_velocity(np.array([d.camera_home_x + dist, lat, h]),
                                        np.array(world.goal.point_at(y, z)), t, world.g)
            if float(np.linalg.norm(v)) > worst:
                worst, at = float(np.linalg.norm(v)), (dist, t)
        if worst > MAX_RELEASE_SPEED:
            raise ValueError(
                f"distance_m, flight_time_s: the fastest throw ({at[0]:g} m in {at[1]:g} s) "
                f"leaves the hand at {worst:.1f} m/s, at most {MAX_RELEASE_SPEED:g} m/s (a "
                "hard human throw): a longer flight_time_s or a shorter distance_m")
        return self

    def distribution(self, base: ThrowDistribution | None = None) -> ThrowDistribution:
        """The throw distribution these conditions give (``base``'s other fields kept)."""
        b = (base or ThrowDistribution()).model_dump()
        for name, (lo_key, hi_key) in _THROW_FIELDS.items():
            b[lo_key], b[hi_key] = bounds(getattr(self, name))
        return ThrowDistribution(**b)


_THROW_FIELDS = {
    "distance_m": ("release_distance_min", "release_distance_max"),
    "flight_time_s": ("flight_time_min", "flight_time_max"),
    "arrival_y_m": ("arrival_y_min", "arrival_y_max"),
    "arrival_z_m": ("arrival_z_min", "arrival_z_max"),
    "release_height_m": ("release_height_min", "release_height_max"),
}


def bounds(v: float | tuple[float, float]) -> tuple[float, float]:
    """``(lo, hi)`` of a field's value (a number is both)."""
    if isinstance(v, float | int):
        return float(v), float(v)
    return float(v[0]), float(v[1])


def load_conditions(path: Path | None) -> Conditions:
    """The conditions of a JSON5 file (None: the standard campaign's).

    Raises:
        ConfigError: unreadable file, unknown field or value out of range (named).
    """
    return load_config(Conditions, path)


class ConditionedThrows:
    """Draws throws and their scene from :class:`Conditions`, deterministically per seed."""

    def __init__(self, conditions: Conditions | None = None,
                 sim: SimConfig | None = None, *, world: WorldConfig) -> None:
        """Keep the conditions (default: standard), the simulator config and the world."""
        self.conditions = conditions if conditions is not None else Conditions()
        self.sim = sim if sim is not None else SimConfig()
        self.world = world
        self.gen = ThrowGenerator(self.conditions.distribution(), world=self.world)

    def scene(self, seed: int | None) -> dict[str, float]:
        """The scene's values for ``seed`` (None: the middle of each range)."""
        c = self.conditions
        fields: dict[str, Range] = {
            "light_scale": c.light_scale, "blur_px": c.blur_px,
            "pixel_noise": self.sim.camera.pixel_noise_sigma if c.pixel_noise is None
            else c.pixel_noise,
            "frame_drop_prob": c.frame_drop_prob,
            "ball_radius_m": self.world.ball.radius_m if c.ball_radius_m is None
            else c.ball_radius_m,
            # after the others: adding them left every earlier field's draws as they were
            "camera_latency_ms": c.camera_latency_ms, "link_latency_ms": c.link_latency_ms,
            "latency_jitter_ms": c.latency_jitter_ms,
        }
        rng = None if seed is None else np.random.default_rng([seed, SCENE_STREAM])
        out = {}
        for name, value in fields.items():  # always all of them, in this order
            lo, hi = bounds(value)
            out[name] = 0.5 * (lo + hi) if rng is None else float(rng.uniform(lo, hi))
        return out

    def sample(self, seed: int) -> ThrowSpec:
        """The throw of ``seed`` with the scene it is thrown in."""
        spec = self.gen.sample(seed)
        v = self.gen.draw(seed)
        cond = ThrowConditions(
            distance_m=v["distance"], flight_time_s=v["flight_time"],
            arrival_y_m=v["arrival_y"], arrival_z_m=v["arrival_z"],
            release_height_m=v["height"], **self.scene(seed))
        return spec.model_copy(update={"conditions": cond})

    def explicit(self, distance: float, flight_time: float, arrival_y: float,
                 arrival_z: float, release_height: float = 1.8, release_lateral: float = 0.0,
                 seed: int | None = None) -> ThrowSpec:
        """An explicit throw (:meth:`ThrowGenerator.explicit`) in the middle of the scene's ranges.

        Its distance is to the goal plane; the record's ``distance_m`` is from the camera's
        home x, as for every other throw.
        """
        spec = self.gen.explicit(distance, flight_time, arrival_y, arrival_z, release_height,
                                 release_lateral, seed)
        cond = ThrowConditions(
            distance_m=spec.release_pos[0] - self.gen.dist.camera_home_x,
            flight_time_s=flight_time, arrival_y_m=arrival_y, arrival_z_m=arrival_z,
            release_height_m=release_height, **self.scene(None))
        return spec.model_copy(update={"conditions": cond})
