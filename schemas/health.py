"""Service health and controller status."""

from __future__ import annotations

from typing import Annotated, Literal

from pydantic import Field

from schemas.base import Finite, Message


class ServiceHealth(Message):
    """Periodic health report: counters of received, rejected and published messages."""

    state: Literal["starting", "running", "degraded", "stopping"]
    uptime_s: Annotated[float, Field(ge=0.0)]
    counters: dict[str, Annotated[int, Field(ge=0)]]
    detail: Annotated[str, Field(max_length=500)] = ""


class ControllerStatus(Message):
    """Controller phase and diagnostics, published every control step (decimated)."""

    step: Annotated[int, Field(ge=0)]
    phase: Literal["idle", "intercept", "catch", "hold", "return", "stopped"]
    image_error_px: Annotated[float, Field(ge=0.0)] = 0.0
    gain_k_so: Finite = 0.0
    scale: Annotated[float, Field(ge=0.0, le=1.0)] = 1.0
    compute_s: Annotated[float, Field(ge=0.0)] = 0.0
    period_s: Annotated[float, Field(ge=0.0)] = 0.0
    detail: Annotated[str, Field(max_length=200)] = ""
