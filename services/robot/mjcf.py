"""MJCF bodies of the robot, generated from :mod:`services.robot.description`.

The bodies carry the same joint names, axes and ranges as the URDF. The MuJoCo camera
``palm_camera`` sits in the palm body; MuJoCo cameras look along their -z with y up, so the
camera is the OpenCV camera frame turned by 180 deg about x (rendered image: u right, v down).
"""

from __future__ import annotations

import mujoco
import numpy as np

from services.robot.description import (
    CAMERA_FRAME,
    PALM_FRAME,
    ChainLink,
    NDArrayF,
    RobotConfig,
    kinematic_chain,
)

CV_TO_MJ_CAMERA = np.diag([1.0, -1.0, -1.0])
"""R_cv_mj: MuJoCo camera axes expressed in the OpenCV camera frame (and its own inverse)."""

ROBOT_RGBA = "0.85 0.85 0.82 1"
PALM_RGBA = "0.15 0.15 0.18 1"
FINGER_RGBA = "0.25 0.25 0.3 1"


def quat_from_matrix(r: NDArrayF) -> NDArrayF:
    """Unit quaternion (w, x, y, z) of a rotation matrix (MuJoCo's convention)."""
    q = np.zeros(4)
    mujoco.mju_mat2Quat(q, np.ascontiguousarray(r, dtype=np.float64).reshape(9))
    return q


def _f(values: tuple[float, ...] | list[float] | NDArrayF) -> str:
    return " ".join(repr(float(v)) for v in values)


def _pose_attrs(t: NDArrayF) -> str:
    return f'pos="{_f(t[:3, 3])}" quat="{_f(quat_from_matrix(t[:3, :3]))}"'


def _inertial(link: ChainLink) -> str:
    if link.inertial is None:
        return ""
    i = link.inertial
    return f'<inertial pos="{_f(i.com)}" mass="{i.mass!r}" diaginertia="{_f(i.diag)}"/>'


def _segment_geom(link: ChainLink, radius: float) -> str:
    if link.segment is None or float(np.linalg.norm(link.segment)) < 1e-9:
        return ""
    return (
        f'<geom name="{link.name}_geom" type="capsule" fromto="0 0 0 {_f(link.segment)}"'
        f' size="{radius!r}" rgba="{ROBOT_RGBA}" contype="0" conaffinity="1" mass="0"/>'
    )


def robot_mjcf_body(
    cfg: RobotConfig | None = None,
    *,
    camera_attrs: str = "",
    arm_armature: float = 1.0e4,
    finger_damping: float = 0.29,
    finger_armature: float = 1.0e-3,
    contact_attrs: str = "",
) -> str:
    """Generate the robot as nested MJCF ``<body>`` elements (to put in ``<worldbody>``).

    Args:
        cfg: robot configuration (defaults if None).
        camera_attrs: extra attributes of the ``palm_camera`` element (e.g. intrinsics).
        arm_armature: armature of the track and arm joints [kg or kg m^2]; large, so that
            contacts barely move the kinematically driven arm between substeps.
        finger_damping: viscous damping of the finger hinges [N m s/rad] (motor back-EMF).
        finger_armature: reflected rotor inertia of the finger servos [kg m^2].
        contact_attrs: extra contact attributes (solref, solimp, friction) of palm and fingers.

    Returns:
        The MJCF text of the carriage body and everything it carries.
    """
    cfg = cfg or RobotConfig()
    chain = kinematic_chain(cfg)
    children: dict[str, list[ChainLink]] = {}
    for link in chain:
        children.setdefault(link.parent, []).append(link)

    def body(link: ChainLink, indent: str) -> str:
        if link.name == CAMERA_FRAME:
            cam = link.origin.copy()
            cam[:3, :3] = cam[:3, :3] @ CV_TO_MJ_CAMERA
            return (
                f'{indent}<camera name="{CAMERA_FRAME}" mode="fixed" {_pose_attrs(cam)}'
                f" {camera_attrs}/>\n"
            )
        lines = [f'{indent}<body name="{link.name}" {_pose_attrs(link.origin)}>']
        inner = indent + "  "
        if link.inertial is not None:
            lines.append(inner + _inertial(link))
        if link.joint_type != "fixed":
            kind = "slide" if link.joint_type == "prismatic" else "hinge"
            is_finger = link.joint.startswith("finger")
            extra = (
                f'damping="{finger_damping!r}" armature="{finger_armature!r}"'
                if is_finger
                else f'armature="{arm_armature!r}"'
            )
            lines.append(
                f'{inner}<joint name="{link.joint}" type="{kind}" axis="{_f(link.axis)}"'
                f' limited="true" range="{link.lower!r} {link.upper!r}" {extra}/>'
            )
        if link.name == PALM_FRAME:
            h, t = cfg.palm_side / 2, cfg.palm_thickness
            lines.append(
                f'{inner}<geom name="palm_geom" type="box" size="{h!r} {h!r} {t / 2!r}"'
                f' pos="0 0 {-t / 2!r}" rgba="{PALM_RGBA}" contype="0" conaffinity="1"'
                f' mass="0" {contact_attrs}/>'
            )
        elif link.name.startswith("finger_link"):
            k = link.name[-1]
            length, w = cfg.finger_length, cfg.finger_width
            lines.append(
                f'{inner}<geom name="finger_geom_{k}" type="box"'
                f' size="0.006 {w / 2!r} {length / 2!r}" pos="-0.006 0 {length / 2!r}"'
                f' rgba="{FINGER_RGBA}" contype="0" conaffinity="1" mass="0" {contact_attrs}/>'
            )
        else:
            radius = 0.05 if link.joint in ("track", "j1", "j2", "j3") else 0.035
            geom = _segment_geom(link, radius)
            if geom:
                lines.append(inner + geom)
        for child in children.get(link.name, []):
            lines.append(body(child, inner).rstrip("\n"))
        lines.append(f"{indent}</body>")
        return "\n".join(lines) + "\n"

    return "".join(body(root, "    ") for root in children["world"])
