"""The robot bridge service: limits and watchdog between the controller and a robot.

Round 0 of each step publishes the robot's joint state; round 2 takes the controller's
command of the step, passes it through :class:`~robot_bridge.limits.LimitCore` and sends
the result to the backend. In real time (``rnd == -1``) both happen once per new joint
sample (the robot's own cycle): the handler runs on every delivery, commands included, but
the limit core and its watchdog count robot cycles, and a joint state is published once.

Each round 0 first calls the backend's :meth:`~robot_bridge.backend.RobotBackend.begin_cycle`
(in lockstep the C4G backend waits there, bounded, for the robot's cycle of the step; a
cycle that does not come publishes no joint state). When the backend reports a link fault
(:meth:`~robot_bridge.backend.RobotBackend.fault`: the robot drives off) the limit core is
halted: a defined stop at the acceleration limits, commands ignored, mode ``stopping`` then
``stopped``, logged once with its cause, until the link runs again (a new handshake: the
bridge then holds the robot where it is, at rest, and takes fresh commands) or the next
episode finds it running.
"""

from __future__ import annotations

import logging

import numpy as np

from robot_bridge.backend import RobotBackend
from robot_bridge.config import BridgeConfig
from robot_bridge.limits import JointLimits, LimitCore
from schemas.base import Message
from schemas.keys import Keys
from schemas.robot import HandCommand, JointCommand, JointState
from services.handler import Emitter, ServiceHandler, Sub
from services.log import log_event

_log = logging.getLogger("bridge")


class BridgeHandler(ServiceHandler):
    """Bridge logic for any backend."""

    name = "bridge"
    rounds = (0, 2)

    def __init__(
        self, cfg: BridgeConfig, keys: Keys, limits: JointLimits, home_q: np.ndarray,
        backend: RobotBackend,
    ) -> None:
        """Hold ``home_q`` until the first command."""
        self.cfg = cfg
        self.keys = keys
        self.backend = backend
        self.core = LimitCore(cfg, limits)
        self.home_q = np.asarray(home_q, dtype=float)
        self.core.reset(self.home_q)
        self._hand: bool | None = None
        self._synced = False
        self._last_sample_t: float | None = None  # real time: the sample last acted on
        self._link_fault: str | None = None  # the robot link's fault being acted on
        self._epoch = backend.link_epoch()  # the robot link's engagement being followed
        self.link_faults = 0  # link faults that stopped the robot
        self.events: list[dict[str, object]] = []  # link faults: step, cause, detail

    def subscriptions(self) -> list[Sub]:
        """Backend streams, then the controller's joint and hand commands."""
        return [
            *self.backend.subscriptions(),
            Sub(self.keys.joint_cmd, JointCommand, sources=("controller",)),
            Sub(self.keys.hand_cmd, HandCommand, sources=("controller",)),
        ]

    def on_message(self, key: str, msg: Message, payload: bytes | None) -> None:
        """Route commands to the core, the rest to the backend."""
        if isinstance(msg, JointCommand) and key == self.keys.joint_cmd:
            self.core.command(np.array(msg.q_ref), np.array(msg.qd_ref))
        elif isinstance(msg, HandCommand) and key == self.keys.hand_cmd:
            self._hand = msg.close
        else:
            self.backend.on_message(key, msg)

    def reset(self, episode: int) -> None:
        """A new episode starts from rest where the robot is."""
        self._synced = False
        self._hand = None
        self._last_sample_t = None
        self._link_fault = None

    def on_tick(self, step: int, t: float, rnd: int, out: Emitter) -> None:
        """Round 0: publish joint state. Round 2: send the limited reference."""
        fresh = True
        if rnd in (0, -1):
            fresh = self.backend.begin_cycle(step, t, lockstep=rnd == 0)
            self._check_link(step)
        sample = self.backend.latest_sample()
        if sample is None:
            return
        if rnd == -1:
            if sample.t == self._last_sample_t:
                return  # woken by a command: wait for the robot's next sample
            self._last_sample_t = sample.t
        if not self._synced:
            self.core.reset(sample.q)
            self._synced = True
        if self._link_fault is not None:
            self.core.halt()
        if rnd in (0, -1) and fresh:
            out.emit(self.keys.joint_state, JointState, stamp=sample.t, step=step,
                     q=tuple(float(x) for x in sample.q), qd=tuple(float(x) for x in sample.qd),
                     mode=self._mode())
        if rnd in (2, -1):
            q_ref, qd_ref, _ = self.core.cycle()
            hand, self._hand = self._hand, None
            self.backend.send(out, step, t, q_ref, qd_ref, hand)

    def _mode(self) -> str:
        """The joint state's mode: the core's, or ``held`` (no fault, not following).

        Held: the robot does not follow the references (a C4G in standby or monitor, its
        drives off); a latched link fault is the core's defined stop (stopping, stopped).
        """
        if self._link_fault is None and not self.backend.following():
            return "held"
        return self.core.mode

    def _check_link(self, step: int) -> None:
        """Follow the backend's link fault (the core is halted while one is set); log it."""
        epoch = self.backend.link_epoch()
        if epoch != self._epoch:  # the link re-engaged at the measured pose: follow it
            self._epoch = epoch
            self._synced = False
            log_event(_log, logging.INFO, "robot link engaged: holding position", step=step,
                      link=epoch)
        fault = self.backend.fault()
        if fault == self._link_fault:
            return
        was, self._link_fault = self._link_fault, fault
        if fault is None and was is not None:  # the link was opened again (a new handshake)
            self._synced = False  # hold where the robot is, at rest, until fresh commands
            log_event(_log, logging.INFO, "robot link back: holding position", step=step,
                      after=was)
        if fault is not None:
            self.link_faults += 1
            detail = self.backend.fault_detail()
            event: dict[str, object] = {"step": step, "cause": fault, "detail": detail}
            self.events.append(event)
            log_event(_log, logging.WARNING, "robot link fault: defined stop", **event)

    def counters(self) -> dict[str, int]:
        """Refused / clamped commands, watchdog and link stops, and the backend's counters."""
        return {**self.backend.counters(), **self.core.counters.as_dict(),
                "link_faults": self.link_faults}

    def close(self) -> None:
        """Release the backend's link."""
        self.backend.close()
