"""Ground truth from the simulator: for judging and the dashboard only."""

from __future__ import annotations

from typing import Literal

from schemas.base import JointVec, Mat3, Message, Vec3


class GroundTruth(Message):
    """What really happened at ``stamp``; no estimator or controller code may read it."""

    ball_pos: Vec3  # [m] world
    ball_vel: Vec3  # [m/s]
    camera_pos: Vec3  # [m]
    camera_rot: Mat3  # world <- camera
    glove_pos: Vec3  # [m]
    q: JointVec
    phase: Literal["idle", "windup", "flight", "settling"]
    throw_id: int = 0
