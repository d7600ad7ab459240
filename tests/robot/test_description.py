"""Tests of the robot description: home pose, limits, generated URDF."""

from __future__ import annotations

import math
import xml.etree.ElementTree as ET

import numpy as np
import pytest

from services.robot.description import (
    ARM_Q_MAX_DEG,
    ARM_Q_MIN_DEG,
    DEG,
    JOINT_NAMES,
    RobotConfig,
    arm_fk,
    limits,
)
from services.robot.kinematics import RobotKinematics
from services.robot.urdf import build_urdf, matrix_from_rpy, rpy_from_matrix


def test_home_camera_pose() -> None:
    """At home the camera is at about (0.90, 0, 1.30), looking along +x, x_c = -y, y_c = -z."""
    cfg = RobotConfig()
    t = arm_fk(cfg, np.array(cfg.home_q))
    np.testing.assert_allclose(t[:3, 3], [0.90, 0.0, 1.30], atol=1e-4)
    np.testing.assert_allclose(t[:3, :3], [[0, 0, 1], [-1, 0, 0], [0, -1, 0]], atol=1e-4)


def test_home_inside_limits_with_margin_and_not_singular() -> None:
    """Home is >= 20 deg from every arm limit, mid-track, and the Jacobian is well conditioned."""
    kin = RobotKinematics()
    q = kin.home_q
    margin = np.minimum(q - kin.q_min, kin.q_max - q)
    assert np.all(margin[1:] > 20 * DEG)
    assert margin[0] >= 0.99 * RobotConfig().track_half_length
    s = np.linalg.svd(kin.camera_jacobian(q)[:, 1:], compute_uv=False)
    assert s[-1] > 0.1  # the 6 arm joints alone span every camera twist
    assert abs(q[5]) > 20 * DEG  # far from the wrist singularity J5 = 0


def test_limits_keep_the_public_numbers() -> None:
    """Joint limits are the Smart-Six's (J6 +-2700 deg kept), qdd_max = factor * qd_max."""
    cfg = RobotConfig()
    q_min, q_max, qd_max, qdd_max = limits(cfg)
    np.testing.assert_allclose(q_min[1:] / DEG, ARM_Q_MIN_DEG)
    np.testing.assert_allclose(q_max[1:] / DEG, ARM_Q_MAX_DEG)
    assert q_max[6] == pytest.approx(2700 * DEG)
    np.testing.assert_allclose(qd_max[1:] / DEG, [140, 160, 170, 450, 375, 550])
    np.testing.assert_allclose(qdd_max[1:], cfg.joint_accel_factor * qd_max[1:])
    assert (q_min[0], q_max[0], qd_max[0], qdd_max[0]) == (-1.0, 1.0, 1.0, 3.0)


def test_urdf_has_the_joints_with_limits() -> None:
    """The URDF names track, j1..j6 and finger_0..3 with the configured limits and speeds."""
    root = ET.fromstring(build_urdf())
    joints = {j.get("name"): j for j in root.iter("joint")}
    for i, name in enumerate(JOINT_NAMES):
        lim = joints[name].find("limit")
        assert lim is not None
        q_min, q_max, qd_max, _ = limits(RobotConfig())
        assert float(lim.get("lower", "nan")) == pytest.approx(q_min[i])
        assert float(lim.get("upper", "nan")) == pytest.approx(q_max[i])
        assert float(lim.get("velocity", "nan")) == pytest.approx(qd_max[i])
    assert {f"finger_{k}" for k in range(4)} <= set(joints)
    assert any(link.get("name") == "palm_camera" for link in root.iter("link"))


def test_rpy_round_trip() -> None:
    """rpy_from_matrix inverts matrix_from_rpy, including at pitch = +-90 deg."""
    rng = np.random.default_rng(0)
    cases = [*rng.uniform(-3, 3, size=(20, 3)), (0.3, math.pi / 2, 0.2), (0.0, -math.pi / 2, 1.0)]
    for rpy in cases:
        r = matrix_from_rpy(tuple(rpy))
        np.testing.assert_allclose(matrix_from_rpy(rpy_from_matrix(r)), r, atol=1e-12)
