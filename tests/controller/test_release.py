"""The controller and a release that can be wrong: withdrawn, or not yet free flight."""

from __future__ import annotations

import numpy as np

from controller_service.config import best_config
from controller_service.phases import Phase
from services.world import WorldConfig
from tests.controller.fakes import Ball, FakeEstimate, FakeKinematics
from tests.controller.loop import run_throw

T0 = 0.5  # [s] the real release


def _throw() -> Ball:
    return Ball.aimed(np.array([7.15, -0.2, 1.8]), np.array([1.0, 0.3, 1.1]), 0.8, T0)


def test_no_catch_on_an_estimate_not_on_free_flight() -> None:
    """Stable but not free-flight estimates (the ball still in the glove): no CATCH, no close."""
    log, _ = run_throw(best_config(), FakeKinematics(), _throw(), 2.5, free_flight=False)
    assert Phase.CATCH not in log.phases()
    assert not any(log.hand)


def test_a_withdrawn_release_returns_to_waiting_then_catches_the_real_one() -> None:
    """Thrown at 0.10 s (early), withdrawn at 0.18 s: IDLE again, then the real throw."""

    def pitcher(t: float) -> bool:
        return 0.10 <= t < 0.18 or t >= T0

    ball = _throw()
    log, _ = run_throw(best_config(), FakeKinematics(), ball, 4.5, pitcher=pitcher)
    assert log.phases()[:5] == [Phase.IDLE, Phase.INTERCEPT, Phase.IDLE, Phase.INTERCEPT,
                                Phase.CATCH]
    k_idle = log.phase.index(Phase.IDLE, log.first(Phase.INTERCEPT))
    assert abs(log.t[k_idle] - 0.18) < 0.003
    k_again = log.phase.index(Phase.INTERCEPT, k_idle)
    assert abs(log.t[k_again] - T0) < 0.003
    t_close = log.t[log.hand.index(True)]
    t_c = ball.crossing(1.0)[1]
    assert abs(t_close - (t_c - best_config().hand_close_time)) < 0.003


def test_a_withdrawal_after_the_hand_closed_is_ignored() -> None:
    """Once the hand closes the ball is arriving: a late "held" does not open it."""
    ball = _throw()
    t_c = float(ball.crossing(1.0)[1])
    t_late = t_c - 0.02  # after the close command (0.05 s before the catch time)

    def pitcher(t: float) -> bool:
        return bool(T0 <= t < t_late)

    log, _ = run_throw(best_config(), FakeKinematics(), ball, 4.5, pitcher=pitcher)
    k = log.hand.index(True)
    assert log.phases()[:4] == [Phase.IDLE, Phase.INTERCEPT, Phase.CATCH, Phase.HOLD]
    k_idle = log.phase.index(Phase.IDLE, k)
    assert all(log.hand[k:k_idle])


def test_a_retracted_free_flight_returns_to_intercept_and_never_closes() -> None:
    """One free-flight estimate, then fits that are not: CATCH, back to INTERCEPT, no close.

    (Stress conditions, before the pitcher's held-gap fix: "thrown" 0.4 s early, one fit of
    the ball in the lunging glove passed as free flight, the hand closed at its catch time.)
    """
    t_on = T0 + 0.4
    t_off = t_on + 0.5 * best_config().dt  # the fake's estimates: one a control step

    log, _ = run_throw(best_config(), FakeKinematics(), _throw(), 2.5,
                       free_flight=lambda t: t_on <= t < t_off)
    assert log.phases()[:4] == [Phase.IDLE, Phase.INTERCEPT, Phase.CATCH, Phase.INTERCEPT]
    k_back = log.phase.index(Phase.INTERCEPT, log.first(Phase.CATCH))
    assert abs(log.t[k_back] - t_off) < 0.003
    assert not any(log.hand)


def test_a_retraction_then_free_flight_again_catches() -> None:
    """Non-free-flight fits just after CATCH: INTERCEPT, then CATCH again and the close."""
    ball = _throw()
    t_c = float(ball.crossing(1.0)[1])

    def free(t: float) -> bool:
        return not T0 + 0.402 <= t < T0 + 0.41

    log, _ = run_throw(best_config(), FakeKinematics(), ball, 2.5, free_flight=free)
    assert log.phases()[:5] == [Phase.IDLE, Phase.INTERCEPT, Phase.CATCH, Phase.INTERCEPT,
                                Phase.CATCH]
    t_close = log.t[log.hand.index(True)]
    assert abs(t_close - (t_c - best_config().hand_close_time)) < 0.003


def test_late_non_free_flight_fits_do_not_cancel_a_confirmed_catch() -> None:
    """After CATCH's next estimates, a late inconsistent fit is no retraction: the close.

    (Near the arrival a true flight's long fit can fail the consistency test.)
    """
    ball = _throw()
    t_c = float(ball.crossing(1.0)[1])
    log, _ = run_throw(best_config(), FakeKinematics(), ball, 2.5,
                       free_flight=lambda t: t < t_c - 0.15)
    assert log.phases()[:4] == [Phase.IDLE, Phase.INTERCEPT, Phase.CATCH, Phase.HOLD]
    t_close = log.t[log.hand.index(True)]
    assert abs(t_close - (t_c - best_config().hand_close_time)) < 0.003


def test_a_late_catch_closes_only_after_its_free_flight_is_confirmed() -> None:
    """A first free-flight estimate inside the closing time, the next not: the hand stays open.

    (A fit of the ball in the lunging glove, catch time 30 ms ahead, had closed the hand at
    once on entering CATCH.)
    """
    ball = _throw()
    t_c = float(ball.crossing(1.0)[1])
    cfg = best_config().model_copy(update={"intercept_timeout": 5.0})  # a late estimate
    t_on = t_c - 0.5 * cfg.hand_close_time
    log, _ = run_throw(cfg, FakeKinematics(), ball, 2.5,
                       free_flight=lambda t: t_on <= t < t_on + cfg.dt)  # one step
    assert Phase.CATCH in log.phases()
    assert not any(log.hand)


def _intercept_targets(fits: list[tuple[float, object]], t_end: float) -> list[np.ndarray]:
    """The INTERCEPT camera target at each step, the core fed ``fits`` (from time t on)."""
    from dataclasses import replace

    from controller_service.core import ControllerCore, ControllerInput, MeasuredPoint

    kin = FakeKinematics()
    core = ControllerCore(best_config(), kin, WorldConfig())
    prior = replace(FakeEstimate.of(_throw(), 1.0, stable=False), valid=False)
    dt, targets = best_config().dt, []
    for k in range(round(t_end / dt)):
        t = k * dt
        fit = next((f for t_f, f in reversed(fits) if t >= t_f), None)
        out = core.step(ControllerInput(
            t=t, q=np.asarray(kin.home_q, dtype=float), qd=np.zeros(7), joint_stamp=t,
            ball=MeasuredPoint(True, 0.0, 0.0, t), pitcher_thrown=True,
            estimate=fit, prior=prior))  # type: ignore[arg-type]
        assert out.phase is Phase.INTERCEPT or k == 0
        targets.append(out.diag.camera_target)
    return targets


def test_a_glove_fit_the_estimator_drops_is_not_followed() -> None:
    """In INTERCEPT a valid fit not on free flight, then an invalid one: back to the prior.

    (Seed 5200 with the early-firing vision: two such fits of the ball in the glove pulled
    the hand 30 cm low before the real release; the throw was missed by 14 cm.)
    """
    from dataclasses import replace

    ball = _throw()
    glove = replace(FakeEstimate.of(ball, 1.0, stable=False, offset=np.array([0, 0, -0.6])),
                    free_flight=False)
    failed = replace(glove, valid=False)
    t = _intercept_targets([(0.0, None), (0.02, glove), (0.04, failed)], 0.06)
    prior_target, glove_target = t[5], t[15]
    assert glove_target[2] < prior_target[2] - 0.4  # the glove fit is followed while valid
    assert np.array_equal(t[-1], prior_target)  # dropped with the next, invalid, fit


def test_a_free_flight_fit_is_kept_through_an_invalid_one() -> None:
    """The same with a free-flight fit: one invalid fit after it changes nothing."""
    from dataclasses import replace

    ball = _throw()
    flight = FakeEstimate.of(ball, 1.0, stable=False, offset=np.array([0, 0, -0.6]))
    failed = replace(flight, valid=False)
    t = _intercept_targets([(0.0, None), (0.02, flight), (0.04, failed)], 0.06)
    assert np.array_equal(t[-1], t[15])
