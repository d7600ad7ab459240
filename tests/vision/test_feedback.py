"""The trajectory estimate projected into the next frame (the ROI's external prediction)."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from schemas.estimate import TrajectoryEstimate
from schemas.robot import JointState
from services.ballistics import drag_state_at
from services.robot.kinematics import RobotKinematics
from services.world import WorldConfig
from vision_service.config import CameraIntrinsics, VisionConfig
from vision_service.feedback import EstimateProjector

KIN = RobotKinematics()
G = np.array([0.0, 0.0, -9.81])
DISTORTED = CameraIntrinsics(fx=510.0, fy=495.0, cx=247.0, cy=190.0, k1=-0.12, k2=0.03,
                             p1=0.001, p2=-0.0015, k3=0.002)


def estimate(t_ref: float, p0, v0, drag_k: float = 0.0, valid: bool = True,
             method: str = "best", stamp: float | None = None) -> TrajectoryEstimate:
    return TrajectoryEstimate(stamp=t_ref if stamp is None else stamp, seq=0, source="estimator",
                              valid=valid, method=method, n_samples=20, t_ref=t_ref,
                              p0=tuple(p0), v0=tuple(v0), drag_k=drag_k, gravity=(0.0, 0.0, -9.81))


def joints(t: float, q, qd) -> JointState:
    return JointState(stamp=t, seq=0, source="bridge", step=0, q=tuple(q), qd=tuple(qd))


QD = np.array([0.4, 0.3, -0.2, 0.25, 0.1, -0.3, 0.2])  # [m/s, rad/s] the robot is moving


def test_projection_matches_opencv_project_points() -> None:
    """A known ball point and camera pose give cv2.projectPoints' pixel, distortion included.

    The ball is on a drag-free parabola; the camera pose is the forward kinematics of the joint
    state extrapolated with its measured velocities to the exposure time.
    """
    t_q, t = 1.000, 1.006
    q = KIN.home_q + np.array([0.1, 0.05, -0.04, 0.03, 0.02, 0.05, -0.1])
    r_wc, c_w = KIN.camera_pose(q + QD * (t - t_q))
    p_t = c_w + r_wc @ np.array([0.9, -0.5, 3.0])  # [m] where the ball is at t
    v0 = np.array([-8.0, 0.3, 2.0])
    t_ref = 0.95
    tau = t - t_ref
    p0 = p_t - v0 * tau - 0.5 * G * tau * tau
    proj = EstimateProjector(VisionConfig(intrinsics=DISTORTED), KIN, WorldConfig())
    proj.set_estimate(estimate(t_ref, p0, v0))
    proj.set_joint_state(joints(t_q, q, QD))
    pred = proj.predict(t)
    assert pred is not None
    rot = r_wc.T
    rvec, _ = cv2.Rodrigues(rot)
    k = np.array([[DISTORTED.fx, 0, DISTORTED.cx], [0, DISTORTED.fy, DISTORTED.cy], [0, 0, 1]])
    dist = np.array([DISTORTED.k1, DISTORTED.k2, DISTORTED.p1, DISTORTED.p2, DISTORTED.k3])
    uv, _ = cv2.projectPoints(p_t.reshape(1, 1, 3), rvec, -rot @ c_w, k, dist)
    assert pred[0] == pytest.approx(float(uv[0, 0, 0]), abs=1e-6)
    assert pred[1] == pytest.approx(float(uv[0, 0, 1]), abs=1e-6)
    assert abs(pred[0] - (DISTORTED.cx + DISTORTED.fx * 0.3)) > 1.0  # distortion matters here
    assert pred[2] == pytest.approx(0.5 * (510.0 + 495.0) * 0.06 / 3.0, rel=1e-9)


def test_drag_estimate_is_predicted_with_its_drag() -> None:
    """With drag_k > 0 the ball follows a = g - k |v| v (a fine RK4 agrees to a micrometre)."""
    proj = EstimateProjector(VisionConfig(), KIN, WorldConfig())
    p0, v0, k = np.array([6.5, 0.1, 1.8]), np.array([-8.5, -0.1, 3.0]), 0.0213
    proj.set_estimate(estimate(0.3, p0, v0, drag_k=k))
    p = proj.ball_world(0.4)
    fine = drag_state_at(np.concatenate((p0, v0)), k, G, 0.1, 1e-4)[:3]
    assert p is not None and np.allclose(p, fine, atol=1e-6)
    vacuum = p0 + v0 * 0.1 + 0.5 * G * 0.01
    assert np.linalg.norm(p - vacuum) > 1e-3  # the drag is there


def _ready(**cfg: float) -> EstimateProjector:
    proj = EstimateProjector(VisionConfig(**cfg), KIN, WorldConfig())  # type: ignore[arg-type]
    r_wc, c_w = KIN.camera_pose(KIN.home_q)
    proj.set_estimate(estimate(1.0, c_w + r_wc @ np.array([0.0, 0.0, 3.0]), (-8.0, 0.0, 3.0)))
    proj.set_joint_state(joints(1.0, KIN.home_q, np.zeros(7)))
    return proj


def test_no_prediction_without_fresh_inputs() -> None:
    """Old estimates or joint states, invalid fits and the prior give no prediction."""
    proj = _ready(estimate_max_age_s=0.1, joint_state_max_age_s=1.0)
    assert proj.predict(1.009) is not None
    assert proj.predict(1.15) is None  # the estimate's newest sample is 0.15 s old
    proj = _ready(joint_state_max_age_s=0.02)
    assert proj.predict(1.009) is not None
    proj.set_joint_state(joints(0.95, KIN.home_q, np.zeros(7)))
    assert proj.predict(1.009) is None  # joint state 59 ms before the exposure
    proj = _ready()
    before = proj.predict(1.009)
    proj.set_estimate(estimate(1.005, (9.0, 9.0, 9.0), (0.0, 0.0, 0.0), valid=False))
    proj.set_estimate(estimate(1.005, (9.0, 9.0, 9.0), (0.0, 0.0, 0.0), valid=False,
                               method="prior"))
    assert proj.predict(1.009) == before  # the last valid fit is kept
    proj.reset()
    assert proj.predict(1.009) is None and not proj.has_estimate


def test_ball_behind_the_camera_gives_no_prediction() -> None:
    """A ball that has passed the camera cannot be projected."""
    proj = EstimateProjector(VisionConfig(), KIN, WorldConfig())
    r_wc, c_w = KIN.camera_pose(KIN.home_q)
    proj.set_estimate(estimate(1.0, c_w - r_wc @ np.array([0.0, 0.0, 0.5]), (0.0, 0.0, 0.0)))
    proj.set_joint_state(joints(1.0, KIN.home_q, np.zeros(7)))
    assert proj.predict(1.001) is None
