"""Kinematic facts of the Comau Smart-Six on a sliding track, with the palm camera hand.

This module is the one source of the robot model: the URDF (Pinocchio) and the MJCF (MuJoCo)
are both generated from :func:`kinematic_chain`, never hand-copied.

Zero pose (all of q = 0), DH convention T_i = Rz(theta_i) Tz(d_i) Tx(a_i) Rx(alpha_i) with
theta_i = offset_i + sign_i * q_i:

- the carriage is at the middle of the track (world y = 0), the arm base frame sits on the
  pedestal top at (track_x, 0, pedestal_height), axes aligned with the world;
- J1 = 0: the arm faces world +x (towards the pitcher); J1 > 0 turns it towards +y;
- J2 = 0: the upper arm is vertical; J2 > 0 leans it forwards (offset -90 deg);
- J3 = 0: the forearm is stretched along the upper arm (pointing up); J3 < 0 bends the elbow
  forwards, J3 = -90 deg puts the forearm horizontal (offset -90 deg, sign -1: the Comau J3
  axis is opposite to J2, which is why its range is -170..0);
- J4 = J5 = J6 = 0: the wrist is straight, the flange (and the palm's approach axis) points
  along the forearm; J5 > 0 tilts the flange down when the forearm is horizontal.

This is the Comau calibration convention: (0, 0, -90, 0, 90, 0) deg has the flange pointing
down in front of the robot.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Annotated, Literal

import numpy as np
import numpy.typing as npt
from pydantic import Field

from schemas.base import Finite, FrozenModel

NDArrayF = npt.NDArray[np.float64]

DEG = math.pi / 180.0

JOINT_NAMES: tuple[str, ...] = ("track", "j1", "j2", "j3", "j4", "j5", "j6")
"""Names of the 7 driven joints in the order of q (URDF and MJCF use the same)."""

FINGER_NAMES: tuple[str, ...] = ("finger_0", "finger_1", "finger_2", "finger_3")
"""Hinge joints of the 4 fingers, one on each palm edge (+x, +y, -x, -y of the camera)."""

CAMERA_FRAME = "palm_camera"
"""Name of the camera frame (URDF frame and MuJoCo camera), OpenCV axes."""

PALM_FRAME = "palm"
"""Name of the palm frame: at the palm centre, same axes as the camera."""

# Standard DH table of the Smart-Six (docs/design.md section 4).
DH_A: tuple[float, ...] = (0.15, 0.59, 0.13, 0.0, 0.0, 0.0)  # [m]
DH_ALPHA: tuple[float, ...] = (-math.pi / 2, 0.0, -math.pi / 2, math.pi / 2, -math.pi / 2, 0.0)
DH_D: tuple[float, ...] = (0.45, 0.0, 0.0, 0.647, 0.0, 0.095)  # [m]
DH_OFFSET: tuple[float, ...] = (0.0, -math.pi / 2, -math.pi / 2, 0.0, 0.0, 0.0)  # [rad]
DH_SIGN: tuple[float, ...] = (1.0, 1.0, -1.0, 1.0, 1.0, 1.0)  # joint axis along +-z_{i-1}

# Public joint limits and speeds of the Smart-Six (the real J6 range is kept).
ARM_Q_MIN_DEG: tuple[float, ...] = (-170.0, -85.0, -170.0, -210.0, -130.0, -2700.0)
ARM_Q_MAX_DEG: tuple[float, ...] = (170.0, 155.0, 0.0, 210.0, 130.0, 2700.0)
ARM_QD_MAX_DEG: tuple[float, ...] = (140.0, 160.0, 170.0, 450.0, 375.0, 550.0)  # [deg/s]

# Rough link masses for the simple inertias of the generated models.
ARM_LINK_MASS: tuple[float, ...] = (40.0, 25.0, 15.0, 8.0, 3.0, 0.5)  # [kg]

HOME_Q_DEFAULT: tuple[float, ...] = (
    0.0,
    0.0,
    0.03411,
    -2.10662,
    0.0,
    -0.56994,
    0.0,
)
"""Home q: camera at about (0.90, 0, 1.30) looking along world +x, camera x = world -y.

Solved numerically once (see tests/robot/test_description.py) and rounded to 1e-5 rad:
J2 = +1.95 deg, J3 = -120.70 deg, J5 = -32.66 deg (elbow up, the only branch inside the J3
range; far from the wrist singularity J5 = 0 and from the stretched elbow).
"""


class RobotConfig(FrozenModel):
    """Configurable parts of the robot model (the public facts are module constants)."""

    track_half_length: float = Field(1.0, gt=0.0, le=10.0)  # [m] track travel is +- this
    track_speed: float = Field(1.0, gt=0.0, le=5.0)  # [m/s] track speed limit
    track_accel: float = Field(3.0, gt=0.0, le=50.0)  # [m/s^2] track acceleration limit
    track_x: float = Field(0.0, ge=-5.0, le=5.0)  # [m] world x of the track's line
    carriage_height: float = Field(0.1, ge=0.0, le=1.0)  # [m] carriage top above the floor
    pedestal_height: float = Field(0.4, ge=0.0, le=2.0)  # [m] pedestal on the carriage
    # [1/s] qdd_max = this * qd_max (not public; 8/s reaches top speed in 125 ms, typical of
    # a 6 kg-payload arm; 3/s was too slow to reach the catch point in the last 0.5 s)
    joint_accel_factor: float = Field(8.0, gt=0.0, le=100.0)
    palm_side: float = Field(0.11, gt=0.0, le=0.5)  # [m] side of the square palm plate
    palm_thickness: float = Field(0.02, gt=0.0, le=0.1)  # [m] flange to palm surface
    finger_length: float = Field(0.09, gt=0.0, le=0.3)  # [m] hinge to finger tip
    finger_width: float = Field(0.05, gt=0.0, le=0.2)  # [m] finger width along the edge
    finger_open: float = Field(-30.0 * DEG, ge=-math.pi / 2, le=0.0)  # [rad] open (outwards)
    finger_closed: float = Field(60.0 * DEG, ge=0.0, le=math.pi / 2)  # [rad] fully closed
    home_q: Annotated[tuple[Finite, ...], Field(min_length=7, max_length=7)] = HOME_Q_DEFAULT
    # [m, rad x6] home configuration (track first)

    @property
    def pedestal_top(self) -> float:
        """Height of the arm base frame (DH frame 0) above the floor [m]."""
        return self.carriage_height + self.pedestal_height


@dataclass(frozen=True)
class Inertial:
    """A link's mass [kg], centre of mass in the link frame [m] and inertia diagonal [kg m^2]."""

    mass: float
    com: tuple[float, float, float]
    diag: tuple[float, float, float]


@dataclass(frozen=True)
class ChainLink:
    """One link of the serial chain and the joint that connects it to its parent.

    ``origin`` is the homogeneous transform parent link frame -> this link frame at q = 0;
    the joint (if any) moves about/along ``axis`` expressed in this link's frame.
    """

    name: str
    parent: str
    joint: str
    joint_type: Literal["fixed", "revolute", "prismatic"]
    origin: NDArrayF
    axis: tuple[float, float, float]
    lower: float
    upper: float
    velocity: float
    effort: float
    inertial: Inertial | None
    segment: tuple[float, float, float] | None  # [m] end of a visual capsule, link frame


def rot_x(a: float) -> NDArrayF:
    """Rotation matrix about x by ``a`` [rad]."""
    c, s = math.cos(a), math.sin(a)
    return np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])


def rot_z(a: float) -> NDArrayF:
    """Rotation matrix about z by ``a`` [rad]."""
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def rot_y(a: float) -> NDArrayF:
    """Rotation matrix about y by ``a`` [rad]."""
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


def transform(
    r: NDArrayF | None = None, p: tuple[float, float, float] | NDArrayF | None = None
) -> NDArrayF:
    """Homogeneous 4x4 transform from a rotation and a translation."""
    t = np.eye(4)
    if r is not None:
        t[:3, :3] = r
    if p is not None:
        t[:3, 3] = p
    return t


def dh_transform(i: int) -> NDArrayF:
    """Fixed part Tz(d_i) Tx(a_i) Rx(alpha_i) of DH row ``i`` (0-based)."""
    return transform(None, (DH_A[i], 0.0, DH_D[i])) @ transform(rot_x(DH_ALPHA[i]))


def limits(cfg: RobotConfig) -> tuple[NDArrayF, NDArrayF, NDArrayF, NDArrayF]:
    """Joint limits of q (7): q_min, q_max [m, rad], qd_max [m/s, rad/s], qdd_max."""
    q_min = np.array([-cfg.track_half_length, *(v * DEG for v in ARM_Q_MIN_DEG)])
    q_max = np.array([cfg.track_half_length, *(v * DEG for v in ARM_Q_MAX_DEG)])
    qd_max = np.array([cfg.track_speed, *(v * DEG for v in ARM_QD_MAX_DEG)])
    qdd_max = np.concatenate([[cfg.track_accel], cfg.joint_accel_factor * qd_max[1:]])
    return q_min, q_max, qd_max, qdd_max


def flange_to_camera(cfg: RobotConfig) -> NDArrayF:
    """Transform flange (DH frame 6) -> camera frame (OpenCV axes, z = approach).

    The camera sits at the centre of the palm's front surface, ``palm_thickness`` along the
    flange z axis; its x axis is the flange's -y axis so that at home camera x = world -y.
    """
    r = rot_z(math.pi / 2)  # x_c = y_f, y_c = -x_f, z_c = z_f
    return transform(r, (0.0, 0.0, cfg.palm_thickness))


def _capsule_inertial(mass: float, end: tuple[float, float, float]) -> Inertial:
    """Inertia of a thin rod from the link origin to ``end`` (plus a small isotropic part)."""
    e = np.asarray(end)
    length = float(np.linalg.norm(e))
    i_rod = mass * length**2 / 12.0 + 0.01 * mass
    com = tuple(float(v) for v in 0.5 * e)
    return Inertial(mass, (com[0], com[1], com[2]), (i_rod, i_rod, i_rod))


def kinematic_chain(cfg: RobotConfig) -> list[ChainLink]:
    """The serial chain world -> carriage -> arm links -> flange -> palm -> camera, and fingers.

    Returns:
        The links in parent-before-child order; the first link's parent is ``"world"``.
    """
    q_min, q_max, qd_max, _qdd_max = limits(cfg)
    links: list[ChainLink] = []
    base = transform(None, (cfg.track_x, 0.0, 0.0)) @ transform(rot_x(-math.pi / 2))
    # The carriage frame: z along world y (the track), so the prismatic axis is +z.
    links.append(
        ChainLink("carriage", "world", "track", "prismatic", base, (0.0, 0.0, 1.0),
                  float(q_min[0]), float(q_max[0]), float(qd_max[0]), 5000.0,
                  Inertial(60.0, (0.0, -cfg.pedestal_top / 2, 0.0), (5.0, 5.0, 5.0)),
                  (0.0, -cfg.pedestal_top, 0.0))
    )
    # Arm base frame (DH frame 0), world-aligned, on the pedestal top.
    prev = transform(rot_x(math.pi / 2), (0.0, -cfg.pedestal_top, 0.0))
    parent = "carriage"
    for i in range(6):
        origin = prev @ transform(rot_z(DH_OFFSET[i]))
        # The link runs from this frame's origin to the next DH origin, (a_i, 0, d_i) here.
        end = (DH_A[i], 0.0, DH_D[i])
        links.append(
            ChainLink(f"link_{i + 1}", parent, JOINT_NAMES[i + 1], "revolute", origin,
                      (0.0, 0.0, DH_SIGN[i]), float(q_min[i + 1]), float(q_max[i + 1]),
                      float(qd_max[i + 1]), 500.0, _capsule_inertial(ARM_LINK_MASS[i], end),
                      end)
        )
        prev = dh_transform(i)
        parent = f"link_{i + 1}"
    links.append(
        ChainLink("flange", parent, "flange_joint", "fixed", prev, (0.0, 0.0, 1.0),
                  0.0, 0.0, 0.0, 0.0, None, None)
    )
    cam = flange_to_camera(cfg)
    links.append(
        ChainLink(PALM_FRAME, "flange", "palm_joint", "fixed", cam, (0.0, 0.0, 1.0),
                  0.0, 0.0, 0.0, 0.0,
                  Inertial(0.3, (0.0, 0.0, -cfg.palm_thickness / 2), (3e-4, 3e-4, 5e-4)),
                  None)
    )
    links.append(
        ChainLink(CAMERA_FRAME, PALM_FRAME, "camera_joint", "fixed", np.eye(4), (0.0, 0.0, 1.0),
                  0.0, 0.0, 0.0, 0.0, None, None)
    )
    for k, origin in enumerate(finger_origins(cfg)):
        links.append(
            ChainLink(f"finger_link_{k}", PALM_FRAME, FINGER_NAMES[k], "revolute", origin,
                      (0.0, 1.0, 0.0), cfg.finger_open, cfg.finger_closed, 6.0, 1.5,
                      Inertial(0.02, (0.0, 0.0, cfg.finger_length / 2), (2e-5, 2e-5, 5e-6)),
                      (0.0, 0.0, cfg.finger_length))
        )
    return links


def finger_origins(cfg: RobotConfig) -> list[NDArrayF]:
    """Hinge frames of the 4 fingers in the palm frame.

    Finger k sits on the palm edge in direction +x, +y, -x, -y (k = 0..3) of the palm frame;
    its frame has z along the finger (along the approach axis at angle 0), x pointing inwards
    (towards the palm centre) and the hinge axis +y, so a positive angle closes the finger
    towards the palm axis and a negative one opens it outwards.
    """
    h = cfg.palm_side / 2
    out = []
    for k in range(4):
        yaw = k * math.pi / 2
        # Rz(yaw + pi): x points inwards; a positive rotation about y moves z towards +x.
        r = rot_z(yaw) @ rot_z(math.pi)
        p = rot_z(yaw) @ np.array([h, 0.0, 0.0])
        out.append(transform(r, p))
    return out


def arm_fk(cfg: RobotConfig, q: NDArrayF) -> NDArrayF:
    """Camera pose by plain DH products (an independent numpy reference).

    Args:
        cfg: robot configuration.
        q: joint vector (7).

    Returns:
        4x4 world <- camera transform.
    """
    t = transform(None, (cfg.track_x, float(q[0]), cfg.pedestal_top))
    for i in range(6):
        t = t @ transform(rot_z(DH_OFFSET[i] + DH_SIGN[i] * float(q[i + 1]))) @ dh_transform(i)
    return t @ flange_to_camera(cfg)
