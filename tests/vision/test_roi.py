"""Tests of the dynamic window (ROI) tracker."""

from __future__ import annotations

import pytest

from vision_service.config import VisionConfig
from vision_service.detector import Detection
from vision_service.roi import RoiTracker, TrackState, Window

DT = 1.0 / 112.0


def seen(u: float, v: float, r: float = 8.0) -> Detection:
    return Detection(True, u, v, r, 0.9, 200, 1)


MISS = Detection.missing()


def test_starts_searching_full_frame() -> None:
    """Before any detection the window is the full frame and there is no prediction."""
    d = RoiTracker().update(0, 0.0, MISS)
    assert d.state is TrackState.SEARCHING
    assert d.roi == Window(0, 0, 500, 375)
    assert d.predicted is None


def test_window_centred_on_detection() -> None:
    """After a detection the 150x150 window is centred on the ball."""
    d = RoiTracker().update(0, 0.0, seen(260.0, 190.0))
    assert d.state is TrackState.TRACKING
    assert d.roi == Window(186, 116, 150, 150)
    assert d.roi.contains(260.0, 190.0)


@pytest.mark.parametrize(
    "u, v, x0, y0", [(3.0, 2.0, 0, 0), (499.0, 374.0, 350, 225), (10.0, 370.0, 0, 225)]
)
def test_window_clamped_inside_image(u: float, v: float, x0: int, y0: int) -> None:
    """Near the image's corners the window is clamped inside the image."""
    d = RoiTracker().update(0, 0.0, seen(u, v))
    assert (d.roi.x0, d.roi.y0, d.roi.width, d.roi.height) == (x0, y0, 150, 150)


def test_constant_velocity_prediction() -> None:
    """A ball moving at constant image velocity is predicted at the next exposure time."""
    tr = RoiTracker()
    for k in range(6):
        d = tr.update(k, k * DT, seen(100.0 + 4.0 * k, 200.0 - 2.0 * k, 6.0 + 0.1 * k))
    assert d.predicted is not None
    assert d.predicted[0] == pytest.approx(100.0 + 4.0 * 6, abs=1e-6)
    assert d.predicted[1] == pytest.approx(200.0 - 2.0 * 6, abs=1e-6)
    assert d.t_next == pytest.approx(6 * DT)


def test_miss_widens_then_lost_after_n() -> None:
    """A miss gives the full frame (SEARCHING, prediction kept); N misses declare LOST."""
    cfg = VisionConfig(lost_after_frames=4)
    tr = RoiTracker(cfg)
    tr.update(0, 0.0, seen(200.0, 200.0))
    tr.update(1, DT, seen(203.0, 200.0))
    for k in range(2, 5):
        d = tr.update(k, k * DT, MISS)
        assert d.state is TrackState.SEARCHING and d.roi == Window.full((500, 375))
        assert d.predicted is not None
    d = tr.update(5, 5 * DT, MISS)
    assert d.state is TrackState.LOST and d.predicted is None
    assert tr.state is TrackState.LOST
    d = tr.update(6, 6 * DT, seen(150.0, 150.0))  # found again: a new track
    assert d.state is TrackState.TRACKING and d.roi.contains(150.0, 150.0)


def test_dropped_frames_count_as_misses() -> None:
    """Misses are counted in frame numbers, so a gap in the frame counter counts."""
    tr = RoiTracker(VisionConfig(lost_after_frames=5))
    tr.update(0, 0.0, seen(200.0, 200.0))
    assert tr.update(5, 5 * DT, MISS).state is TrackState.LOST


def test_fresh_external_prediction_leads_a_young_track() -> None:
    """A fresh external prediction centres the window of a young track; a stale one is ignored."""
    tr = RoiTracker()
    tr.update(0, 0.0, seen(200.0, 200.0))
    tr.set_external_prediction(2 * DT, 300.0, 120.0, 9.0)
    d = tr.update(1, DT, seen(201.0, 200.0))
    assert d.predicted == pytest.approx((300.0, 120.0, 9.0), abs=1e-9)
    assert d.roi == Window(226, 46, 150, 150)
    tr.set_external_prediction(0.5, 300.0, 120.0)  # far from t_next: stale
    d = tr.update(2, 2 * DT, seen(202.0, 200.0))
    assert d.predicted is not None and d.predicted[0] == pytest.approx(203.0, abs=0.5)


def test_window_grows_with_a_near_ball() -> None:
    """A ball whose radius exceeds ROI / factor gets a larger window (up to the image).

    The window grows in 25 px steps (few distinct sizes for the camera): 3 x 80 px -> 250.
    """
    d = RoiTracker().update(0, 0.0, seen(250.0, 187.5, 80.0))
    assert d.roi.width == 250 and d.roi.height == 250
    d = RoiTracker().update(0, 0.0, seen(250.0, 187.5, 200.0))
    assert (d.roi.width, d.roi.height) == (500, 375)


def _established(tr: RoiTracker, n: int = 4) -> None:
    for k in range(n):
        tr.update(k, k * DT, seen(200.0 + 3.0 * k, 200.0))


def test_established_track_is_not_overridden() -> None:
    """After track_min_hits detections in a row the image track wins over the estimate."""
    tr = RoiTracker(VisionConfig(track_min_hits=3))
    _established(tr)
    tr.set_external_prediction(5 * DT, 320.0, 150.0, 9.0)
    d = tr.update(4, 4 * DT, seen(212.0, 200.0))
    assert not d.from_external
    assert d.predicted is not None and d.predicted[0] == pytest.approx(215.0, abs=0.5)


def test_external_prediction_windows_the_search_after_a_miss() -> None:
    """After a miss the window follows the estimate; every n-th miss in a row is a full frame."""
    tr = RoiTracker(VisionConfig(full_search_every=3, lost_after_frames=10))
    _established(tr)
    for k, full in ((4, False), (5, False), (6, True), (7, False), (8, False), (9, True)):
        tr.set_external_prediction((k + 1) * DT, 300.0 + k, 150.0, 9.0)
        d = tr.update(k, k * DT, MISS)
        assert d.from_external and d.state is TrackState.SEARCHING
        assert d.predicted == pytest.approx((300.0 + k, 150.0, 9.0))
        assert (d.roi == Window.full((500, 375))) is full
        if not full:
            assert d.roi.width == 150 and d.roi.contains(300.0 + k, 150.0)
    d = tr.update(10, 10 * DT, seen(310.0, 151.0))  # found in the window: tracking again
    assert d.state is TrackState.TRACKING


def test_full_search_every_miss_when_configured() -> None:
    """full_search_every=1: every miss searches the full frame (the estimate only as prior)."""
    tr = RoiTracker(VisionConfig(full_search_every=1))
    _established(tr)
    tr.set_external_prediction(5 * DT, 300.0, 150.0, 9.0)
    d = tr.update(4, 4 * DT, MISS)
    assert d.from_external and d.roi == Window.full((500, 375))
    assert d.prediction is not None and d.prediction.u == pytest.approx(300.0)


def test_external_prediction_carries_a_lost_track() -> None:
    """LOST (image track dropped), the window is still centred on the estimate."""
    tr = RoiTracker(VisionConfig(lost_after_frames=2))
    _established(tr)
    for k in (4, 5):
        tr.set_external_prediction((k + 1) * DT, 280.0, 160.0)
        d = tr.update(k, k * DT, MISS)
    assert d.state is TrackState.LOST
    assert d.from_external and d.roi.contains(280.0, 160.0) and d.roi.width == 150


def test_external_prediction_off_the_image_is_ignored() -> None:
    """An estimate projected outside the image gives no window (full frame, own prediction)."""
    tr = RoiTracker()
    _established(tr)
    tr.set_external_prediction(5 * DT, 520.0, 150.0, 9.0)
    d = tr.update(4, 4 * DT, MISS)
    assert not d.from_external and d.roi == Window.full((500, 375))
    assert d.predicted is not None and d.predicted[0] == pytest.approx(215.0, abs=0.5)


def test_cleared_external_prediction_is_not_reused() -> None:
    """Cleared (no estimate for this frame) or after a restart, the old prediction is gone."""
    tr = RoiTracker()
    tr.set_external_prediction(DT, 300.0, 150.0)
    tr.clear_external_prediction()
    assert not tr.update(0, 0.0, MISS).from_external
    tr.set_external_prediction(2 * DT, 300.0, 150.0)
    tr.restart()
    assert not tr.update(1, DT, MISS).from_external
