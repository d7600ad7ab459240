"""The controller's real-time loop (``--clock wall``) over Zenoh.

The handler on a 2 ms absolute-deadline loop; the handler itself
(:mod:`controller_service.handler`) knows no transport.
"""

from __future__ import annotations

import argparse
import json
import logging
import sys
import threading
import time

import numpy as np

from controller_service.handler import ControllerHandler
from services.handler import ServiceHandler
from services.lockstep import deliver
from services.log import log_event
from services.node import SenderEmitter, ZenohNode
from services.rtloop import LoopStats, lift_helper_threads, run_periodic, try_realtime

SWITCH_INTERVAL_S = 0.0005
"""[s] the controller process's interpreter switch interval in real time (Python: 5 ms)."""


def run_realtime(node: ZenohNode, handler: ServiceHandler, stop: threading.Event,
                 ns: argparse.Namespace) -> None:
    """The real-time 2 ms loop: absolute deadlines, statistics, RT scheduling if allowed.

    The period is 2 ms of the common time base: ``2 ms / time_scale`` on the wall
    (``--time-scale``, see :mod:`services.process`). The handler is reset when the simulator
    announces a new episode, as in lockstep.
    """
    from services.process import EpisodeWatch, ScaledWallClock

    scale = float(ns.time_scale)
    for sub in handler.subscriptions():
        node.subscribe(sub)
    episodes = EpisodeWatch(node, handler)
    sender = SenderEmitter(node)  # the puts off the cycle (started before the lift below)
    node.announce()
    if try_realtime(node.log, cpu=None):
        lift_helper_threads(node.log)  # the lock's other holders (docs/benchmarks.md)
    # a thread waiting for the interpreter lock asks its holder to let go after this long
    # (Python's default: 5 ms). A Zenoh callback thread handing over a burst of samples
    # takes the lock back between them; the loop, waking at its deadline, would wait that
    # long behind it (cycles 1-3.2 ms late at throw starts, docs/benchmarks.md)
    sys.setswitchinterval(SWITCH_INTERVAL_S)
    clock = ScaledWallClock(scale)
    stats = LoopStats()
    controller = handler if isinstance(handler, ControllerHandler) else None
    if controller is not None:
        controller.stats = stats

    def body(cycle: int, deadline_ns: int) -> None:
        t0 = time.perf_counter_ns()
        episodes.poll()
        deliver(node, handler)
        stats.mark("inputs", time.perf_counter_ns() - t0)
        handler.on_tick(cycle, clock.now(), -1, sender)
        if controller is not None:
            stats.tag = int(controller.servoing)
            stats.mark("step", controller.last_step_ns)
            stats.mark("publish", controller.last_publish_ns)

    log_event(node.log, logging.INFO, "real-time loop", period_s=0.002, time_scale=scale,
              wall_period_s=0.002 / scale)
    try:
        run_periodic(0.002 / scale, body, stop.is_set, stats)
    finally:
        sender.close()
    summary = loop_summary(stats)
    summary["unsent"] = sender.failed  # joint commands and statuses the thread could not send
    summary["time_scale"] = scale
    log_event(node.log, logging.INFO, "loop stopped", **summary)
    out = ns.stats_out
    if out:
        with open(out, "w") as f:
            json.dump(summary, f)


def loop_summary(stats: LoopStats) -> dict[str, float]:
    """Period error and compute time percentiles of a loop run [us]."""
    late = np.asarray(stats.lateness_ns[100:] or stats.lateness_ns or [0], dtype=float) / 1e3
    comp = np.asarray(stats.compute_ns[100:] or stats.compute_ns or [0], dtype=float) / 1e3
    pairs = [(w, c) for w, c in zip(stats.compute_ns[100:] or stats.compute_ns,
                                    stats.compute_cpu_ns[100:] or stats.compute_cpu_ns,
                                    strict=False) if c >= 0] or [(0, 0)]
    cpu = np.asarray([c for _, c in pairs], dtype=float) / 1e3
    wait = np.asarray([w - c for w, c in pairs], dtype=float) / 1e3
    # the cycles that servoed (INTERCEPT, CATCH: the heavy ones), alone
    tagged = list(zip(stats.compute_ns[100:] or stats.compute_ns,
                      stats.tags[100:] or stats.tags, strict=False))
    servo = np.asarray([w for w, t in tagged if t == 1] or [0], dtype=float) / 1e3
    tags = stats.tags[100:] or stats.tags
    parts: dict[str, float] = {}
    for name, lst in sorted(stats.parts.items()):  # where the body's wall time went
        vals = lst[100:] or lst  # (one entry per cycle, as the tags)
        every = np.asarray(vals or [0], dtype=float) / 1e3
        srv = np.asarray([v for v, t in zip(vals, tags, strict=False) if t == 1] or [0],
                         dtype=float) / 1e3
        for label, arr in (("", every), ("servo_", srv)):
            parts[f"{label}{name}_us_p50"] = float(np.percentile(arr, 50))
            parts[f"{label}{name}_us_p99"] = float(np.percentile(arr, 99))
    return {
        "cycles": stats.cycles, "late_cycles": stats.late_cycles, "skipped": stats.skipped,
        "period_err_us_p50": float(np.percentile(late, 50)),
        "period_err_us_p99": float(np.percentile(late, 99)),
        "period_err_us_max": float(np.max(late)),
        # the latest start of the whole run (the first 100 cycles too) and its Unix time
        "worst_late_us": stats.worst_late_ns / 1e3, "worst_late_at": stats.worst_late_at,
        "compute_us_p50": float(np.percentile(comp, 50)),
        "compute_us_p99": float(np.percentile(comp, 99)),
        # where a cycle's time goes: its own CPU, and the rest (waiting for the interpreter
        # lock or a core): docs/benchmarks.md "The 2 ms loop"
        "compute_cpu_us_p50": float(np.percentile(cpu, 50)),
        "compute_cpu_us_p99": float(np.percentile(cpu, 99)),
        "compute_wait_us_p99": float(np.percentile(wait, 99)),
        "cycles_over_1ms_late": int(np.sum(late > 1000.0)),
        "servo_cycles": sum(1 for _, t in tagged if t == 1),
        "compute_servo_us_p50": float(np.percentile(servo, 50)),
        "compute_servo_us_p99": float(np.percentile(servo, 99)),
        **{f"part_{k}": v for k, v in parts.items()},
    }
