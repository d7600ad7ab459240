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
