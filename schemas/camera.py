"""Camera frame header and ROI request. Image bytes travel as the Zenoh payload."""

from __future__ import annotations

from typing import Annotated, Literal

from pydantic import Field, model_validator

from schemas.base import FrozenModel, Message

Px = Annotated[int, Field(ge=0, le=8192)]


class Roi(FrozenModel):
    """A window of the sensor: top-left corner (x0, y0) and size (w, h), in pixels."""

    x0: Px
    y0: Px
    w: Annotated[int, Field(ge=8, le=8192)]
    h: Annotated[int, Field(ge=8, le=8192)]


class CameraFrameHeader(Message):
    """Header of one camera frame; ``stamp`` is the exposure time (middle of exposure).

    The frame's pixels are the message payload: ``roi.h * roi.w * 3`` bytes, RGB, row-major.
    """

    frame_number: Annotated[int, Field(ge=0)]
    full_width: Annotated[int, Field(ge=8, le=8192)]  # [px] sensor width
    full_height: Annotated[int, Field(ge=8, le=8192)]  # [px] sensor height
    roi: Roi
    encoding: Literal["rgb8"] = "rgb8"

    @model_validator(mode="after")
    def _roi_inside(self) -> CameraFrameHeader:
        r = self.roi
        if r.x0 + r.w > self.full_width or r.y0 + r.h > self.full_height:
            raise ValueError(
                f"roi {self.roi} exceeds the sensor {self.full_width}x{self.full_height}"
            )
        return self

    def payload_size(self) -> int:
        """Number of payload bytes this header announces."""
        return self.roi.w * self.roi.h * 3


class RoiRequest(Message):
    """The vision service asks the camera for this window from frame ``from_frame`` on."""

    roi: Roi
    from_frame: Annotated[int, Field(ge=0)]
