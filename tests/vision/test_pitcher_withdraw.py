"""The pitcher tracker's decision can be taken back: a ball still on the glove is HELD again."""

from __future__ import annotations

from tests.vision.scenes import glove_scene
from vision_service.detector import BallDetector
from vision_service.pitcher import PitcherHandTracker, PitcherState, ThrowState

DT = 1.0 / 112.0
X0, Y0 = 200, 80  # the window's origin


def _frames(offsets: list[tuple[float, float]], tr: PitcherHandTracker | None = None,
            ) -> tuple[PitcherHandTracker, list[PitcherState]]:
    """The glove swinging as in a wind-up, the ball at ``offsets[k]`` from it in frame k."""
    det = BallDetector()
    tr = tr if tr is not None else PitcherHandTracker()
    out = []
    for k, (du, dv) in enumerate(offsets):
        glove = (270.0 + 0.8 * k, 165.0 - 0.3 * k)
        img = glove_scene(glove, (glove[0] + du, glove[1] + dv), 6.0, seed=k)
        win = img[Y0 : Y0 + 150, X0 : X0 + 150]
        out.append(tr.update(k, k * DT, win, (X0, Y0), det.detect(win, (X0, Y0))))
    return tr, out


def test_a_ball_at_a_constant_gap_from_the_glove_is_not_thrown() -> None:
    """A gap that stays (a blurred glove, a blob off the glove) is no ball leaving the hand."""
    _, states = _frames([(0.0, -20.0)] * 30)  # about 2 px between the ball and the glove
    assert states[0].gap_px is not None and states[0].gap_px > 1.8  # beyond the margin
    assert all(s.state is ThrowState.HELD for s in states)


def test_a_decision_on_a_glitch_is_withdrawn_when_the_ball_stays_on_the_glove() -> None:
    """A two-frame jump decides THROWN; the ball back on the glove takes it back."""
    held = (0.0, -14.0)
    offsets = [held] * 20 + [(0.0, -17.0), (0.0, -20.0)] + [held] * 20
    _, states = _frames(offsets)
    k_thrown = next(k for k, s in enumerate(states) if s.state is ThrowState.THROWN)
    assert k_thrown <= 21
    release = states[k_thrown].release_time
    k_held = next(k for k, s in enumerate(states) if k > k_thrown
                  and s.state is ThrowState.HELD)
    assert k_held - k_thrown <= 17  # within the confirmation window
    assert states[k_held].withdrawn_release == release
    assert not any(s.separated for s in states)


def test_a_real_release_is_confirmed_separated() -> None:
    """A ball that leaves the glove: THROWN, then separated within a few frames."""
    held = (0.0, -14.0)
    offsets = [held] * 20 + [(0.0, -14.0 - 0.4 * k * k) for k in range(1, 12)]
    _, states = _frames(offsets)
    k_thrown = next(k for k, s in enumerate(states) if s.state is ThrowState.THROWN)
    assert k_thrown <= 22
    k_sep = next(k for k, s in enumerate(states) if s.separated)
    assert k_sep - k_thrown <= 8
    assert all(s.state is ThrowState.THROWN for s in states[k_thrown:])


def test_after_a_withdrawal_the_real_release_is_decided_as_fast() -> None:
    """The held history is kept: the real release is decided within 2 frames of it."""
    held = (0.0, -14.0)
    k_rel = 42
    offsets = ([held] * 20 + [(0.0, -17.0), (0.0, -20.0)] + [held] * 20
               + [(0.0, -14.0 - 0.4 * k * k) for k in range(1, 9)])
    _, states = _frames(offsets)
    k_held = next(k for k, s in enumerate(states) if k > 21 and s.state is ThrowState.HELD)
    assert k_held < k_rel
    k_again = next(k for k, s in enumerate(states) if k > k_held
                   and s.state is ThrowState.THROWN)
    assert k_rel <= k_again <= k_rel + 2, k_again


def test_a_blob_of_another_size_away_from_the_glove_is_not_a_release() -> None:
    """The held ball hidden, a bigger orange blob off the glove: still HELD (another blob).

    In bright light a distractor passes the ball's colour test; without this check its
    offset from the glove (a jump of tens of pixels) fires the departure test.
    """
    det, tr = BallDetector(), PitcherHandTracker()
    states = []
    for k in range(30):
        glove = (270.0 + 0.8 * k, 165.0 - 0.3 * k)
        big = k >= 20
        ball = (glove[0] - 40.0, glove[1] - 30.0) if big else (glove[0], glove[1] - 14.0)
        img = glove_scene(glove, ball, 13.0 if big else 6.0, seed=k)
        win = img[Y0 : Y0 + 150, X0 : X0 + 150]
        d = det.detect(win, (X0, Y0))
        if big:
            assert d.found and d.radius_px > 2.0 * 6.0  # the detector does see it
        states.append(tr.update(k, k * DT, win, (X0, Y0), d))
    assert all(s.state is ThrowState.HELD for s in states)
