"""Lockstep with the lab's delays: a message reaches a reader whole control steps later.

In the lab a frame reaches the vision service some milliseconds after its exposure (the
camera's read-out and transfer: ``camera_latency_ms``), and every message between the
vision PC's and the control PC's services crosses the lab's Ethernet (``link_latency_ms``),
each one a little later or earlier than the last (``latency_jitter_ms``). Lockstep,
by itself, delivers everything one round later. This module says, per throw, when each
message of a delayed (stream, reader) pair is handed to its reader, so that the
simulator's lockstep (:class:`services.lockstep.LockstepMaster`) and the one-process bus
(:class:`ballcatch.inprocess.InProcessBus`) deliver it at the same step and round:

- a message's delay is quantised to whole control steps (``latency / dt`` to the nearest,
  halves up: 1-2.9 ms is one 2 ms step): the one published in step j reaches the reader
  at step ``due(j) = max(due(j-1), j + lag_j)``, in the round it would have reached it
  undelayed (a measurement of round 0 reaches the controller in round 1, ``lag`` steps
  later);
- ``lag_j = steps(latency) + u_j``, with ``u_j`` drawn uniformly from 0 ...
  ``steps(jitter)`` per pair and step, from the throw's seed (one stream per pair,
  drawn at every step, so the same seed and conditions give the same deliveries);
- the ``max`` keeps each stream in order, as the lab's TCP link does: a late message
  holds back the ones behind it, it is never overtaken.

Which pairs are delayed follows from the streams table (:mod:`schemas.streams`) and where
the services run (:data:`schemas.streams.VISION_PC`): the camera's frames to the vision
service by the camera latency; every stream between a service on the vision PC and a
lockstep participant on the control PC by the link latency. The lockstep machinery itself
(ticks, acknowledgements) and the simulator's own inputs are not delayed: they are the
test bench, not the lab.
"""

from __future__ import annotations

import math

import numpy as np

from schemas.streams import CAMERA_FRAME_TAIL, PARTICIPANTS, PUBSUB, STREAMS, VISION_PC
from schemas.throw import ThrowConditions

LATENCY_STREAM = 0x1A7E
"""Second entropy word of the delays' random streams (the first is the throw's seed)."""


def delayed_pairs() -> dict[tuple[str, str], str]:
    """(stream tail, reader) -> ``"camera"`` or ``"link"``: the pairs the lab delays."""
    out: dict[tuple[str, str], str] = {}
    for s in STREAMS:
        if s.kind != PUBSUB or s.tail.startswith(("clock/", "health/")):
            continue
        for reader in s.readers:
            if reader not in PARTICIPANTS:
                continue  # the simulator, the dashboard, the operator: the test bench
            if s.tail == CAMERA_FRAME_TAIL:
                if reader in VISION_PC:
                    out[(s.tail, reader)] = "camera"
                continue
            if any((w in VISION_PC) != (reader in VISION_PC) for w in s.writers):
                out[(s.tail, reader)] = "link"
    return out


def _steps(seconds: float, dt: float) -> int:
    """A delay in whole control steps, to the nearest (halves up: 1 ms is one 2 ms step)."""
    return math.floor(seconds / dt + 0.5 + 1e-9)


class LinkDelays:
    """When each message of the delayed pairs reaches its reader, in one episode.

    Args:
        robot: the robot's name (the keys' namespace).
        camera_s: [s] the camera's latency (exposure -> frame at the vision service).
        link_s: [s] the link's latency (each message between the two PCs).
        jitter_s: [s] a uniform 0 ... jitter added to each step's delay of every pair.
        dt: [s] the control period (the delays' quantum).
        seed: the throw's seed (the jitter's draws); None: 0.
    """

    def __init__(self, robot: str, camera_s: float, link_s: float, jitter_s: float,
                 dt: float, seed: int | None) -> None:
        """Draw nothing yet: :meth:`begin_step` draws each step's lags."""
        base = {"camera": _steps(camera_s, dt), "link": _steps(link_s, dt)}
        self.jitter_steps = _steps(jitter_s, dt)
        self.lag: dict[tuple[str, str], int] = {}  # (full key, reader) -> base lag [steps]
        for (tail, reader), kind in sorted(delayed_pairs().items()):
            if base[kind] > 0 or self.jitter_steps > 0:
                self.lag[(f"bc/{robot}/{tail}", reader)] = base[kind]
        self._rng = {p: np.random.default_rng([seed or 0, LATENCY_STREAM, i])
                     for i, p in enumerate(self.lag)}
        self._due: dict[tuple[str, str], list[int]] = {p: [] for p in self.lag}
        self._steps: list[int] = []  # the steps begun, in order
        self._seen: dict[tuple[str, str], int] = {p: -1 for p in self.lag}

    @classmethod
    def of_throw(cls, conditions: ThrowConditions | None, seed: int | None, robot: str,
                 dt: float) -> LinkDelays:
        """The delays of one throw, from the conditions it was drawn with (None: none)."""
        c = conditions
        if c is None:
            return cls(robot, 0.0, 0.0, 0.0, dt, seed)
        return cls(robot, c.camera_latency_ms * 1e-3, c.link_latency_ms * 1e-3,
                   c.latency_jitter_ms * 1e-3, dt, seed)

    @property
    def active(self) -> bool:
        """Whether any pair is delayed at all (else delivery is lockstep's own)."""
        return bool(self.lag)

    def readers(self) -> set[str]:
        """The readers with a delayed stream."""
        return {r for _, r in self.lag}

    def begin_step(self, step: int) -> None:
        """Draw each pair's lag of messages published in ``step`` (steps in order)."""
        if self._steps and step <= self._steps[-1]:
            raise ValueError(f"step {step} begun after step {self._steps[-1]}")
        self._steps.append(step)
        for p, base in self.lag.items():
            u = int(self._rng[p].integers(0, self.jitter_steps + 1)) if self.jitter_steps else 0
            due = self._due[p]
            due.append(max(due[-1] if due else step, step + base + u))

    def visible_step(self, key: str, reader: str, step: int) -> int | None:
        """The last step whose messages on ``key`` have reached ``reader`` by ``step``.

        None: none of this episode's yet (the reader sees nothing published since the
        episode began). Not delayed pairs see every step: ``step`` itself.
        """
        p = (key, reader)
        due = self._due.get(p)
        if due is None:
            return step
        i = self._seen[p]
        while i + 1 < len(due) and due[i + 1] <= step:
            i += 1
        self._seen[p] = i
        return self._steps[i] if i >= 0 else None
