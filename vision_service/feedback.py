"""The trajectory estimate projected into the next frame: the ROI tracker's external prediction.

`EstimateProjector` keeps the newest valid :class:`~schemas.estimate.TrajectoryEstimate` and
the newest measured :class:`~schemas.robot.JointState` (encoder positions and velocities: what
a real robot gives, no simulator truth). For an exposure time t it predicts

- the ball's world position from the estimate's model (``p0``, ``v0`` at ``t_ref``, with its
  ``drag_k`` and ``spin``): :func:`services.ballistics.estimate_state`, the controller's model;
- the camera pose from the joint state extrapolated with its measured velocities,
  q(t) = q + qd (t - t_q), through the robot's direct kinematics (``camera_pose``, the pose
  the estimator's rays use);
- the pixel through the intrinsics and distortion
  (:func:`vision_service.intrinsics.project_point_camera`), and the apparent radius
  f R / z_c.

No prediction (None) without a valid estimate whose newest sample is within
``estimate_max_age_s`` of t, without a joint state within ``joint_state_max_age_s`` of t,
or for a ball not in front of the camera. Whether the pixel is in the image is the
tracker's decision (:class:`vision_service.roi.RoiTracker`).
"""

from __future__ import annotations

import numpy as np
import numpy.typing as npt

from schemas.estimate import TrajectoryEstimate
from schemas.robot import JointState
from services.ballistics import estimate_state
from services.robot.kinematics import CameraPoseModel
from services.world import WorldConfig
from vision_service.config import VisionConfig
from vision_service.intrinsics import ProjectionError, project_point_camera

FloatArray = npt.NDArray[np.float64]


class EstimateProjector:
    """Pixel (u, v) and radius of the ball at an exposure time, from estimate and joints (pure)."""

    def __init__(self, cfg: VisionConfig, kin: CameraPoseModel, world: WorldConfig) -> None:
        """Use ``kin`` for the camera pose (the estimator's kinematics), ``world``'s ball."""
        self.cfg = cfg
        self.kin = kin
        self.ball_radius_m = world.ball.radius_m
        self.reset()

    def reset(self) -> None:
        """A new throw: forget the estimate and the joint state."""
        self._est: TrajectoryEstimate | None = None
        self._joint: JointState | None = None

    def set_estimate(self, msg: TrajectoryEstimate) -> None:
        """Keep ``msg`` if it is a valid fit (the prior and invalid fits are ignored)."""
        if msg.valid and msg.method != "prior":
            self._est = msg

    def set_joint_state(self, msg: JointState) -> None:
        """Keep the newest measured joint state."""
        self._joint = msg

    @property
    def has_estimate(self) -> bool:
        """True once a valid estimate was received in this throw."""
        return self._est is not None

    def ball_world(self, t: float) -> FloatArray | None:
        """Ball position [m] at t from the estimate, or None (none, or too old)."""
        e = self._est
        if e is None or abs(t - e.stamp) > self.cfg.estimate_max_age_s:
            return None
        p, _ = estimate_state(e, t)  # the estimate's own model: gravity, drag, spin
        return np.asarray(p, np.float64)

    def camera_pose(self, t: float) -> tuple[FloatArray, FloatArray] | None:
        """(R_wc, c_w) at t from the joint state extrapolated to t, or None (none, too old)."""
        j = self._joint
        if j is None or abs(t - j.stamp) > self.cfg.joint_state_max_age_s:
            return None
        q = np.asarray(j.q, np.float64) + np.asarray(j.qd, np.float64) * (t - j.stamp)
        return self.kin.camera_pose(q)

    def predict(self, t: float) -> tuple[float, float, float] | None:
        """(u, v, r) [px] of the ball at exposure time t, or None (see the module docstring)."""
        p = self.ball_world(t)
        pose = self.camera_pose(t) if p is not None else None
        if p is None or pose is None:
            return None
        r_wc, c_w = pose
        p_c = r_wc.T @ (p - c_w)
        intr = self.cfg.intrinsics
        try:
            u, v = project_point_camera(p_c, intr)
        except ProjectionError:
            return None
        r = 0.5 * (intr.fx + intr.fy) * self.ball_radius_m / float(p_c[2])
        return u, v, r
