"""The lab's delays in lockstep (services.link_delay): which streams, how many steps, in order."""

from __future__ import annotations

import pytest

from schemas.throw import ThrowConditions
from services.link_delay import LinkDelays, delayed_pairs
from services.world import WorldConfig

DT = 0.002
BALL = "bc/r/vision/ball"
FRAME = "bc/r/camera/frame"


def test_the_delayed_pairs_are_the_camera_and_the_lab_link() -> None:
    """Frames to vision by the camera; vision's outputs and inputs across the two PCs."""
    assert delayed_pairs() == {
        ("camera/frame", "vision"): "camera",
        ("vision/ball", "estimator"): "link", ("vision/ball", "controller"): "link",
        ("vision/pitcher", "estimator"): "link", ("vision/pitcher", "controller"): "link",
        ("estimator/estimate", "vision"): "link", ("robot/joint_state", "vision"): "link",
    }


@pytest.mark.parametrize(("ms", "steps"), [(0.0, 0), (0.9, 0), (1.0, 1), (2.9, 1), (3.0, 2),
                                           (6.0, 3), (8.93, 4)])
def test_a_delay_is_whole_steps_and_a_message_arrives_that_many_later(ms: float,
                                                                      steps: int) -> None:
    """Without jitter, what is published in step j is seen at step j + round(ms / 2)."""
    d = LinkDelays("r", 0.0, ms * 1e-3, 0.0, DT, seed=1)
    assert d.active == (steps > 0)
    for k in range(100, 130):
        d.begin_step(k)
        seen = d.visible_step(BALL, "controller", k)
        assert seen == (k - steps if k - steps >= 100 else None)
        assert d.visible_step(BALL, "sim", k) == k  # not a delayed pair: everything
        assert d.visible_step(FRAME, "vision", k) == k  # no camera latency here


def test_the_camera_latency_delays_only_the_frames_to_vision() -> None:
    d = LinkDelays("r", 0.008, 0.0, 0.0, DT, seed=1)
    assert set(d.lag) == {(FRAME, "vision")} and d.lag[(FRAME, "vision")] == 4


def test_jitter_keeps_each_stream_in_order_and_within_its_bounds() -> None:
    """With jitter each step's lag is 2 + 0..3 steps; what is seen never goes back."""
    d = LinkDelays("r", 0.0, 0.004, 0.006, DT, seed=7)
    seen = []
    for k in range(400):
        d.begin_step(k)
        seen.append(d.visible_step(BALL, "estimator", k))
    got = [s for s in seen if s is not None]
    assert got == sorted(got), "a stream stays in order"
    lags = [k - s for k, s in enumerate(seen) if s is not None]
    assert min(lags) >= 2 and max(lags) <= 2 + 3 + 3  # a late message holds back the next
    assert len(set(lags)) >= 3, "the jitter varies the delay"


def test_the_same_seed_gives_the_same_deliveries() -> None:
    def run(seed: int) -> list[int | None]:
        d = LinkDelays("r", 0.002, 0.004, 0.006, DT, seed=seed)
        out = []
        for k in range(200):
            d.begin_step(k)
            out.append(d.visible_step(BALL, "controller", k))
        return out

    assert run(3) == run(3)
    assert run(3) != run(4)


def test_the_throws_conditions_give_its_delays() -> None:
    c = ThrowConditions(distance_m=6.0, flight_time_s=0.8, arrival_y_m=0.0, arrival_z_m=1.3,
                        release_height_m=1.8, ball_radius_m=WorldConfig().ball.radius_m,
                        camera_latency_ms=6.0, link_latency_ms=2.0)
    d = LinkDelays.of_throw(c, 5, "r", DT)
    assert d.lag[(FRAME, "vision")] == 3 and d.lag[(BALL, "controller")] == 1
    assert not LinkDelays.of_throw(None, 5, "r", DT).active


def test_steps_must_be_begun_in_order() -> None:
    d = LinkDelays("r", 0.0, 0.004, 0.0, DT, seed=1)
    d.begin_step(5)
    with pytest.raises(ValueError, match="after step 5"):
        d.begin_step(5)
