"""Direct kinematics and Jacobian of the palm camera (Pinocchio, built from the URDF)."""

from __future__ import annotations

from typing import Protocol

import numpy as np
import numpy.typing as npt
import pinocchio as pin

from schemas.errors import KinematicsError
from services.robot.description import CAMERA_FRAME, JOINT_NAMES, RobotConfig, limits
from services.robot.urdf import build_urdf

NDArrayF = npt.NDArray[np.float64]

DASHBOARD_LINKS: tuple[str, ...] = (
    "carriage",
    "link_1",
    "link_2",
    "link_3",
    "link_4",
    "link_5",
    "link_6",
    "flange",
    "palm",
    CAMERA_FRAME,
)
"""Frames returned by :meth:`RobotKinematics.fk_frames`, base to tip."""


class CameraPoseModel(Protocol):
    """Anything with the ``camera_pose`` method of :class:`RobotKinematics` (a test double too)."""

    def camera_pose(self, q: NDArrayF) -> tuple[NDArrayF, NDArrayF]:
        """Camera pose (R_wc (3,3) world<-camera, c_w (3,)) at joint vector q."""
        ...


class RobotKinematics:
    """Camera pose and Jacobian of the 7-joint robot (track + Smart-Six).

    One ``pin.Data`` is kept and reused; the last configuration is cached so that calling
    :meth:`camera_pose` and :meth:`camera_jacobian` with the same q costs one evaluation.
    Not thread-safe: use one instance per thread.
    """

    def __init__(self, cfg: RobotConfig | None = None) -> None:
        """Build the Pinocchio model from the generated URDF.

        Args:
            cfg: robot configuration (defaults if None).

        Raises:
            KinematicsError: the model lacks a joint or the camera frame.
        """
        self.cfg = cfg or RobotConfig()
        self.model = pin.buildModelFromXML(build_urdf(self.cfg, with_fingers=False))
        self.data = self.model.createData()
        names = list(self.model.names)[1:]
        if names != list(JOINT_NAMES):
            raise KinematicsError(f"joints {names} do not match {list(JOINT_NAMES)}")
        if not self.model.existFrame(CAMERA_FRAME):
            frames = [f.name for f in self.model.frames]
            raise KinematicsError(f"frame {CAMERA_FRAME!r} missing; frames: {frames}")
        self.camera_frame_id = self.model.getFrameId(CAMERA_FRAME)
        self.nq: int = self.model.nq
        q_min, q_max, qd_max, qdd_max = limits(self.cfg)
        self.q_min: NDArrayF = q_min
        self.q_max: NDArrayF = q_max
        self.qd_max: NDArrayF = qd_max
        self.qdd_max: NDArrayF = qdd_max
        self.home_q: NDArrayF = np.array(self.cfg.home_q, dtype=np.float64)
        for a in (self.q_min, self.q_max, self.qd_max, self.qdd_max, self.home_q):
            a.flags.writeable = False
        self._frame_ids = [self.model.getFrameId(n) for n in DASHBOARD_LINKS]
        self._q_fk: NDArrayF | None = None
        self._q_jac: NDArrayF | None = None
        self._jac: NDArrayF = np.zeros((6, self.nq))

    def _check(self, q: npt.ArrayLike) -> NDArrayF:
        qa = np.asarray(q, dtype=np.float64)
        if qa.shape != (self.nq,):
            raise KinematicsError(f"q must have shape ({self.nq},), got {qa.shape}")
        return qa

    def _fk(self, q: NDArrayF) -> None:
        if self._q_fk is not None and np.array_equal(q, self._q_fk):
            return
        pin.framesForwardKinematics(self.model, self.data, q)
        self._q_fk = q.copy()

    def camera_pose(self, q: npt.ArrayLike) -> tuple[NDArrayF, NDArrayF]:
        """Camera pose in the world.

        Args:
            q: joint vector (7): [track, j1..j6] [m, rad].

        Returns:
            R_wc (3, 3) world <- camera rotation (OpenCV camera axes) and c_w (3,) the camera
            origin in world coordinates [m]. Fresh copies.
        """
        qa = self._check(q)
        self._fk(qa)
        m = self.data.oMf[self.camera_frame_id]
        return np.array(m.rotation), np.array(m.translation)

    def camera_jacobian(self, q: npt.ArrayLike) -> NDArrayF:
        """Geometric Jacobian of the camera frame, LOCAL_WORLD_ALIGNED.

        Args:
            q: joint vector (7).

        Returns:
            (6, 7) array: rows [v; w], the linear velocity of the camera origin and the angular
            velocity of the camera, both in world axes, per unit joint velocity.
        """
        qa = self._check(q)
        if self._q_jac is None or not np.array_equal(qa, self._q_jac):
            self._jac = pin.computeFrameJacobian(
                self.model, self.data, qa, self.camera_frame_id, pin.LOCAL_WORLD_ALIGNED
            )
            self._q_jac = qa.copy()
            self._q_fk = None  # computeFrameJacobian updates joints, not every frame
        return np.array(self._jac)

    def fk_frames(self, q: npt.ArrayLike) -> list[tuple[str, NDArrayF, NDArrayF]]:
        """World poses of the links, for the dashboard.

        Args:
            q: joint vector (7).

        Returns:
            A list of (name, R (3, 3), p (3,)) from the carriage to the camera.
        """
        qa = self._check(q)
        self._fk(qa)
        out = []
        for name, fid in zip(DASHBOARD_LINKS, self._frame_ids, strict=True):
            m = self.data.oMf[fid]
            out.append((name, np.array(m.rotation), np.array(m.translation)))
        return out

    def clip(self, q: npt.ArrayLike) -> NDArrayF:
        """Clip q into the joint limits."""
        return np.clip(self._check(q), self.q_min, self.q_max)
