"""A periodic real-time loop: absolute deadlines, sleep then spin, statistics.

Deadlines are absolute on ``time.monotonic_ns``: the loop never drifts, and a late cycle is
counted, not made up in a burst (the next deadline is the next one in the future). The
garbage collector is frozen and disabled while the loop runs. Where the machine permits,
the process gets SCHED_FIFO and a CPU of its own; where it does not, a log line says so.
"""

from __future__ import annotations

import gc
import logging
import os
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field

from services.log import log_event

SPIN_NS = 300_000  # [ns] the last part of each wait is spent spinning, not sleeping


@dataclass
class LoopStats:
    """Per-cycle timing of a periodic loop (ring of the last ``capacity`` cycles)."""

    capacity: int = 100_000
    cycles: int = 0
    late_cycles: int = 0  # started more than ``late_threshold_ns`` after their deadline
    skipped: int = 0  # deadlines passed over because a cycle overran a whole period
    lateness_ns: list[int] = field(default_factory=list)
    compute_ns: list[int] = field(default_factory=list)  # wall time of the body
    compute_cpu_ns: list[int] = field(default_factory=list)  # its thread's CPU time
    # what the body said of its cycle (``tag``), -1 nothing: the controller marks the
    # cycles that servo (1), the heavy ones, so that their figures are not hidden among
    # the idle cycles of a system that is not catching
    tags: list[int] = field(default_factory=list)
    tag: int = -1  # set by the body during a cycle, taken by :meth:`record`
    # where the body's wall time went, per named part (``mark``), one entry per cycle (0: the
    # part did not run): the controller's "inputs", "step" and "publish"
    parts: dict[str, list[int]] = field(default_factory=dict)
    _marks: dict[str, int] = field(default_factory=dict)
    worst_late_ns: int = 0  # the latest start of any cycle so far [ns] ...
    worst_late_at: float = 0.0  # ... and when that cycle ended (Unix time [s], as the logs)

    def mark(self, part: str, ns: int) -> None:
        """Add ``ns`` of wall time to ``part`` of the current cycle (taken by :meth:`record`)."""
        self._marks[part] = self._marks.get(part, 0) + ns

    def record(self, lateness: int, compute: int, late: bool, compute_cpu: int = -1) -> None:
        """Add one cycle (``compute_cpu``: the body's thread CPU time; -1 not measured).

        The wall time less the CPU time is what the body waited: for the interpreter lock
        (held by the process's Zenoh callback threads) or for a core (other processes).
        The cycle's ``tag`` (what the body set) is kept beside it and reset.
        """
        self.cycles += 1
        self.late_cycles += int(late)
        if lateness > self.worst_late_ns:
            self.worst_late_ns, self.worst_late_at = lateness, time.time()
        if len(self.lateness_ns) >= self.capacity:
            del self.lateness_ns[: self.capacity // 2]
            del self.compute_ns[: self.capacity // 2]
            del self.compute_cpu_ns[: self.capacity // 2]
            del self.tags[: self.capacity // 2]
            for lst in self.parts.values():
                del lst[: self.capacity // 2]
        self.lateness_ns.append(lateness)
        self.compute_ns.append(compute)
        self.compute_cpu_ns.append(compute_cpu)
        self.tags.append(self.tag)
        self.tag = -1
        for name in self._marks.keys() - self.parts.keys():  # a part first seen now
            self.parts[name] = [0] * (len(self.tags) - 1)
        for name, lst in self.parts.items():
            lst.append(self._marks.get(name, 0))
        self._marks.clear()


def try_realtime(logger: logging.Logger, cpu: int | None = None, priority: int = 80) -> bool:
    """Ask for SCHED_FIFO and CPU affinity; log clearly when the machine refuses."""
    ok = True
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
    except (PermissionError, OSError, AttributeError) as exc:
        ok = False
        log_event(logger, logging.WARNING, "real-time scheduling not available; running "
                  "under the normal scheduler", error=str(exc))
    if cpu is not None:
        try:
            os.sched_setaffinity(0, {cpu})
        except (OSError, AttributeError) as exc:
            ok = False
            log_event(logger, logging.WARNING, "CPU affinity not available", cpu=cpu,
                      error=str(exc))
    return ok


def lift_helper_threads(logger: logging.Logger, priority: int = 70) -> int:
    """Put this process's other threads under SCHED_FIFO at ``priority``; returns how many.

    A real-time loop in Python waits for the interpreter lock whenever another thread of
    its process holds it: Zenoh's callback threads do, for every sample they hand over.
    Under the normal scheduler such a thread, holding the lock, can be preempted by any
    other process for milliseconds (a renderer on a 2-core machine), and the loop waits
    behind it: a priority inversion. Lifted just below the loop (which stays at its own
    higher priority), a thread holding the lock runs until it lets go. The threads of a
    Zenoh session block on I/O when idle, so this costs the machine nothing; Linux's
    real-time throttling (95 % of each second by default) bounds a runaway one.
    """
    me = threading.get_native_id()
    lifted = 0
    try:
        tids = [int(t) for t in os.listdir("/proc/self/task")]
    except OSError:
        return 0
    for tid in tids:
        if tid == me:
            continue
        try:
            os.sched_setscheduler(tid, os.SCHED_FIFO, os.sched_param(priority))
            lifted += 1
        except (PermissionError, OSError, AttributeError, ProcessLookupError):
            continue
    log_event(logger, logging.INFO, "helper threads under SCHED_FIFO", threads=lifted,
              of=len(tids) - 1, priority=priority)
    return lifted


def run_periodic(
    period_s: float,
    body: Callable[[int, int], None],
    should_stop: Callable[[], bool],
    stats: LoopStats,
    late_threshold_s: float = 200e-6,
) -> None:
    """Call ``body(cycle, deadline_ns)`` every ``period_s`` until ``should_stop()``."""
    period = int(period_s * 1e9)
    late_threshold = int(late_threshold_s * 1e9)
    gc.collect()
    gc.freeze()
    gc.disable()
    try:
        deadline = time.monotonic_ns() + period
        cycle = 0
        while not should_stop():
            now = time.monotonic_ns()
            if deadline - now > SPIN_NS:
                time.sleep((deadline - now - SPIN_NS) / 1e9)
            while time.monotonic_ns() < deadline:
                pass
            start = time.monotonic_ns()
            cpu0 = time.thread_time_ns()
            body(cycle, deadline)
            end = time.monotonic_ns()
            cpu = time.thread_time_ns() - cpu0
            lateness = start - deadline
            stats.record(lateness, end - start, lateness > late_threshold, cpu)
            cycle += 1
            deadline += period
            if end > deadline:  # overran: skip to the next deadline in the future
                missed = (end - deadline) // period + 1
                stats.skipped += int(missed)
                deadline += missed * period
    finally:
        gc.enable()
        gc.unfreeze()
