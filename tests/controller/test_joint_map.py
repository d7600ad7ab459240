"""Tests of Eq. (7): the joint mapping, redundancy and the limit scaling."""

from __future__ import annotations

import numpy as np
import pytest

from controller_service.config import ControllerConfig
from controller_service.joint_map import (
    JointLimits,
    decelerate,
    limit_command,
    map_twist,
    twist_to_world,
)
from services.robot.kinematics import RobotKinematics
from tests.controller.fakes import FakeKinematics

RNG = np.random.default_rng(7)
CFG = ControllerConfig()


def _limits(kin: FakeKinematics | RobotKinematics) -> JointLimits:
    return JointLimits.of(kin)


@pytest.fixture(scope="module")
def real() -> RobotKinematics:
    """The project's Pinocchio model."""
    return RobotKinematics()


@pytest.mark.parametrize("which", ["fake", "real"])
def test_mapping_reproduces_the_twist(which: str, real: RobotKinematics) -> None:
    """Away from singularities and limits, J q_dot == T_c v_c (secondary task included)."""
    kin = FakeKinematics() if which == "fake" else real
    q = kin.home_q + np.array([0.1, 0.1, -0.1, 0.2, 0.1, -0.1, 0.1])
    r, _ = kin.camera_pose(q)
    cfg = ControllerConfig(dls_epsilon=1e-6, joint_limit_gain=5.0, manipulability_gain=0.5)
    for _ in range(5):
        v_c = RNG.normal(size=6)
        cmd = map_twist(
            v_c, r, kin.camera_jacobian, q, q, np.zeros(7), _limits(kin), cfg, limits=False
        )
        assert cmd.damping == 0.0
        np.testing.assert_allclose(
            kin.camera_jacobian(q) @ cmd.qd, twist_to_world(v_c, r), atol=1e-9
        )
        np.testing.assert_allclose(cmd.q, q + cmd.qd * cfg.dt)


def test_track_is_the_last_resort() -> None:
    """The weighted inverse moves the y slide, not the (redundant) track, for a y motion."""
    kin = FakeKinematics()
    q = kin.home_q.copy()
    r, _ = kin.camera_pose(q)
    v_c = np.concatenate([r.T @ np.array([0.0, 1.0, 0.0]), np.zeros(3)])
    cmd = map_twist(
        v_c,
        r,
        kin.camera_jacobian,
        q,
        q,
        np.zeros(7),
        _limits(kin),
        CFG,
        limits=False,
        secondary=False,
    )
    assert abs(cmd.qd[0]) < 0.05 * abs(cmd.qd[2])
    assert cmd.qd[0] + cmd.qd[2] == pytest.approx(1.0)


def test_damping_near_singularity() -> None:
    """At the wrist singularity the DLS inverse damps and stays bounded."""
    kin = FakeKinematics()
    q = np.array([0, 0, 0, 0, 0.3, np.pi / 2 - 1e-4, 0.2])
    r, _ = kin.camera_pose(q)
    v_c = np.array([0, 0, 0, 0.3, 0.2, 0.1])
    cmd = map_twist(
        v_c,
        r,
        kin.camera_jacobian,
        q,
        q,
        np.zeros(7),
        _limits(kin),
        CFG,
        limits=False,
        secondary=False,
    )
    assert cmd.damping > 0.0
    assert np.all(np.isfinite(cmd.qd)) and np.linalg.norm(cmd.qd) < 50.0


@pytest.mark.parametrize("trial", range(20))
def test_scaling_keeps_direction_and_limits(trial: int, real: RobotKinematics) -> None:
    """Velocity and acceleration limits hold; when feasible the direction is kept exactly."""
    lim = _limits(real)
    qd_cmd = RNG.normal(size=7) * real.qd_max * RNG.uniform(0.1, 5.0)
    qd_prev = (
        qd_cmd / np.linalg.norm(qd_cmd) * RNG.uniform(0, 2)
        if trial % 2
        else (RNG.uniform(-0.9, 0.9, size=7) * real.qd_max)
    )  # a previous command is within limits
    q = real.home_q.copy()
    qd, k = limit_command(qd_cmd, qd_prev, q, lim, CFG)
    assert np.all(np.abs(qd) <= real.qd_max * (1 + 1e-12))
    assert np.all(np.abs(qd - qd_prev) <= real.qdd_max * CFG.dt * (1 + 1e-9))
    cos = qd @ qd_cmd / (np.linalg.norm(qd) * np.linalg.norm(qd_cmd) + 1e-300)
    if trial % 2 and np.linalg.norm(qd) > 0:
        assert cos == pytest.approx(1.0, abs=1e-12)
        np.testing.assert_allclose(qd, k * qd_cmd)


def test_ramp_up_keeps_direction() -> None:
    """From rest a large command ramps up along its own direction, within the limits."""
    kin = FakeKinematics()
    lim = _limits(kin)
    qd_cmd = np.array([0.5, 10, -3, 2, 20, -1, 3.0])
    qd, q = np.zeros(7), kin.home_q.copy()
    for _ in range(500):
        new, _ = limit_command(qd_cmd, qd, q, lim, CFG)
        assert np.all(np.abs(new - qd) <= lim.qdd_max * CFG.dt * (1 + 1e-9))
        assert np.all(np.abs(new) <= lim.qd_max * (1 + 1e-12))
        np.testing.assert_allclose(np.cross(new[:3], qd_cmd[:3]), 0.0, atol=1e-9)
        qd = new
        q = q + qd * CFG.dt * 0  # stay away from position limits here
    assert np.max(np.abs(qd) / lim.qd_max) == pytest.approx(1.0)


def test_position_limits_are_never_crossed() -> None:
    """Driving a joint into its limit slows it down in time: q_ref stays inside."""
    kin = FakeKinematics()
    lim = _limits(kin)
    q = kin.home_q.copy()
    qd = np.zeros(7)
    r, _ = kin.camera_pose(q)
    for _ in range(1500):
        r, _ = kin.camera_pose(q)
        v_c = np.concatenate([r.T @ np.array([3.0, 0.0, 0.0]), np.zeros(3)])
        cmd = map_twist(v_c, r, kin.camera_jacobian, q, q, qd, lim, CFG, secondary=False)
        assert np.all(np.abs(cmd.qd - qd) <= lim.qdd_max * CFG.dt * (1 + 1e-9))
        q, qd = cmd.q, cmd.qd
        assert np.all(q <= lim.q_max - CFG.limit_margin + 1e-9)
    assert q[1] == pytest.approx(lim.q_max[1] - CFG.limit_margin, abs=2e-3)
    assert abs(qd[1]) < 0.05


def test_decelerate_stops_all_joints_together_within_limits() -> None:
    """The defined stop ramps every joint to zero at the same step, within qdd_max."""
    kin = FakeKinematics()
    lim = _limits(kin)
    qd = np.array([0.8, -2.0, 1.0, 0.5, 5.0, -3.0, 0.0])
    n = 0
    while np.any(qd != 0.0):
        new = decelerate(qd, lim, CFG.dt)
        assert np.all(np.abs(new - qd) <= lim.qdd_max * CFG.dt * (1 + 1e-9))
        assert np.all(np.sign(new) * np.sign(qd) >= 0)
        nz = new != 0.0
        assert np.all(nz == (qd != 0.0)) or not np.any(nz)
        qd, n = new, n + 1
        assert n < 1000
    assert n == pytest.approx(0.8 / 3.0 / CFG.dt, abs=1.5)
