"""Tests of the pitcher-hand (glove) tracker: HELD until the throw, then THROWN (latched)."""

from __future__ import annotations

import numpy as np
import pytest

from tests.vision.scenes import glove_scene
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
