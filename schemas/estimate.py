"""Trajectory estimate with catch point, published by the estimator service."""

from __future__ import annotations

from typing import Annotated, Literal

from pydantic import Field

from schemas.base import Finite, Mat3, Message, Stamp, Vec3

MAX_SPIN_PER_S = 50.0
"""[1/s] largest accepted component of an estimate's spin vector w (a table-tennis ball's is
about 0.5 1/s: a Magnus acceleration of a few m/s^2 at 10 m/s)."""

SpinComponent = Annotated[Finite, Field(ge=-MAX_SPIN_PER_S, le=MAX_SPIN_PER_S)]


class TrajectoryEstimate(Message):
    """State of the ball's flight at ``t_ref`` and where/when it crosses the goal plane.

    All vectors in the world frame. ``stamp`` is the exposure time of the newest sample used.
    When ``valid`` is False only ``reason`` and ``n_samples`` are meaningful. ``gravity``,
    ``drag_k`` and ``spin`` are the model the estimate was fitted with,
    a = gravity - drag_k |v| v + spin x v: a consumer propagates it with them, through
    :func:`services.ballistics.estimate_state` (or ``estimate_positions``), never on its own.
    """

    valid: bool
    reason: Annotated[str, Field(max_length=200)] = ""
    method: Literal["paper", "best", "prior"] = "best"
    n_samples: Annotated[int, Field(ge=0)] = 0
    t_ref: Stamp = 0.0  # [s]
    p0: Vec3 = (0.0, 0.0, 0.0)  # [m] position at t_ref
    v0: Vec3 = (0.0, 0.0, 0.0)  # [m/s] velocity at t_ref
    drag_k: Annotated[float, Field(ge=0.0, le=1.0)] = 0.0  # [1/m] of the flight model
    gravity: Vec3  # [m/s^2] of the flight model: p0, v0 propagate with a = g - k |v| v + w x v
    # [1/s] w of the Magnus term w x v (the spin axis times the Magnus coefficient, world
    # frame; zeros: no spin term, the model of messages before it existed)
    spin: tuple[SpinComponent, SpinComponent, SpinComponent] = (0.0, 0.0, 0.0)
    residual_rms: Annotated[float, Field(ge=0.0)] = 0.0  # [-] normalised image units
    catch_point: Vec3 = (0.0, 0.0, 0.0)  # [m]
    catch_time: Stamp = 0.0  # [s]
    catch_time_std: Annotated[float, Field(ge=0.0, le=100.0)] = 0.0  # [s]
    catch_cov: Mat3 = ((0.0, 0.0, 0.0), (0.0, 0.0, 0.0), (0.0, 0.0, 0.0))  # [m^2]
    stable_paper: bool = False  # successive catch points within half the palm side
    stable_cov: bool = False  # catch-point standard deviation below the bound
    update_s: Annotated[Finite, Field(ge=0.0, le=10.0)] = 0.0  # [s] compute time
    # the release as the estimator sees it (estimator_service.free_flight): the fit's samples
    # are one arc of free flight (consistent, and seen to leave the glove or long enough)
    free_flight: bool = False
    release_time: Stamp | None = None  # [s] first sample of the free flight in use
    # the declared release ``release_time`` is withdrawn: its samples kept failing to fit
    release_withdrawn: bool = False
