"""Clocks: the wall clock of a real run and the simulated clock of a lockstep run.

The common time base is seconds. In real time it is the control PC's ``CLOCK_REALTIME``
(the vision PC adds the offset measured by :mod:`services.timesync`); in lockstep it is the
simulator's time, carried by the ticks. Durations are always measured on a monotonic clock.
"""

from __future__ import annotations

import time
from abc import ABC, abstractmethod


class Clock(ABC):
    """Source of the current time in the common time base."""

    @abstractmethod
    def now(self) -> float:
        """Current time [s]."""


class WallClock(Clock):
    """``time.time()`` plus an offset [s] (the estimated offset to the reference host)."""

    def __init__(self, offset_s: float = 0.0) -> None:
        """Start with ``offset_s`` added to the host's clock."""
        self.offset_s = offset_s

    def now(self) -> float:
        """Host time corrected by the offset."""
        return time.time() + self.offset_s


class SimClock(Clock):
    """Time set from the simulator's lockstep ticks."""

    def __init__(self) -> None:
        """Start at zero."""
        self._t = 0.0

    def set(self, t: float) -> None:
        """Advance to ``t`` (never backwards)."""
        self._t = max(self._t, t)

    def now(self) -> float:
        """The time of the last tick."""
        return self._t
