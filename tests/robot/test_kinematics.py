"""Pinocchio kinematics against MuJoCo (same description, two generators) and against DH."""

from __future__ import annotations

import mujoco
import numpy as np
import pytest

from services.robot.description import JOINT_NAMES, RobotConfig, arm_fk
from services.robot.kinematics import RobotKinematics
from services.robot.mjcf import CV_TO_MJ_CAMERA, robot_mjcf_body


@pytest.fixture(scope="module")
def mj() -> tuple[mujoco.MjModel, mujoco.MjData]:
    """The robot alone as a MuJoCo model."""
    xml = ('<mujoco><compiler angle="radian"/><worldbody>' + robot_mjcf_body()
           + "</worldbody></mujoco>")
    m = mujoco.MjModel.from_xml_string(xml)
    return m, mujoco.MjData(m)


def _random_q(kin: RobotKinematics, rng: np.random.Generator) -> np.ndarray:
    q = rng.uniform(kin.q_min, kin.q_max)
    q[6] = rng.uniform(-np.pi, np.pi)
    return q


def test_pinocchio_matches_mujoco_pose_and_jacobian(
    mj: tuple[mujoco.MjModel, mujoco.MjData],
) -> None:
    """On 100 random configurations, camera pose and (6, 7) Jacobian agree within 1e-6."""
    m, d = mj
    kin = RobotKinematics()
    qadr = [m.jnt_qposadr[m.joint(n).id] for n in JOINT_NAMES]
    vadr = [m.jnt_dofadr[m.joint(n).id] for n in JOINT_NAMES]
    cam = m.camera("palm_camera").id
    body = m.cam_bodyid[cam]
    rng = np.random.default_rng(42)
    jacp, jacr = np.zeros((3, m.nv)), np.zeros((3, m.nv))
    for _ in range(100):
        q = _random_q(kin, rng)
        d.qpos[qadr] = q
        mujoco.mj_kinematics(m, d)
        mujoco.mj_comPos(m, d)
        mujoco.mj_camlight(m, d)
        r, c = kin.camera_pose(q)
        np.testing.assert_allclose(d.cam_xpos[cam], c, atol=1e-6)
        np.testing.assert_allclose(d.cam_xmat[cam].reshape(3, 3) @ CV_TO_MJ_CAMERA, r, atol=1e-6)
        mujoco.mj_jac(m, d, jacp, jacr, d.cam_xpos[cam], body)
        j_mj = np.vstack([jacp[:, vadr], jacr[:, vadr]])
        np.testing.assert_allclose(kin.camera_jacobian(q), j_mj, atol=1e-6)


def test_pinocchio_matches_plain_dh() -> None:
    """The URDF chain reproduces the DH product of docs/design.md section 4."""
    kin = RobotKinematics()
    rng = np.random.default_rng(1)
    for _ in range(20):
        q = _random_q(kin, rng)
        t = arm_fk(RobotConfig(), q)
        r, c = kin.camera_pose(q)
        np.testing.assert_allclose(r, t[:3, :3], atol=1e-12)
        np.testing.assert_allclose(c, t[:3, 3], atol=1e-12)


def test_jacobian_matches_finite_differences() -> None:
    """Columns [v; w] equal the numerical derivative of the camera pose (world axes)."""
    kin = RobotKinematics()
    q = kin.home_q + 0.1
    j = kin.camera_jacobian(q)
    r0, c0 = kin.camera_pose(q)
    h = 1e-7
    for i in range(7):
        dq = np.zeros(7)
        dq[i] = h
        r1, c1 = kin.camera_pose(q + dq)
        np.testing.assert_allclose((c1 - c0) / h, j[:3, i], atol=1e-5)
        w = (r1 @ r0.T - np.eye(3)) / h
        np.testing.assert_allclose([w[2, 1], w[0, 2], w[1, 0]], j[3:, i], atol=1e-5)


def test_cache_and_frames_are_consistent() -> None:
    """Repeated and interleaved calls return the same values; fk_frames ends at the camera."""
    kin = RobotKinematics()
    q = kin.home_q
    j1 = kin.camera_jacobian(q)
    r, c = kin.camera_pose(q)
    kin.camera_pose(q + 0.2)
    np.testing.assert_array_equal(kin.camera_jacobian(q), j1)
    frames = kin.fk_frames(q)
    assert frames[-1][0] == "palm_camera"
    np.testing.assert_allclose(frames[-1][2], c)
    np.testing.assert_allclose(frames[-1][1], r)
    assert kin.nq == 7
