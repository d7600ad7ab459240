"""Tests of VisionConfig's defaults and validation."""

from __future__ import annotations

import pydantic
import pytest

from vision_service.config import CameraIntrinsics, VisionConfig


def test_defaults_are_the_papers() -> None:
    """Defaults: 150 px ROI in a 500x375 image at 112 fps, f = 500 px, centre (250, 187.5)."""
    cfg = VisionConfig()
    assert cfg.roi_size_px == 150
    assert cfg.image_size == (500, 375)
    assert cfg.frame_period_s == pytest.approx(1.0 / 112.0)
    assert (cfg.intrinsics.fx, cfg.intrinsics.cx, cfg.intrinsics.cy) == (500.0, 250.0, 187.5)


@pytest.mark.parametrize(
    "field, value",
    [
        ("s_min", 1.5),
        ("roi_size_px", 8),
        ("hue_halfwidth_deg", 0.0),
        ("ball_hue_deg", 360.0),
        ("lost_after_frames", 0),
        ("l_min", float("nan")),
    ],
)
def test_out_of_bounds_field_is_named(field: str, value: float) -> None:
    """An out-of-range value fails validation and the error names the field."""
    with pytest.raises(pydantic.ValidationError, match=field):
        VisionConfig(**{field: value})


def test_inconsistent_ranges_rejected() -> None:
    """Empty S/L ranges, a ROI larger than the image and unknown fields are rejected."""
    with pytest.raises(pydantic.ValidationError, match="s_min"):
        VisionConfig(s_min=0.9, s_max=0.8)
    with pytest.raises(pydantic.ValidationError, match="roi_size_px"):
        VisionConfig(intrinsics=CameraIntrinsics(width_px=120, height_px=100))
    with pytest.raises(pydantic.ValidationError):
        VisionConfig(colour="orange")  # type: ignore[call-arg]


def test_frozen() -> None:
    """The config cannot be mutated."""
    cfg = VisionConfig()
    with pytest.raises(pydantic.ValidationError):
        cfg.s_min = 0.1  # type: ignore[misc]
