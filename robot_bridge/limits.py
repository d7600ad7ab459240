"""Joint limits and the command watchdog: the pure core of the robot bridge.

Every cycle the bridge produces a reference that respects position, velocity and
acceleration limits, whatever the controller sent:

- a command that jumps further than ``refuse_jump`` in one cycle is refused and counted;
- otherwise velocity and acceleration are clamped per joint and the position step is kept
  consistent with the velocity actually allowed (clamped, counted);
- near a position limit the joint is slowed so it can stop inside the limit; a joint that
  starts outside the soft range is brought back within its velocity and acceleration
  limits (never clipped in one step);
- with no fresh command for ``watchdog_cycles`` cycles, every joint decelerates to rest at
  its own acceleration limit (a defined stop) and the bridge reports ``stopping`` then
  ``stopped``. A fresh command resumes motion from where the robot is.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import numpy.typing as npt

from robot_bridge.config import BridgeConfig
from schemas.base import N_JOINTS
from services.robot.limits import JointLimits, slew

__all__ = ["BridgeCounters", "JointLimits", "LimitCore"]

Arr = npt.NDArray[np.float64]


@dataclass
class BridgeCounters:
    """What the bridge did to the commands it received."""

    commands: int = 0
    refused: int = 0
    clamped: int = 0
    watchdog_stops: int = 0
    stale_cycles: int = 0
    link_stops: int = 0  # stops because the robot link failed (e.g. a missing C4G cycle)

    def as_dict(self) -> dict[str, int]:
        """Counters for the health report."""
        return dict(self.__dict__)


@dataclass
class LimitCore:
    """The bridge's reference generator with limits and watchdog."""

    cfg: BridgeConfig
    limits: JointLimits
    q_ref: Arr = field(default_factory=lambda: np.zeros(N_JOINTS))
    qd_ref: Arr = field(default_factory=lambda: np.zeros(N_JOINTS))
    counters: BridgeCounters = field(default_factory=BridgeCounters)
    mode: str = "stopped"
    _pending: tuple[Arr, Arr] | None = None
    _stale: int = 0
    _halted: bool = False

    def reset(self, q: Arr) -> None:
        """Hold position ``q`` at rest (start-up or a new episode); clears a halt.

        ``q`` is taken as it is, even at or beyond a limit: the robot is held where it
        stands, and a joint outside the soft range is brought back within the velocity and
        acceleration limits by the next commands, never clipped in one step.
        """
        self.q_ref = np.asarray(q, dtype=float).copy()
        self.qd_ref = np.zeros(N_JOINTS)
        self._pending = None
        self._stale = 0
        self._halted = False
        self.mode = "stopped"

    @property
    def halted(self) -> bool:
        """A halt is in force: commands are ignored until :meth:`reset`."""
        return self._halted

    def halt(self) -> None:
        """Stop now (the robot link failed): a defined stop, commands ignored.

        From this cycle on every joint decelerates at its acceleration limit; commands are
        ignored until :meth:`reset`.
        """
        if not self._halted and self.mode == "running":
            self.counters.link_stops += 1
            self.mode = "stopping"
        self._halted = True

    def command(self, q_cmd: Arr, qd_cmd: Arr) -> None:
        """Take the controller's latest command (used at the next :meth:`cycle`)."""
        self.counters.commands += 1
        self._pending = (np.asarray(q_cmd, dtype=float), np.asarray(qd_cmd, dtype=float))

    def cycle(self) -> tuple[Arr, Arr, str]:
        """Produce this cycle's reference (q, qd) and the bridge mode."""
        pending, self._pending = self._pending, None
        if self._halted:
            self.counters.stale_cycles += 1
            self._decelerate()
        elif pending is not None and self._acceptable(*pending):
            self._stale = 0
            self._follow(*pending)
            self.mode = "running"
        else:
            self._stale += 1
            self.counters.stale_cycles += 1
            if self._stale >= self.cfg.watchdog_cycles or self.mode != "running":
                if self.mode == "running":
                    self.counters.watchdog_stops += 1
                self._decelerate()
            else:  # a short gap: keep the last velocity (the C4G would interpolate too)
                self._integrate(self.qd_ref)
        return self.q_ref.copy(), self.qd_ref.copy(), self.mode

    def _acceptable(self, q_cmd: Arr, qd_cmd: Arr) -> bool:
        jump = np.abs(q_cmd - self.q_ref)
        if q_cmd.shape != (N_JOINTS,) or qd_cmd.shape != (N_JOINTS,):
            self.counters.refused += 1
            return False
        if not (np.all(np.isfinite(q_cmd)) and np.all(np.isfinite(qd_cmd))):
            self.counters.refused += 1
            return False
        if np.any(jump > self.cfg.refuse_jump):
            self.counters.refused += 1
            return False
        return True

    def _follow(self, q_cmd: Arr, qd_cmd: Arr) -> None:
        dt = self.cfg.period_s
        lim = self.limits
        qd = np.clip(qd_cmd, -lim.qd_max, lim.qd_max)
        dv = lim.qdd_max * dt
        qd = np.clip(qd, self.qd_ref - dv, self.qd_ref + dv)
        step_max = np.maximum(np.abs(qd), np.abs(self.qd_ref)) * dt * self.cfg.velocity_tolerance
        step_max = np.minimum(np.maximum(step_max, 0.5 * lim.qdd_max * dt * dt), lim.qd_max * dt)
        q = self.q_ref + np.clip(q_cmd - self.q_ref, -step_max, step_max)
        q, qd = self._keep_inside(q, qd)
        if not (np.allclose(q, q_cmd, atol=1e-12) and np.allclose(qd, qd_cmd, atol=1e-12)):
            self.counters.clamped += 1
        self.q_ref, self.qd_ref = q, qd

    def _keep_inside(self, q: Arr, qd: Arr) -> tuple[Arr, Arr]:
        """Keep joints inside the soft range (the limits less ``limit_margin``).

        A joint inside is slowed so that it can stop before a soft limit (and its position
        clipped to the range: that shortens a step, never lengthens it). A joint that stands
        outside (a start at a limit) is brought back within the velocity and acceleration
        limits (:func:`services.robot.limits.slew`), never in one step.
        """
        lim = self.limits
        lo = lim.q_min + self.cfg.limit_margin
        hi = lim.q_max - self.cfg.limit_margin
        room_up = np.maximum(hi - q, 0.0)
        room_dn = np.maximum(q - lo, 0.0)
        v_up = np.sqrt(2.0 * lim.qdd_max * room_up)
        v_dn = np.sqrt(2.0 * lim.qdd_max * room_dn)
        qd = np.clip(qd, -v_dn, v_up)
        inside = (self.q_ref >= lo) & (self.q_ref <= hi)
        q = np.where(inside, np.clip(q, lo, hi), q)
        if not np.all(inside):
            q_in, qd_in = slew(self.q_ref, self.qd_ref, np.clip(q, lo, hi), np.zeros_like(q),
                               self.cfg.period_s, lim)
            q, qd = np.where(inside, q, q_in), np.where(inside, qd, qd_in)
        return q, qd

    def _integrate(self, qd: Arr) -> None:
        q, qd = self._keep_inside(self.q_ref + qd * self.cfg.period_s, qd)
        self.q_ref, self.qd_ref = q, qd

    def _decelerate(self) -> None:
        """One cycle of the defined stop: each joint slows at its own acceleration limit."""
        dv = self.limits.qdd_max * self.cfg.period_s
        speed = np.maximum(np.abs(self.qd_ref) - dv, 0.0)
        qd = np.sign(self.qd_ref) * speed
        # no position clip here: a moving joint was already slowed to stop inside its limits
        # (_keep_inside), and clipping a joint that stands beyond one would be a step
        self.q_ref = self.q_ref + 0.5 * (self.qd_ref + qd) * self.cfg.period_s
        self.qd_ref = qd
        self.mode = "stopping" if np.any(speed > 0.0) else "stopped"
