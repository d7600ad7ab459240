"""Tests of the equalised-HSL ball detector on synthetic frames."""

from __future__ import annotations

import math

import cv2
import numpy as np
import pytest

from ballcatch.bench.vision_core import draw_ball, finish
from tests.vision.scenes import scene
from vision_service.config import VisionConfig
from vision_service.detector import (
    BallDetector,
    Detection,
    ImageFormatError,
    Prediction,
    chroma_saturation,
)


@pytest.fixture(scope="module")
def det() -> BallDetector:
    return BallDetector()


@pytest.mark.parametrize("gain", [0.6, 0.8, 1.0, 1.2, 1.4])
@pytest.mark.parametrize("radius", [4.5, 8.0, 15.0, 30.0])
def test_centroid_subpixel_under_lighting(det: BallDetector, gain: float, radius: float) -> None:
    """The centroid is within 0.5 px of the true sub-pixel centre for +-40 % lighting."""
    rng = np.random.default_rng(int(gain * 10 + radius))
    for k in range(4):
        c = (float(rng.uniform(60, 440)), float(rng.uniform(50, 325)))
        img = scene(int(radius * 100 + gain * 10 + k), c, radius, gain=gain, noise=4.0)
        d = det.detect(img)
        assert d.found
        assert math.hypot(d.u - c[0], d.v - c[1]) < 0.5, (c, d)
        assert abs(d.radius_px - radius) < max(1.0, 0.1 * radius)
        assert 0.0 < d.confidence <= 1.0


def test_no_false_detection_on_distractors(det: BallDetector) -> None:
    """Red, yellow and brown distractors, a green glove and grey clutter give no detection."""
    for seed in range(40):
        for gain in (0.6, 1.0, 1.4):
            d = det.detect(scene(seed, None, gain=gain, noise=4.0))
            assert not d.found, (seed, gain, d)
            assert math.isnan(d.u) and d.confidence == 0.0


def test_brown_ball_is_not_the_ball(det: BallDetector) -> None:
    """A brown disc (same hue as orange, S = 0.54) of the ball's size is rejected."""
    img = np.full((375, 500, 3), 0.4)
    draw_ball(img, (200.3, 150.7), 12.0, rgb=(0.5, 0.3, 0.15))
    assert not det.detect(finish(img, np.random.default_rng(0), 1.3, 3.0)).found


@pytest.mark.parametrize("gain", [1.5, 1.8, 2.0])
def test_brown_under_bright_light_is_not_the_ball(det: BallDetector, gain: float) -> None:
    """Brightened, a brown disc keeps its chroma ratio (0.54): still rejected.

    HLS's S of the same pixels rises with the light above L = 0.5 (0.76 at x1.8, over the
    ball's 0.72: the brown poster of the simulated scene at light x1.5-2.0 was taken for the
    ball); the detector's saturation does not.
    """
    img = np.full((375, 500, 3), 0.4)
    cv2.circle(img, (200, 150), 12, (0.5, 0.3, 0.15), -1, cv2.LINE_AA)  # a flat brown poster
    frame = finish(img, np.random.default_rng(1), gain, 3.0)
    assert not det.detect(frame).found
    core = frame[146:155, 196:205].reshape(-1, 1, 3)
    hls_s = cv2.cvtColor(core, cv2.COLOR_RGB2HLS_FULL)[:, 0, 2] / 255.0
    if gain >= 1.8:  # what the HLS test saw
        assert float(np.median(hls_s)) > det.cfg.s_min


def test_chroma_saturation_is_exposure_invariant() -> None:
    """(max - min) / (max + min) is the same under any exposure until a channel clips."""
    base = np.array([[[0.5, 0.3, 0.15], [1.0, 0.45, 0.02], [0.1, 0.6, 0.2]]])
    ref = chroma_saturation(np.rint(base * 120).astype(np.uint8))
    for gain in (60, 180, 250):
        got = chroma_saturation(np.rint(base * gain).astype(np.uint8))
        np.testing.assert_allclose(got, ref, atol=0.02)
    np.testing.assert_allclose(ref[0], [0.538, 0.96, 0.714], atol=0.01)


def test_window_origin_gives_full_frame_coordinates(det: BallDetector) -> None:
    """Detecting in a window with its origin gives the same full-frame pixel as the full frame."""
    c = (321.37, 141.82)
    img = scene(5, c, 10.0)
    full = det.detect(img)
    x0, y0 = 250, 70
    win = det.detect(img[y0 : y0 + 150, x0 : x0 + 150], (x0, y0))
    assert win.found and full.found
    assert abs(win.u - full.u) < 1e-9 and abs(win.v - full.v) < 1e-9
    assert math.hypot(win.u - c[0], win.v - c[1]) < 0.5


@pytest.mark.parametrize("cut", [0.2, 0.35, 0.5])
def test_ball_partly_outside_window(det: BallDetector, cut: float) -> None:
    """A ball cut by the window's left edge is located by the circle fit (within 1 px)."""
    r = 14.0
    c = (200.4, 180.6)
    img = scene(7, c, r)
    x0 = int(c[0] - r + cut * 2 * r)  # the window starts inside the ball
    d = det.detect(img[100:250, x0 : x0 + 150], (x0, 100))
    assert d.found
    assert math.hypot(d.u - c[0], d.v - c[1]) < 1.0, d
    assert abs(d.radius_px - r) < 1.0


def test_ball_partly_occluded(det: BallDetector) -> None:
    """A ball a quarter hidden by a grey bar is still located within 1 px."""
    r = 15.0
    c = (240.3, 190.2)
    img = scene(8, c, r)
    img[100:300, int(c[0] + 0.5 * r) : int(c[0] + 0.5 * r) + 30] = 90  # occluder
    d = det.detect(img)
    assert d.found
    assert math.hypot(d.u - c[0], d.v - c[1]) < 1.0, d


def test_prediction_selects_nearest_ball(det: BallDetector) -> None:
    """With two balls in view the one near the predicted position and size is chosen."""
    img = np.full((375, 500, 3), 0.4)
    draw_ball(img, (100.2, 100.7), 12.0)
    draw_ball(img, (350.6, 250.1), 8.0)
    frame = finish(img, np.random.default_rng(1), 1.0, 2.0)
    near = det.detect(frame, prediction=Prediction(345.0, 255.0, 8.0))
    assert near.n_candidates == 2
    assert math.hypot(near.u - 350.6, near.v - 250.1) < 0.5
    free = det.detect(frame)  # without a prediction: the largest
    assert math.hypot(free.u - 100.2, free.v - 100.7) < 0.5


def test_far_prediction_lowers_confidence(det: BallDetector) -> None:
    """A detection far from the prediction has a lower confidence than one near it."""
    img = scene(9, (250.0, 180.0), 10.0)
    near = det.detect(img, prediction=Prediction(252.0, 181.0, 10.0))
    far = det.detect(img, prediction=Prediction(450.0, 50.0, 10.0))
    assert near.found and far.found
    assert far.confidence < 0.5 * near.confidence


def test_small_blobs_filtered() -> None:
    """Blobs below the minimum area are dropped (not found, no candidates)."""
    img = np.full((100, 100, 3), 100, np.uint8)
    cv2.circle(img, (50, 50), 1, (255, 115, 0), -1)
    d = BallDetector(VisionConfig(morph_kernel_px=1, min_blob_area_px=20)).detect(img)
    assert d == Detection.missing(0)


def test_bad_image_raises(det: BallDetector) -> None:
    """A grey or float image is refused with ImageFormatError."""
    with pytest.raises(ImageFormatError):
        det.detect(np.zeros((10, 10), np.uint8))
    with pytest.raises(ImageFormatError):
        det.detect(np.zeros((10, 10, 3), np.float64))  # type: ignore[arg-type]


def test_wrapping_hue_window() -> None:
    """A hue window that wraps around 0 deg (a red ball) uses the look-up-table path."""
    cfg = VisionConfig(ball_hue_deg=358.0, hue_halfwidth_deg=12.0, s_min=0.6)
    img = np.full((200, 200, 3), 0.4)
    draw_ball(img, (90.3, 110.8), 10.0, rgb=(0.9, 0.05, 0.1))
    d = BallDetector(cfg).detect(finish(img, np.random.default_rng(2), 1.0, 2.0))
    assert d.found and math.hypot(d.u - 90.3, d.v - 110.8) < 0.5


@pytest.mark.parametrize("pred", [Prediction(1e200, -1e200, 1e180), Prediction(1e200, 5.0),
                                  Prediction(math.inf, 3.0, 5.0), Prediction(math.nan, 3.0)])
def test_an_absurd_prediction_never_raises(det: BallDetector, pred: Prediction) -> None:
    """A prediction far off or not a number (a world that skipped ahead): nothing raises.

    The ball in view is still found, with its confidence in [0, 1].
    """
    c = (321.37, 141.82)
    d = det.detect(scene(5, c, 10.0), prediction=pred)
    assert d.found and math.hypot(d.u - c[0], d.v - c[1]) < 0.5
    assert 0.0 <= d.confidence <= 1.0
