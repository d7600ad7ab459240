"""URDF of the robot, generated from :mod:`services.robot.description`."""

from __future__ import annotations

import math

import numpy as np

from services.robot.description import ChainLink, NDArrayF, RobotConfig, kinematic_chain


def rpy_from_matrix(r: NDArrayF) -> tuple[float, float, float]:
    """Roll, pitch, yaw [rad] with R = Rz(yaw) Ry(pitch) Rx(roll) (the URDF convention)."""
    sp = -float(r[2, 0])
    if abs(sp) > 1.0 - 1e-12:
        pitch = math.copysign(math.pi / 2, sp)
        roll = 0.0
        yaw = math.atan2(-float(r[0, 1]), float(r[1, 1]))
        return roll, pitch, yaw
    pitch = math.asin(sp)
    roll = math.atan2(float(r[2, 1]), float(r[2, 2]))
    yaw = math.atan2(float(r[1, 0]), float(r[0, 0]))
    return roll, pitch, yaw


def _fmt(values: tuple[float, ...] | list[float] | NDArrayF) -> str:
    return " ".join(repr(float(v)) for v in values)


def _link_xml(link: ChainLink) -> str:
    if link.inertial is None:
        return f'  <link name="{link.name}"/>\n'
    i = link.inertial
    return (
        f'  <link name="{link.name}">\n'
        f"    <inertial>\n"
        f'      <origin xyz="{_fmt(i.com)}" rpy="0 0 0"/>\n'
        f'      <mass value="{i.mass!r}"/>\n'
        f'      <inertia ixx="{i.diag[0]!r}" ixy="0" ixz="0" iyy="{i.diag[1]!r}" iyz="0"'
        f' izz="{i.diag[2]!r}"/>\n'
        f"    </inertial>\n"
        f"  </link>\n"
    )


def _joint_xml(link: ChainLink) -> str:
    xyz = link.origin[:3, 3]
    rpy = rpy_from_matrix(link.origin[:3, :3])
    s = (
        f'  <joint name="{link.joint}" type="{link.joint_type}">\n'
        f'    <parent link="{link.parent}"/>\n'
        f'    <child link="{link.name}"/>\n'
        f'    <origin xyz="{_fmt(xyz)}" rpy="{_fmt(rpy)}"/>\n'
    )
    if link.joint_type != "fixed":
        s += (
            f'    <axis xyz="{_fmt(link.axis)}"/>\n'
            f'    <limit lower="{link.lower!r}" upper="{link.upper!r}"'
            f' velocity="{link.velocity!r}" effort="{link.effort!r}"/>\n'
        )
    return s + "  </joint>\n"


def build_urdf(cfg: RobotConfig | None = None, with_fingers: bool = True) -> str:
    """Generate the URDF text of track + Smart-Six + palm + camera (+ fingers).

    Args:
        cfg: robot configuration (defaults if None).
        with_fingers: include the 4 finger hinge joints ``finger_0..3``.

    Returns:
        The URDF document; the root link is ``world``.
    """
    cfg = cfg or RobotConfig()
    parts = ['<?xml version="1.0"?>\n<robot name="smart_six_track">\n  <link name="world"/>\n']
    for link in kinematic_chain(cfg):
        if not with_fingers and link.name.startswith("finger_link"):
            continue
        parts.append(_link_xml(link))
        parts.append(_joint_xml(link))
    parts.append("</robot>\n")
    return "".join(parts)


def matrix_from_rpy(rpy: tuple[float, float, float]) -> NDArrayF:
    """Rotation matrix R = Rz(yaw) Ry(pitch) Rx(roll) (inverse of :func:`rpy_from_matrix`)."""
    r, p, y = rpy
    cr, sr = math.cos(r), math.sin(r)
    cp, sp = math.cos(p), math.sin(p)
    cy, sy = math.cos(y), math.sin(y)
    return np.array(
        [
            [cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr],
            [sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr],
            [-sp, cp * sr, cp * cr],
        ]
    )
