"""Throw request (a Zenoh query to the simulator) and throw result."""

from __future__ import annotations

from typing import Annotated, Literal

from pydantic import Field, model_validator

from schemas.base import Finite, FrozenModel, Message, Vec3


class ExplicitThrow(FrozenModel):
    """A throw given by its parameters instead of a seed."""

    distance: Annotated[float, Field(ge=2.0, le=15.0)]  # [m] release to goal plane along x
    flight_time: Annotated[float, Field(ge=0.3, le=2.0)]  # [s] release to goal plane
    arrival_y: Annotated[float, Field(ge=-2.0, le=2.0)]  # [m] on the goal plane
    arrival_z: Annotated[float, Field(ge=0.2, le=2.5)]  # [m] on the goal plane
    release_height: Annotated[float, Field(ge=0.5, le=3.0)] = 1.8  # [m]
    release_lateral: Annotated[float, Field(ge=-1.0, le=1.0)] = 0.0  # [m]


class ThrowRequest(Message):
    """Ask the simulator for one throw: by ``seed`` from the distribution, or explicit."""

    seed: Annotated[int, Field(ge=0, le=2**31 - 1)] | None = None
    explicit: ExplicitThrow | None = None

    @model_validator(mode="after")
    def _one_of(self) -> ThrowRequest:
        if (self.seed is None) == (self.explicit is None):
            raise ValueError("give exactly one of seed or explicit")
        return self


class ThrowConditions(FrozenModel):
    """The conditions one throw ran under, as sampled from its seed (the simulator's record).

    The throw's own values (``distance_m``, ``flight_time_s``, ``arrival_y_m``,
    ``arrival_z_m``, ``release_height_m``) and the scene's (``light_scale``, ``blur_px``,
    ``pixel_noise``, ``frame_drop_prob``, ``ball_radius_m``) and the lab's delays
    (``camera_latency_ms``, ``link_latency_ms``, ``latency_jitter_ms``); the ranges they were drawn
    from are the campaign's conditions file (``sim_service.conditions.Conditions``).
    """

    distance_m: Annotated[Finite, Field(ge=0.0, le=50.0)]  # [m] release x - camera home x
    flight_time_s: Annotated[Finite, Field(gt=0.0, le=10.0)]  # [s] release -> goal plane
    arrival_y_m: Finite  # [m] on the goal plane
    arrival_z_m: Finite  # [m] on the goal plane
    release_height_m: Finite  # [m] world z of the release
    light_scale: Annotated[Finite, Field(gt=0.0, le=100.0)] = 1.0  # [-] scene lights' diffuse
    blur_px: Annotated[Finite, Field(ge=0.0, le=100.0)] = 0.0  # [px] Gaussian blur sigma
    pixel_noise: Annotated[Finite, Field(ge=0.0, le=255.0)] = 2.0  # [grey levels] noise sigma
    frame_drop_prob: Annotated[Finite, Field(ge=0.0, lt=1.0)] = 0.0  # [-] per frame
    ball_radius_m: Annotated[Finite, Field(gt=0.0, le=1.0)]  # [m] (the world's unless drawn)
    # [ms] exposure -> the frame at the vision service (lockstep: services.link_delay)
    camera_latency_ms: Annotated[Finite, Field(ge=0.0, le=1000.0)] = 0.0
    # [ms] each message between the vision PC's and the control PC's services
    link_latency_ms: Annotated[Finite, Field(ge=0.0, le=1000.0)] = 0.0
    # [ms] a uniform 0 ... this added to each control step's delay of every delayed stream
    latency_jitter_ms: Annotated[Finite, Field(ge=0.0, le=1000.0)] = 0.0


class ThrowResult(Message):
    """How a throw ended, judged by the simulator from ground truth."""

    throw_id: Annotated[int, Field(ge=0)]
    seed: int | None
    outcome: Literal["caught", "intercepted", "missed", "aborted"]
    miss_distance: Annotated[float, Field(ge=0.0)]  # [m] ball centre to palm centre, closest
    release_pos: Vec3  # [m]
    release_vel: Vec3  # [m/s]
    arrival_point: Vec3  # [m]
    flight_time: Finite  # [s]
    arrival_time: Finite  # [s] when the ball reached the goal plane / the hand
    # the last valid estimate received before the ball's arrival (a prediction), minus truth
    catch_time_error: Finite | None = None  # [s] its catch time minus the true crossing's
    catch_point_error: Finite | None = None  # [m] its catch point minus the true crossing
    n_estimates: Annotated[int, Field(ge=0)] = 0  # valid estimates received before arrival
    joint_limit_violations: Annotated[int, Field(ge=0)] = 0
    # what went wrong during the throw (a lost service, the servo watchdog), None: nothing
    fault: Annotated[str, Field(max_length=2000)] | None = None
    # the hand was commanded closed (its fingers started closing) before the ball had left
    # the pitcher's glove (before the true release time): judged by the simulator
    early_close: bool = False
    conditions: ThrowConditions | None = None  # what the throw ran under (None: not recorded)
    frames_dropped: Annotated[int, Field(ge=0)] = 0  # camera frames never delivered
