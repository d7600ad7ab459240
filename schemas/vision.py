"""Ball measurement and pitcher-hand state, published by the vision service."""

from __future__ import annotations

from typing import Annotated, Literal

from pydantic import Field

from schemas.base import Finite, Message, Stamp
from schemas.camera import Roi

PxCoord = Annotated[float, Field(ge=-10000.0, le=10000.0)]
NormCoord = Annotated[float, Field(ge=-50.0, le=50.0)]


class BallMeasurement(Message):
    """One processed frame; ``stamp`` is the frame's exposure time, not the processing time.

    When ``found`` is False the coordinates are zero and must be ignored.
    """

    frame_number: Annotated[int, Field(ge=0)]
    found: bool
    u: PxCoord = 0.0  # [px] centroid, full-frame pixel coordinates (distorted)
    v: PxCoord = 0.0  # [px]
    x_n: NormCoord = 0.0  # [-] normalised, undistorted X = x_c / z_c
    y_n: NormCoord = 0.0  # [-] normalised, undistorted Y = y_c / z_c
    radius_px: Annotated[float, Field(ge=0.0, le=5000.0)] = 0.0  # [px] apparent radius
    confidence: Annotated[float, Field(ge=0.0, le=1.0)] = 0.0
    roi: Roi  # window this frame was processed in
    processing_s: Annotated[Finite, Field(ge=0.0, le=10.0)] = 0.0  # [s] time spent on the frame


class PitcherHandState(Message):
    """Whether the pitcher still holds the ball; ``release_time`` once thrown."""

    frame_number: Annotated[int, Field(ge=0)]
    state: Literal["unknown", "held", "thrown"]
    glove_u: PxCoord | None = None  # [px]
    glove_v: PxCoord | None = None  # [px]
    release_time: Stamp | None = None  # [s] estimated release time
    # after "thrown": the ball was seen leaving the glove (the release is confirmed)
    separated: bool = False
    # "held" again after "thrown": the release at this time is withdrawn (the ball still
    # moved with the glove, or the estimator withdrew it)
    withdrawn_release: Stamp | None = None  # [s]
