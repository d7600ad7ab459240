"""Motor gear rotations <-> SI joint values.

C4G Open positions are motor gear rotations (docs/design.md section 4):
``degrees = pos * 360 / TxRate - calib * 360 / TxRate``. A revolute axis is in rad; the
track is in m through an assumed transmission of ``m_per_rev`` metres per output rotation
(``C4gConfig.track_m_per_rev``). Velocities are taken as motor gear rotations per second
(our assumption; no calibration offset applies to them).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from robot_bridge.c4g.packets import InitPacketError

Arr = npt.NDArray[np.float64]


def motor_to_deg(pos: float, tx_rate: float, calib: float) -> float:
    """Output-shaft degrees of a motor position [rot] (the C4G formula)."""
    return pos * 360.0 / tx_rate - calib * 360.0 / tx_rate


def deg_to_motor(deg: float, tx_rate: float, calib: float) -> float:
    """Motor position [rot] of an output-shaft angle in degrees (inverse of the formula)."""
    return deg * tx_rate / 360.0 + calib


@dataclass(frozen=True)
class JointScales:
    """Per-joint conversion constants, in joint order.

    ``si_per_rot[i]`` is the SI value of one output rotation: 2 pi rad for a revolute joint,
    ``m_per_rev`` metres for the track.
    """

    tx_rate: Arr  # motor rotations per output rotation
    calib: Arr  # [motor rot]
    si_per_rot: Arr  # [rad or m] per output rotation

    @staticmethod
    def build(tx_rate: npt.ArrayLike, calib: npt.ArrayLike, linear: npt.ArrayLike,
              m_per_rev: float) -> JointScales:
        """Scales from TxRate, calibration and which joints are linear (the track).

        Raises:
            InitPacketError: a TxRate is zero, negative or not finite.
        """
        tx = np.asarray(tx_rate, dtype=np.float64)
        if not np.all(np.isfinite(tx)) or np.any(tx <= 0.0):
            raise InitPacketError(f"TxRate must be positive and finite, got {tx.tolist()}")
        lin = np.asarray(linear, dtype=bool)
        si = np.where(lin, m_per_rev, 2.0 * math.pi)
        return JointScales(tx, np.asarray(calib, dtype=np.float64), si)

    def to_si(self, pos: npt.ArrayLike) -> Arr:
        """Joint values [m, rad] of motor positions [rot]."""
        p = np.asarray(pos, dtype=np.float64)
        return (p - self.calib) / self.tx_rate * self.si_per_rot

    def to_motor(self, q: npt.ArrayLike) -> Arr:
        """Motor positions [rot] of joint values [m, rad]."""
        return np.asarray(q, dtype=np.float64) / self.si_per_rot * self.tx_rate + self.calib

    def rate_to_si(self, v: npt.ArrayLike) -> Arr:
        """Joint rates [m/s, rad/s] of motor rates [rot/s] (also bounds: [rot] -> SI)."""
        return np.asarray(v, dtype=np.float64) / self.tx_rate * self.si_per_rot

    def rate_to_motor(self, qd: npt.ArrayLike) -> Arr:
        """Motor rates [rot/s] of joint rates [m/s, rad/s] (also bounds: SI -> [rot])."""
        return np.asarray(qd, dtype=np.float64) / self.si_per_rot * self.tx_rate
