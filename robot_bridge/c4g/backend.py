"""The C4G Open backend of the robot bridge: the real controller (or its emulator) over UDP.

Joint samples come from the newest C4G packet (converted to SI, order [track, j1..j6]
through the init packet's axis map); :meth:`C4gBackend.send` stores the reference that the
server answers the next C4G packet with (one cycle of transport latency, as on the robot).
The hand is not on the C4G: hand commands go to ``sim_hand_ref`` when keys are given.

In lockstep the bridge calls :meth:`C4gBackend.begin_cycle` in round 0 of every step: it
waits (at most ``cycle_timeout_s``) for the C4G packet of the step, i.e. the first cycle
answered since the previous step, and stamps its sample with the step's time (the
emulator sends the simulator's encoder sample of the step). The count of cycles seen is
taken again when the reference is sent (round 2): by then the lockstep has collected the
emulator's round-0 acknowledgement, so a cycle that came after the deadline is counted
as its own step's and the next step waits for its own packet. A cycle that does not come
in time is counted (``missed_cycles``) and latched on the link as ``late_cycle``: every
following answer is 505 (drive off), and :meth:`C4gBackend.fault` tells the bridge to
stop, until a new handshake opens the link again.
"""

from __future__ import annotations

import numpy as np

from robot_bridge.backend import Arr, JointSample, RobotBackend
from robot_bridge.c4g.packets import C4gError, C4gTimeoutError
from robot_bridge.c4g.server import C4gServer, Cycle
from schemas.base import Message
from schemas.keys import Keys
from schemas.robot import HandCommand
from services.handler import Emitter, Sub


class C4gBackend(RobotBackend):
    """Drives the Smart-Six through a :class:`~robot_bridge.c4g.server.C4gServer`."""

    def __init__(self, server: C4gServer, keys: Keys | None = None,
                 first_step: int | None = None, cycle_timeout_s: float = 2.0) -> None:
        """Use a started (or to be started) server.

        Args:
            server: the PC-side UDP server.
            keys: when given, hand commands are forwarded on ``keys.sim_hand_ref``.
            first_step: lockstep step of the first running C4G cycle; None binds it to the
                step of the first :meth:`wait_for_cycle` call.
            cycle_timeout_s: [s] lockstep: longest wait for the cycle of a step.
        """
        self.server = server
        self.keys = keys
        self.first_step = first_step
        self.cycle_timeout_s = cycle_timeout_s
        self.missed_cycles = 0  # lockstep steps whose C4G cycle did not come in time
        self.last_error: str | None = None  # why the last cycle was missed
        self._seen = 0  # running cycles of the server already taken by a step
        self._sample: JointSample | None = None  # lockstep: the sample of the current step
        self._step_cycle: Cycle | None = None  # lockstep: the C4G cycle of the current step
        self._lockstep = False

    def subscriptions(self) -> list[Sub]:
        """None: the robot is reached over its own link."""
        return []

    def on_message(self, key: str, msg: Message) -> None:
        """Nothing to take from the bus."""

    def latest_sample(self) -> JointSample | None:
        """The joints of the newest C4G packet (None before the first running cycle).

        In lockstep: the sample of the newest step whose cycle came, stamped with that
        step's time.
        """
        if self._lockstep:
            return self._sample
        cycle, stamp = self.server.latest()
        return None if cycle is None else _sample(cycle, stamp)

    def begin_cycle(self, step: int, t: float, lockstep: bool) -> bool:
        """Lockstep: wait for the C4G cycle of step ``step``; False when it did not come.

        A missing cycle is counted and latched on the link as ``late_cycle`` (drive off).
        In real time nothing is waited for (the server's newest cycle is the sample).
        """
        if not lockstep:
            return True
        self._lockstep = True
        try:
            cycle = self.server.wait_cycles(self._seen + 1, self.cycle_timeout_s)
        except C4gTimeoutError as exc:
            self.missed_cycles += 1
            self.last_error = f"step {step}: {exc}"
            if self.server.fault() is None:
                self.server.raise_fault("late_cycle")
            return False
        self._seen = cycle.index + 1
        self._step_cycle = cycle
        self._sample = JointSample(t, np.array(cycle.q), np.array(cycle.qd))
        return True

    def _current_cycle(self) -> Cycle | None:
        """The cycle the bridge is acting on: the step's (lockstep) or the newest."""
        return self._step_cycle if self._lockstep else self.server.latest()[0]

    def fault(self) -> str | None:
        """The fault latched on the link (e.g. ``late_cycle``), None while it runs."""
        return self.server.fault()

    def fault_detail(self) -> str | None:
        """What the latched fault was about (field and value, timing), None if none."""
        return self.server.fault_detail() or (self.last_error if self.fault() else None)

    def following(self) -> bool:
        """The newest cycle was answered engaged (the C4G follows the PC's targets)."""
        cycle = self._current_cycle()
        return cycle is not None and cycle.engaged

    def link_epoch(self) -> int:
        """The link of the newest cycle (it changes at every safe re-entry)."""
        cycle = self._current_cycle()
        return 0 if cycle is None else cycle.link

    def send(
        self, out: Emitter, step: int, t: float, q_ref: Arr, qd_ref: Arr, hand_close: bool | None
    ) -> None:
        """Store the reference for the next answer; forward a hand command if keys are set.

        The reference is tagged with the link of the cycle it was computed from: if the
        robot re-entered since, the server drops it (and holds the measured pose).
        """
        cycle = self._current_cycle()
        self.server.set_reference(q_ref, qd_ref, None if cycle is None else cycle.link)
        if self._lockstep:  # every cycle answered by now belongs to this step or earlier
            self._seen = self.server.session_cycles()
        if hand_close is not None and self.keys is not None:
            out.emit(self.keys.sim_hand_ref, HandCommand, stamp=t, close=hand_close,
                     reason="forwarded by bridge (c4g)")

    def wait_for_cycle(self, step: int, timeout_s: float) -> JointSample:
        """Block until the C4G packet of lockstep step ``step`` has been answered.

        Running cycle ``i`` (0-based, counted by the server over all handshakes) belongs
        to step ``first_step + i``.

        Raises:
            C4gError: ``step`` precedes the first step.
            C4gTimeoutError: the packet did not arrive within ``timeout_s``.
        """
        if self.first_step is None:
            self.first_step = step
        index = step - self.first_step
        if index < 0:
            raise C4gError(f"step {step} precedes the first C4G step {self.first_step}")
        self.server.wait_cycles(index + 1, timeout_s)
        cycle, stamp = self.server.latest()
        if cycle is None:  # pragma: no cover - wait_cycles returned a cycle
            raise C4gError("no C4G cycle")
        return _sample(cycle, stamp)

    def counters(self) -> dict[str, int]:
        """The session's cycle and fault counters, and the lockstep's missed cycles."""
        return {**self.server.counters(), "missed_cycles": self.missed_cycles}

    def close(self) -> None:
        """Stop the server."""
        self.server.stop()


def _sample(cycle: Cycle, stamp: float) -> JointSample:
    return JointSample(stamp, np.array(cycle.q), np.array(cycle.qd))
