"""Tests of the colour calibration from labelled frames."""

from __future__ import annotations

import colorsys
import math

import numpy as np
import pytest

from schemas.errors import ConfigError
from tests.vision.scenes import scene
from vision_service.calibration import calibrate
from vision_service.config import VisionConfig
from vision_service.detector import BallDetector


def hue_rgb(hue_deg: float) -> tuple[float, float, float]:
    r, g, b = colorsys.hls_to_rgb(hue_deg / 360.0, 0.5, 1.0)
    return (r, g, b)


@pytest.mark.parametrize("true_hue", [18.0, 27.0, 36.0])
def test_calibration_recovers_hue(true_hue: float) -> None:
    """From 3 frames of a ball of a given hue, the fitted hue is within 2 deg of it."""
    rgb = hue_rgb(true_hue)
    centres = [(150.3, 120.2, 14.0), (320.7, 250.1, 10.0), (400.2, 90.6, 18.0)]
    frames = [scene(i, c[:2], c[2], rgb=rgb, gain=1.0) for i, c in enumerate(centres)]
    cfg = calibrate(frames, centres)
    assert abs(cfg.ball_hue_deg - true_hue) < 2.0
    assert cfg.hue_hist is not None and len(cfg.hue_hist) == 72
    assert cfg.s_min > 0.6  # still rejects brown (S = 0.54)


def test_calibrated_detector_finds_a_redder_ball_under_lighting() -> None:
    """A ball of hue 12 deg, missed by the default config, is found after calibration at 0.6-1.4."""
    rgb = hue_rgb(12.0)
    centres = [(150.3, 120.2, 14.0), (320.7, 250.1, 10.0)]
    frames = [scene(20 + i, c[:2], c[2], rgb=rgb) for i, c in enumerate(centres)]
    det = BallDetector(calibrate(frames, centres, VisionConfig()))
    for gain in (0.6, 1.0, 1.4):
        c = (260.4, 170.8)
        d = det.detect(scene(40, c, 12.0, rgb=rgb, gain=gain))
        assert d.found and math.hypot(d.u - c[0], d.v - c[1]) < 0.5
        assert not det.detect(scene(41, None, gain=gain)).found


def test_mask_labels_accepted() -> None:
    """Boolean masks work as labels as well as (u, v, r)."""
    c = (200.5, 150.5, 15.0)
    img = scene(3, c[:2], c[2])
    ys, xs = np.mgrid[0:375, 0:500]
    mask = (xs - c[0]) ** 2 + (ys - c[1]) ** 2 < c[2] ** 2
    cfg = calibrate([img], [mask])
    assert abs(cfg.ball_hue_deg - 27.0) < 2.0


def test_bad_inputs_raise() -> None:
    """Mismatched lengths and balls with too few pixels raise ConfigError."""
    img = scene(0, None)
    with pytest.raises(ConfigError):
        calibrate([img], [])
    with pytest.raises(ConfigError):
        calibrate([img], [(10.0, 10.0, 1.0)])
