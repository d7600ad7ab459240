"""Configuration of the vision part: ball colour test, blob filters, ROI tracking, camera.

Defaults follow the paper (section 3.1: 150x150 ROI in a 500x375 image at 112 fps) and the
project's contracts (ball orange rgba (1.0, 0.45, 0.0), glove green rgba (0.1, 0.6, 0.2),
pinhole f = 500 px, principal point (250, 187.5), zero distortion).

Hue is given in degrees [0, 360); saturation and lightness are the HLS values scaled to [0, 1]
(OpenCV's 8-bit HLS divided by 255).

Pixel convention (used everywhere in `vision_service`, and by `sim_service.camera`): OpenCV's,
the centre of pixel (column i, row j) is at (i, j); sub-pixel values are continuous in it.
"""

from __future__ import annotations

from typing import Annotated

from pydantic import Field, model_validator

from schemas.base import FrozenModel

Unit = Annotated[float, Field(ge=0.0, le=1.0)]
HueDeg = Annotated[float, Field(ge=0.0, lt=360.0)]


class CameraIntrinsics(FrozenModel):
    """Pinhole intrinsics with the OpenCV (Brown-Conrady) distortion model."""

    width_px: Annotated[int, Field(gt=0, le=8192)] = 500  # image width
    height_px: Annotated[int, Field(gt=0, le=8192)] = 375  # image height
    fx: Annotated[float, Field(gt=1.0, le=1e5)] = 500.0  # [px] focal length along u
    fy: Annotated[float, Field(gt=1.0, le=1e5)] = 500.0  # [px] focal length along v
    cx: Annotated[float, Field(ge=-1e4, le=1e4)] = 250.0  # [px] principal point u (OpenCV px conv.)
    cy: Annotated[float, Field(ge=-1e4, le=1e4)] = 187.5  # [px] principal point v (OpenCV px conv.)
    k1: Annotated[float, Field(ge=-10.0, le=10.0)] = 0.0  # radial distortion r^2 coefficient
    k2: Annotated[float, Field(ge=-10.0, le=10.0)] = 0.0  # radial distortion r^4 coefficient
    p1: Annotated[float, Field(ge=-1.0, le=1.0)] = 0.0  # tangential distortion coefficient 1
    p2: Annotated[float, Field(ge=-1.0, le=1.0)] = 0.0  # tangential distortion coefficient 2
    k3: Annotated[float, Field(ge=-10.0, le=10.0)] = 0.0  # radial distortion r^6 coefficient


class VisionConfig(FrozenModel):
    """Frozen configuration of the ball detector, ROI tracker and pitcher-hand tracker."""

    # --- ball colour test (equalised HSL clustering, paper 3.1) ---
    ball_hue_deg: HueDeg = 27.0  # [deg] centre of the ball's hue window (orange (1, .45, 0))
    hue_halfwidth_deg: Annotated[float, Field(gt=1.0, le=90.0)] = 14.0  # [deg] hue half-width
    hue_hist: tuple[Unit, ...] | None = None  # learned hue weights, bins over [0, 360) deg
    hue_weight_min: Annotated[float, Field(gt=0.0, le=1.0)] = 0.35  # min hue weight to keep a px
    s_min: Unit = 0.72  # min HLS saturation (rejects brown, S = 0.54, and grey)
    s_max: Unit = 1.0  # max HLS saturation
    l_min: Unit = 0.06  # min HLS lightness (rejects dark, noise-dominated pixels)
    l_max: Unit = 0.75  # max HLS lightness (rejects specular white and pale tints, whose S is high)
    # --- blob filtering ---
    morph_kernel_px: Annotated[int, Field(ge=1, le=15)] = 3  # close+open kernel side (1 = off)
    min_blob_area_px: Annotated[int, Field(ge=1, le=100_000)] = 12  # smaller blobs are noise
    max_blob_area_px: Annotated[int, Field(ge=1, le=10_000_000)] = 120_000  # larger: not the ball
    min_fill_ratio: Annotated[float, Field(ge=0.0, le=1.0)] = 0.35  # blob area / fitted disc area
    pred_gate_radii: Annotated[float, Field(gt=0.0, le=1000.0)] = 6.0  # proximity scale (radii)
    # --- dynamic windowing / tracking ---
    roi_size_px: Annotated[int, Field(ge=16, le=4096)] = 150  # side of the square ROI window
    roi_radius_factor: Annotated[float, Field(ge=0.0, le=20.0)] = 3.0  # ROI side >= this * radius
    lost_after_frames: Annotated[int, Field(ge=1, le=10_000)] = 10  # misses before LOST
    frame_period_s: Annotated[float, Field(gt=1e-4, le=1.0)] = 1.0 / 112.0  # [s] camera period
    track_alpha: Annotated[float, Field(gt=0.0, le=1.0)] = 0.85  # alpha-beta position gain
    track_beta: Annotated[float, Field(ge=0.0, le=2.0)] = 0.5  # alpha-beta velocity gain
    external_max_age_s: Annotated[float, Field(ge=0.0, le=1.0)] = 0.02  # [s] ext. pred. freshness
    # --- the estimator's prediction as the ROI's external prediction ---
    use_estimate: bool = True  # project the trajectory estimate into the next frame
    track_min_hits: Annotated[int, Field(ge=1, le=1000)] = 3  # hits in a row: track beats estimate
    full_search_every: Annotated[int, Field(ge=1, le=1000)] = 4  # n-th miss: full frame anyway
    estimate_max_age_s: Annotated[float, Field(gt=0.0, le=5.0)] = 0.25  # [s] newest sample's age
    joint_state_max_age_s: Annotated[float, Field(gt=0.0, le=1.0)] = 0.05  # [s] extrapolation span
    # --- camera ---
    intrinsics: CameraIntrinsics = CameraIntrinsics()  # pinhole + distortion of the palm camera
    # --- pitcher's glove (green (0.1, 0.6, 0.2)) ---
    glove_hue_deg: HueDeg = 132.0  # [deg] centre of the glove's hue window
    glove_hue_halfwidth_deg: Annotated[float, Field(gt=1.0, le=90.0)] = 20.0  # [deg] half-width
    glove_s_min: Unit = 0.45  # min HLS saturation of glove pixels
    glove_s_max: Unit = 1.0  # max HLS saturation of glove pixels
    glove_min_area_px: Annotated[int, Field(ge=1, le=100_000)] = 15  # smaller green blobs: noise
    throw_margin_px: Annotated[float, Field(ge=0.0, le=1000.0)] = 1.0  # [px] min ball-glove gap
    throw_margin_radii: Annotated[float, Field(ge=0.0, le=100.0)] = 0.3  # gap min, in ball radii
    throw_disp_radii: Annotated[float, Field(ge=0.0, le=100.0)] = 0.2  # throw: off held offset
    throw_confirm_frames: Annotated[int, Field(ge=1, le=100)] = 2  # consecutive separated frames
    # departure test (vision_service.pitcher): the sub-pixel ball-glove offset against a
    # quadratic fitted to its recent held history
    throw_fit_frames: Annotated[int, Field(ge=4, le=200)] = 20  # offsets in the held fit
    throw_fit_min_frames: Annotated[int, Field(ge=3, le=200)] = 12  # fewer: no departure test
    throw_depart_min_px: Annotated[float, Field(gt=0.0, le=100.0)] = 0.2  # [px] 1-frame min
    throw_depart_sigmas: Annotated[float, Field(gt=0.0, le=100.0)] = 4.5  # 1-frame, in std errs
    throw_noise_floor_px: Annotated[float, Field(gt=0.0, le=10.0)] = 0.04  # [px] min offset noise
    throw_weak_ratio: Annotated[float, Field(gt=0.0, le=1.0)] = 0.7  # 2-frame test / 1-frame
    throw_weak_growth: Annotated[float, Field(ge=1.0, le=10.0)] = 1.2  # 2-frame: min growth of d

    @model_validator(mode="after")
    def _check_ranges(self) -> VisionConfig:
        """Reject empty S/L ranges, an inverted area range and a window larger than the image."""
        if self.s_min >= self.s_max:
            raise ValueError(f"s_min ({self.s_min}) must be < s_max ({self.s_max})")
        if self.l_min >= self.l_max:
            raise ValueError(f"l_min ({self.l_min}) must be < l_max ({self.l_max})")
        if self.glove_s_min >= self.glove_s_max:
            raise ValueError("glove_s_min must be < glove_s_max")
        if self.min_blob_area_px >= self.max_blob_area_px:
            raise ValueError("min_blob_area_px must be < max_blob_area_px")
        if self.throw_fit_min_frames > self.throw_fit_frames:
            raise ValueError("throw_fit_min_frames must not exceed throw_fit_frames")
        if self.hue_hist is not None and len(self.hue_hist) < 8:
            raise ValueError("hue_hist needs at least 8 bins")
        intr = self.intrinsics
        if self.roi_size_px > min(intr.width_px, intr.height_px):
            raise ValueError(
                f"roi_size_px ({self.roi_size_px}) exceeds the image "
                f"({intr.width_px}x{intr.height_px})"
            )
        return self

    @property
    def image_size(self) -> tuple[int, int]:
        """Image (width, height) in pixels."""
        return (self.intrinsics.width_px, self.intrinsics.height_px)
