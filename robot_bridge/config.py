"""Configuration of the robot bridge."""

from __future__ import annotations

from typing import Annotated, Literal

from pydantic import Field

from robot_bridge.c4g.config import C4gConfig
from schemas.base import FrozenModel


class BridgeConfig(FrozenModel):
    """Limits and watchdog of the robot bridge (the last line of safety before the robot)."""

    backend: Literal["mujoco", "c4g"] = "mujoco"  # which robot is driven
    period_s: Annotated[float, Field(gt=0.0, le=0.1)] = 0.002  # [s] C4G cycle
    watchdog_cycles: Annotated[int, Field(ge=1, le=100)] = 3  # cycles without command -> stop
    refuse_jump: Annotated[float, Field(gt=0.0, le=1.0)] = 0.05  # [rad or m] per cycle: refuse
    limit_margin: Annotated[float, Field(ge=0.0, le=0.2)] = 0.01  # [rad or m] inside the limits
    velocity_tolerance: Annotated[float, Field(ge=1.0, le=2.0)] = 1.05  # position step slack
    cycle_timeout_s: Annotated[float, Field(gt=0.0, le=60.0)] = 2.0
    # [s] lockstep: longest wait for the robot's cycle of a step (then: counted, stop)
    c4g: C4gConfig = C4gConfig()  # the C4G Open server (backend "c4g")
