"""Closed-loop tests of ControllerCore (fake and real kinematics, perfect joint tracking)."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from controller_service.config import ControllerConfig, best_config, paper_config
from controller_service.core import ControllerCore, ControllerInput
from controller_service.phases import Phase
from services.robot.kinematics import RobotKinematics
from services.world import WorldConfig
from tests.controller.fakes import Ball, FakeEstimate, FakeKinematics
from tests.controller.loop import Log, run_throw

FULL = [Phase.IDLE, Phase.INTERCEPT, Phase.CATCH, Phase.HOLD, Phase.RETURN, Phase.IDLE]


def _throw(arrival: tuple[float, float, float] = (1.0, 0.3, 1.1)) -> Ball:
    return Ball.aimed(np.array([7.15, -0.2, 1.8]), np.array(arrival), 0.8, 0.3)


def _palm_error(log: Log, kin: object, ball: Ball, dt: float) -> float:
    point, t_c = ball.crossing(1.0)
    v = ball.state(t_c)[1]
    target = point + 0.06 * v / np.linalg.norm(v)
    _, c = kin.camera_pose(log.q[round(t_c / dt)])  # type: ignore[attr-defined]
    return float(np.linalg.norm(c - target))


def _check_limits(log: Log, kin: object, dt: float) -> None:
    qd = np.array(log.qd)
    q = np.array(log.q)
    qdd = np.diff(np.vstack([np.zeros(7), qd]), axis=0) / dt
    assert np.all(np.abs(qd) <= kin.qd_max * (1 + 1e-9))  # type: ignore[attr-defined]
    assert np.all(np.abs(qdd) <= kin.qdd_max * (1 + 1e-6))  # type: ignore[attr-defined]
    assert np.all(q >= kin.q_min) and np.all(q <= kin.q_max)  # type: ignore[attr-defined]


@pytest.fixture(scope="module")
def real() -> RobotKinematics:
    """The project's Pinocchio model."""
    return RobotKinematics()


@pytest.mark.parametrize("cfg", [paper_config(), best_config()], ids=["paper", "best"])
def test_full_sequence_fake_robot(cfg: ControllerConfig) -> None:
    """IDLE -> INTERCEPT -> CATCH -> HOLD -> RETURN -> IDLE; the palm reaches its target."""
    kin = FakeKinematics()
    ball = _throw()
    log, _ = run_throw(cfg, kin, ball, 4.5)
    assert log.phases() == FULL
    assert log.t[log.first(Phase.INTERCEPT)] == pytest.approx(ball.t0, abs=1e-9)
    assert np.all(np.array(log.qd[: log.first(Phase.INTERCEPT)]) == 0.0)
    _check_limits(log, kin, cfg.dt)
    # paper profile: ~5.7 cm on this throw (its image term chases the ball's height)
    assert _palm_error(log, kin, ball, cfg.dt) < (0.055 if cfg.profile == "best" else 0.1)
    t_c = ball.crossing(1.0)[1]
    t_close = log.t[log.hand.index(True)]
    assert t_close == pytest.approx(t_c - cfg.hand_close_time, abs=cfg.dt + 1e-9)
    k_home = len(log.t) - 1
    np.testing.assert_allclose(log.q[k_home], kin.home_q, atol=cfg.home_tolerance)
    assert not log.hand[-1]


def test_hand_stays_closed_until_home() -> None:
    """Once closed, the hand stays closed through HOLD and RETURN and opens at home."""
    cfg = best_config()
    log, _ = run_throw(cfg, FakeKinematics(), _throw(), 4.5)
    k_close = log.hand.index(True)
    k_idle = len(log.phase) - 1 - log.phase[::-1].index(Phase.RETURN)
    assert all(log.hand[k_close : k_idle + 1])
    assert not any(log.hand[k_idle + 1 :])


@pytest.mark.parametrize(
    "arrival", [(1.0, 0.3, 1.1), (1.0, -0.4, 1.6), (1.0, 0.0, 1.3)], ids=["low", "high", "mid"]
)
def test_real_robot_best_profile_intercepts(
    arrival: tuple[float, float, float], real: RobotKinematics
) -> None:
    """With the real kinematics the best profile puts the palm within half a palm side."""
    cfg = best_config()
    ball = _throw(arrival)
    log, _ = run_throw(cfg, real, ball, 1.4)
    assert log.phases()[:4] == FULL[:4]
    _check_limits(log, real, cfg.dt)
    assert _palm_error(log, real, ball, cfg.dt) < 0.055


def test_measurement_loss_stops_within_limits() -> None:
    """No ball measurement for measurement_timeout in INTERCEPT: a defined stop, then home."""
    cfg = best_config()
    kin = FakeKinematics()
    ball = _throw()
    log, _ = run_throw(cfg, kin, ball, 3.5, est_after=10.0, drop_camera_after=0.45)
    assert log.phases()[:3] == [Phase.IDLE, Phase.INTERCEPT, Phase.STOPPED]
    k = log.first(Phase.STOPPED)
    assert log.t[k] <= 0.45 + 1 / 112 + 0.008 + cfg.measurement_timeout + 2 * cfg.dt
    qd = np.array(log.qd)
    assert np.any(qd[k - 1] != 0.0)
    _check_limits(log, kin, cfg.dt)
    stop = np.nonzero(np.all(qd[k:] == 0.0, axis=1))[0][0]
    assert stop * cfg.dt <= np.max(np.abs(qd[k - 1]) / kin.qdd_max) + 2 * cfg.dt
    assert Phase.RETURN in log.phases()


def test_joint_state_loss_stops_and_holds() -> None:
    """Joint state goes stale in CATCH: STOPPED, decelerating within limits, and it stays."""
    cfg = best_config()
    kin = FakeKinematics()
    log, _ = run_throw(cfg, kin, _throw(), 1.6, drop_joints_after=0.95)
    assert log.phases() == [Phase.IDLE, Phase.INTERCEPT, Phase.CATCH, Phase.STOPPED]
    _check_limits(log, kin, cfg.dt)
    assert np.all(log.qd[-1] == 0.0)


def test_no_joint_state_yet_gives_invalid_output() -> None:
    """Before the first joint state the output is flagged invalid (nothing to send)."""
    core = ControllerCore(ControllerConfig(), FakeKinematics(), WorldConfig())
    out = core.step(ControllerInput(t=0.0))
    assert not out.valid and out.phase is Phase.IDLE
    out = core.step(ControllerInput(t=0.002, q=np.zeros(7), qd=np.zeros(7), joint_stamp=0.002))
    assert out.valid and out.phase is Phase.IDLE


def test_start_away_from_home_returns_first() -> None:
    """Starting away from home, the core goes home smoothly before waiting for a throw."""
    kin = FakeKinematics()
    core = ControllerCore(best_config(), kin, WorldConfig())
    q = np.array([0.2, 0.1, -0.1, 0.1, 0.3, 0.0, 0.0])
    qd = np.zeros(7)
    phases = []
    for k in range(1500):
        out = core.step(
            ControllerInput(t=k * 0.002, q=q, qd=qd, joint_stamp=k * 0.002, pitcher_thrown=False)
        )
        q, qd = out.q_ref, out.qd_ref
        phases.append(out.phase)
    assert phases[0] is Phase.RETURN and phases[-1] is Phase.IDLE
    np.testing.assert_allclose(q, kin.home_q, atol=1e-9)


def _at_home_for_five_steps() -> tuple[ControllerCore, np.ndarray, float]:
    """A core fed fresh joint states at home for five periods: (core, home, next time)."""
    cfg = best_config()
    kin = FakeKinematics()
    core = ControllerCore(cfg, kin, WorldConfig())
    q0 = np.array(kin.home_q, dtype=float)
    t = 0.0
    for _ in range(5):
        core.step(ControllerInput(t=t, q=q0, qd=np.zeros(7), joint_stamp=t))
        t += cfg.dt
    return core, q0, t


def test_after_stale_joints_the_return_starts_from_the_measured_pose() -> None:
    """After stale joint states the return is planned from the measured pose.

    Joint states stop (STOPPED), then come back from a robot moved meanwhile (a C4G that
    re-entered open mode after a jog): the first command is where the robot stands (the
    bridge would refuse a jump back to the old one).
    """
    core, q0, t = _at_home_for_five_steps()
    cfg = core.cfg
    for _ in range(int(2 * cfg.joint_state_timeout / cfg.dt) + 5):  # no fresh joint state
        core.step(ControllerInput(t=t, q=q0, qd=np.zeros(7), joint_stamp=0.0))
        t += cfg.dt
    assert core.phase is Phase.STOPPED
    moved = q0.copy()
    moved[3] -= 0.35
    out = core.step(ControllerInput(t=t, q=moved, qd=np.zeros(7), joint_stamp=t))
    assert core.phase is Phase.RETURN
    assert float(np.max(np.abs(out.q_ref - moved))) < 1e-3


def test_a_held_robot_stops_the_controller_and_it_re_plans_from_the_pose() -> None:
    """Joint states marked held (a C4G in standby, its drives off): STOPPED, then RETURN.

    STOPPED at once, as for stale ones, however fresh they are; following again: the
    return is planned from the measured pose (moved meanwhile).
    """
    core, q0, t = _at_home_for_five_steps()
    cfg = core.cfg
    core.step(ControllerInput(t=t, q=q0, qd=np.zeros(7), joint_stamp=t, robot_held=True))
    t += cfg.dt
    assert core.phase is Phase.STOPPED
    moved = q0.copy()
    moved[2] += 0.2  # moved by hand while the drives were off
    for _ in range(50):
        core.step(ControllerInput(t=t, q=moved, qd=np.zeros(7), joint_stamp=t,
                                  robot_held=True))
        t += cfg.dt
    assert core.phase is Phase.STOPPED
    out = core.step(ControllerInput(t=t, q=moved, qd=np.zeros(7), joint_stamp=t))
    assert core.phase is Phase.RETURN
    assert float(np.max(np.abs(out.q_ref - moved))) < 1e-3


def test_a_later_catch_time_postpones_the_closing_until_it_is_stable() -> None:
    """A plan made on a fit 0.25 s early: the hand waits while the new flight is unstable.

    Light campaign seeds 2011 and 2195: the release was declared mid-wind-up, CATCH was
    planned on that fit, and the next estimates (valid, free flight, the true catch time)
    failed the stability test while the fit moved: the plan's catch time came, the hand
    closed and HOLD began 0.25 s before the ball. Now the newest valid estimate's later
    catch time is the one in effect; without it (catch_slip_s = 0) the early close comes back.
    """
    ball = _throw()
    t0 = ball.t0
    t_true = ball.crossing(1.0)[1]
    early = Ball(p0=ball.p0, v0=ball.v0, t0=t0 - 0.25)

    def estimates(t: float, est: FakeEstimate) -> FakeEstimate:
        if t - t0 < 0.42:  # the fit of a release declared early: stable, 0.25 s early
            return FakeEstimate.of(early, 1.0, True)
        return replace(est, stable_paper=t > t_true - 0.06, stable_cov=t > t_true - 0.06)

    closes = {}
    for slip in (0.03, 0.0):
        cfg = best_config().model_copy(update={"hand_close_time": 0.1, "catch_slip_s": slip})
        log, _ = run_throw(cfg, FakeKinematics(), ball, 3.0, stable_after=0.3,
                           estimate=estimates)
        closes[slip] = log.t[log.hand.index(True)]
        if slip > 0.0:
            assert log.t[log.first(Phase.HOLD)] >= t_true
    assert closes[0.03] == pytest.approx(t_true - 0.1, abs=0.02)
    assert closes[0.0] < t_true - 0.3  # the plan's early time
