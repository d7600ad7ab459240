"""Tests of the pitcher-hand (glove) tracker: HELD until the throw, then THROWN (latched)."""

from __future__ import annotations

import numpy as np
import pytest

from tests.vision.scenes import glove_scene
from vision_service.config import VisionConfig
from vision_service.detector import BallDetector
from vision_service.pitcher import PitcherHandTracker, ThrowState

DT = 1.0 / 112.0


def run_throw(
    t_release: float, offset: tuple[float, float], vel: tuple[float, float], n: int = 24
) -> list[tuple[int, ThrowState, float | None]]:
    """A wind-up (glove and ball move together, ball hidden for 3 frames) then a throw."""
    det, tr = BallDetector(), PitcherHandTracker()
    out = []
    for k in range(n):
        t = k * DT
        glove = (300.0 + 1.5 * k, 160.0 - 0.5 * k)  # the hand keeps moving
        ball = (glove[0] + offset[0], glove[1] + offset[1])
        if t > t_release:
            s = (t - t_release) / DT  # [frames]
            ball = (ball[0] + vel[0] * s, ball[1] + vel[1] * s)
        hidden = 3 <= k <= 5
        if hidden:  # the ball is tucked behind the glove's centre
            ball = glove
        img = glove_scene(glove, ball, 6.0, seed=k, ball_in_front=not hidden)
        x0, y0 = 200, 80
        win = img[y0 : y0 + 150, x0 : x0 + 150]
        d = det.detect(win, (x0, y0))
        if hidden:
            assert not d.found  # fully occluded by the glove
        st = tr.update(k, t, win, (x0, y0), d)
        out.append((k, st.state, st.release_time))
    return out


@pytest.mark.parametrize(
    "offset, vel",
    [((0.0, -14.0), (0.0, -3.0)), ((3.0, -4.0), (3.0, -2.0)), ((-12.0, 9.0), (-2.5, 2.5))],
)
def test_held_then_thrown(offset: tuple[float, float], vel: tuple[float, float]) -> None:
    """HELD through the wind-up and full occlusion; THROWN within 2 frames of the release."""
    k_rel = 12
    t_rel = (k_rel + 0.4) * DT
    seq = run_throw(t_rel, offset, vel)
    for k, state, _ in seq:
        if k <= k_rel:
            assert state is ThrowState.HELD, k
    thrown = [k for k, s, _ in seq if s is ThrowState.THROWN]
    assert thrown and thrown[0] <= k_rel + 2, thrown
    release = seq[thrown[0]][2]
    assert release is not None
    assert abs(release - t_rel) < 1.0 * DT, (release - t_rel) / DT


def test_thrown_is_latched_when_glove_leaves_window() -> None:
    """After THROWN, frames without the glove (ROI follows the ball) keep THROWN."""
    det, tr = BallDetector(), PitcherHandTracker()
    state = None
    for k in range(10):
        ball = (300.0, 150.0 - (0.0 if k < 3 else 4.0 * (k - 3)))
        img = glove_scene((300.0, 166.0), ball, 6.0, seed=k)
        state = tr.update(k, k * DT, img, (0, 0), det.detect(img))
    assert state is not None and state.state is ThrowState.THROWN
    rel = state.release_time
    img = glove_scene((-100.0, -100.0), (250.0, 100.0), 6.0)  # glove out of view
    for k in range(10, 14):
        st = tr.update(k, k * DT, img, (0, 0), det.detect(img))
        assert st.state is ThrowState.THROWN and st.release_time == rel
    tr.reset()
    assert tr.state is ThrowState.HELD


def test_ball_alone_without_glove_stays_held() -> None:
    """No glove in view: no separation can be measured, so the state stays HELD."""
    det, tr = BallDetector(), PitcherHandTracker()
    for k in range(6):
        img = glove_scene((-100.0, -100.0), (200.0 + 5 * k, 150.0), 6.0, seed=k)
        st = tr.update(k, k * DT, img, (0, 0), det.detect(img))
        assert st.state is ThrowState.HELD and st.glove is None


def test_glove_centroid_reported() -> None:
    """While held, the glove centroid is reported in full-frame pixels."""
    det, tr = BallDetector(), PitcherHandTracker()
    img = glove_scene((300.0, 160.0), (300.0, 146.0), 6.0)
    win = img[80:230, 200:350]
    st = tr.update(0, 0.0, win, (200, 80), det.detect(win, (200, 80)))
    assert st.glove is not None
    assert np.hypot(st.glove[0] - 300.0, st.glove[1] - 160.0) < 2.0


@pytest.mark.parametrize("offset", [(0.0, -14.0), (3.0, -4.0), (-12.0, 9.0)])
def test_long_windup_never_thrown(offset: tuple[float, float]) -> None:
    """A moving hand holding the ball (with noise and an occlusion) stays HELD."""
    seq = run_throw(1e9, offset, (0.0, 0.0), n=20)
    assert all(s is ThrowState.HELD for _, s, _ in seq)


def physical_throw(
    k_rel: float | None,
    offset: tuple[float, float],
    acc: tuple[float, float],
    n: int = 40,
    hidden: tuple[int, ...] = (5, 6, 7),
    looming: float = 0.0,
    toward_glove_at: int | None = None,
) -> list[tuple[int, ThrowState, float | None, float | None]]:
    """A long wind-up on an accelerating path, then a release with zero relative velocity.

    After the release (at frame ``k_rel``, fractional) the ball drifts off its held place by
    0.5 * acc * s^2 (s in frames, acc in px/frame^2), as it does when the hand goes on
    round its arc while the ball flies on: the simulator's standard throws give about
    0.5 px/frame^2. ``looming`` grows glove, ball and offset by that fraction per frame (the
    hand coming closer). ``toward_glove_at``: at that frame only, the ball is pushed 0.6 px
    towards the glove (noise or a squeeze, not a release). The window follows the glove.
    """
    det, tr = BallDetector(), PitcherHandTracker()
    out = []
    for k in range(n):
        t = k * DT
        scale = 1.0 + looming * k
        glove = (250.0 + 1.5 * k + 0.02 * k * k, 200.0 - 0.5 * k - 0.03 * k * k)
        off = (offset[0] * scale, offset[1] * scale)
        ball = (glove[0] + off[0], glove[1] + off[1])
        if k_rel is not None and k > k_rel:
            s = k - k_rel
            ball = (ball[0] + 0.5 * acc[0] * s * s, ball[1] + 0.5 * acc[1] * s * s)
        if toward_glove_at == k:
            n_off = float(np.hypot(*off))
            ball = (ball[0] - 0.6 * off[0] / n_off, ball[1] - 0.6 * off[1] / n_off)
        is_hidden = k in hidden
        if is_hidden:
            ball = glove
        img = glove_scene(glove, ball, 6.0 * scale, seed=100 + k,
                          ball_in_front=not is_hidden, glove_scale=scale)
        x0, y0 = round(glove[0]) - 75, round(glove[1]) - 75
        win = img[y0 : y0 + 150, x0 : x0 + 150]
        st = tr.update(k, t, win, (x0, y0), det.detect(win, (x0, y0)))
        out.append((k, st.state, st.release_time, st.departure_px))
    return out


@pytest.mark.parametrize(
    "offset, acc",
    [((0.0, -14.0), (0.0, -0.5)), ((3.0, -4.0), (0.3, -0.4)), ((-12.0, 9.0), (-0.35, 0.35)),
     ((0.0, -3.0), (0.0, -0.5))],
)
def test_physical_release_decided_within_two_frames(
    offset: tuple[float, float], acc: tuple[float, float]
) -> None:
    """A sub-pixel departure: THROWN at the second frame after release, not before.

    The ball is 0.56 px off its held place there; the release time is found within 0.75
    frame. (0, -3): the ball in front of the glove, where no silhouette gap opens for several
    frames.
    """
    k_rel = 30.5
    seq = physical_throw(k_rel, offset, acc)
    assert all(s is ThrowState.HELD for k, s, _, _ in seq if k < k_rel)
    thrown = [k for k, s, _, _ in seq if s is ThrowState.THROWN]
    assert thrown and thrown[0] - k_rel <= 2.0, thrown
    release = seq[thrown[0]][2]
    assert release is not None
    assert abs(release / DT - k_rel) < 0.75, release / DT - k_rel


def test_looming_accelerating_windup_never_thrown() -> None:
    """The hand coming closer (everything grows 1 %/frame) on a curved path: HELD."""
    for seed_shift in (0, 7):
        seq = physical_throw(None, (2.0, -12.0), (0.0, 0.0), n=50, looming=0.01,
                             hidden=(5 + seed_shift, 6 + seed_shift))
        assert all(s is ThrowState.HELD for _, s, _, _ in seq)
        deps = [d for _, _, _, d in seq if d is not None]
        assert len(deps) > 20  # the departure test did run


def test_departure_towards_the_glove_is_not_a_throw() -> None:
    """The one-frame test is one-sided: the ball pushed 0.6 px into the glove stays HELD."""
    seq = physical_throw(None, (0.0, -14.0), (0.0, 0.0), toward_glove_at=30)
    assert seq[30][3] is not None and seq[30][3] < -0.3  # seen, as a negative departure
    assert all(s is ThrowState.HELD for _, s, _, _ in seq)


@pytest.mark.parametrize("d0, d1, growth, thrown", [
    (0.17, 0.18, 1.0, True),  # any growth passes
    (0.17, 0.18, None, False),  # default: an offset that stepped and stays (clutter)
    (0.17, 0.21, None, True),  # grows as a departure from the hand does (x1.24)
    (0.12, 0.18, None, False),  # the first frame under 0.7 x its threshold
])
def test_two_frame_test_asks_the_departure_to_grow(d0: float, d1: float, growth: float | None,
                                                   thrown: bool) -> None:
    """Test 2: two consecutive departures over 0.7 x the threshold, growing 1.2x at least.

    A departure from the hand grows as s^2 (x1.21 a frame still 10 frames after the
    release); a centroid that steps once over background clutter of the ball's hue and stays
    does not.
    """
    from vision_service.pitcher import _Obs

    cfg = VisionConfig() if growth is None else VisionConfig(throw_weak_growth=growth)
    tr = PitcherHandTracker(cfg)
    prev = _Obs(40, 40 * DT, (0.0, -14.0), d0, 0.224, None, 1.0)
    obs = _Obs(41, 41 * DT, (0.0, -14.0), d1, 0.224, None, 1.0)
    tr._obs = [prev, obs]
    assert (tr._departed(obs) == "departure") is thrown


def test_departure_threshold_rises_with_a_short_history() -> None:
    """Fewer held frames give a less certain prediction: the threshold is higher."""
    cfg = VisionConfig(throw_fit_min_frames=8)
    det = BallDetector()

    def thresholds(hidden: tuple[int, ...]) -> float:
        tr = PitcherHandTracker(cfg)
        for k in range(22):
            glove = (250.0 + 1.5 * k, 200.0 - 0.5 * k)
            ball = glove if k in hidden else (glove[0], glove[1] - 14.0)
            img = glove_scene(glove, ball, 6.0, seed=k, ball_in_front=k not in hidden)
            x0, y0 = round(glove[0]) - 75, round(glove[1]) - 75
            win = img[y0 : y0 + 150, x0 : x0 + 150]
            tr.update(k, k * DT, win, (x0, y0), det.detect(win, (x0, y0)))
        thr = tr._obs[-1].threshold
        assert thr is not None
        return thr

    assert thresholds(tuple(range(12))) > thresholds(())


def test_no_separation_before_a_held_gap_is_known() -> None:
    """A gap that opens over the first frames, before any held gap was measured, is no throw.

    A blurred glove leaves a gap of a pixel or two round the ball it holds; in the first
    frames of the wind-up no held gap is known yet, and noise opening it by 0.3 px a frame
    looked like a ball leaving the hand (stress conditions: "thrown" at the second frame).
    """
    det, tr = BallDetector(), PitcherHandTracker()
    for k in range(30):
        gap = 2.5 + 0.3 * min(k, 3)  # [px] opens over frames 0-3, then holds
        img = glove_scene((300.0, 166.0), (300.0, 166.0 - 17.0 - gap), 6.0, seed=k)
        st = tr.update(k, k * DT, img, (0, 0), det.detect(img))
        assert st.state is ThrowState.HELD, (k, st.gap_px)
