"""Joint limits as one value shared by the controller and the robot bridge."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

Arr = npt.NDArray[np.float64]


@dataclass(frozen=True)
class JointLimits:
    """Position, velocity and acceleration limits per joint, (n,) arrays, track first.

    Units: the track in m, m/s, m/s^2; the arm joints in rad, rad/s, rad/s^2.
    """

    q_min: Arr
    q_max: Arr
    qd_max: Arr  # > 0
    qdd_max: Arr  # > 0

    @classmethod
    def of(cls, kin: object) -> JointLimits:
        """The limits of a kinematics model with ``q_min``, ``q_max``, ``qd_max``, ``qdd_max``."""
        return cls(*(np.asarray(getattr(kin, n), dtype=np.float64)
                     for n in ("q_min", "q_max", "qd_max", "qdd_max")))


def slew(q_prev: Arr, v_prev: Arr, q_des: Arr, v_des: Arr, dt: float,
         lim: JointLimits) -> tuple[Arr, Arr]:
    """One cycle of a command towards ``q_des`` within the velocity and acceleration limits.

    Returns the next command ``(q, v)``, ``q = q_prev + v dt``. The rate is the desired one
    (``v_des``, clipped to the velocity limit) plus a correction of the residual position
    error ``r = q_des - (q_prev + v_des dt)`` that closes it in one cycle when it is small
    and brakes at the acceleration limit when it is large (about ``sqrt(2 a |r|)``); the result
    is then clipped to ``v_prev +- qdd_max dt`` and to ``+-qd_max``. A command that already
    respects the limits and follows its own rate (``q_des = q_prev + v_des dt``) passes
    unchanged; a step or a jump becomes a ramp that accelerates, cruises and brakes at the
    limits (past the goal by at most ``qdd_max dt^2``), so that per cycle ``|q - q_prev| <=
    qd_max dt`` and ``|v - v_prev| <= qdd_max dt`` always hold.
    """
    vd = np.clip(v_des, -lim.qd_max, lim.qd_max)  # [m/s, rad/s]
    r = q_des - (q_prev + vd * dt)  # [m, rad] error left after following the rate
    dv = lim.qdd_max * dt  # [m/s, rad/s] rate change allowed in one cycle
    # the fastest rate that still stops within |r| when braking by dv a cycle (discrete:
    # m steps of dv cover dv dt m (m + 1) / 2)
    brake = dv * (np.sqrt(0.25 + 2.0 * np.abs(r) / (dv * dt)) - 0.5)
    fix = np.sign(r) * np.minimum(np.abs(r) / dt, brake)
    v = np.clip(vd + fix, v_prev - dv, v_prev + dv)
    v = np.clip(v, -lim.qd_max, lim.qd_max)
    return q_prev + v * dt, v
