"""``ballcatch bench campaign``: what an in-process throw costs, and the workers' speed-up.

One run, the same seeds twice:

1. **one process**, instrumented: the wall time of every throw, split into rendering (the
   palm camera), physics (the rest of the simulator's step), judging, the bridge, vision,
   estimator and controller handlers, writing the results line, and the bus (delivery,
   message building, the lockstep rounds: what remains). The fractions add up to 1.
2. **workers**: the same throws in ``workers`` worker processes
   (:func:`ballcatch.workers.parallel_results`), uninstrumented; ``identical`` tells whether
   their results.jsonl lines equal the one-process run's.

Setting up the simulator and the handlers (model compile, first renderer) is timed apart
(``setup_s``) and not in the per-throw figures. The machine is shared: compare the two
figures of one run, not runs on different days.
"""

from __future__ import annotations

import json
import os
import resource
import tempfile
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

PARTS = ("rendering", "physics", "judging", "bridge", "vision", "estimator", "controller",
         "writing_results", "bus")


class _Timers:
    """Wall time spent inside chosen methods (patched on their classes while installed)."""

    def __init__(self) -> None:
        self.spent: dict[str, float] = {}
        self._undo: list[tuple[type, str, Callable[..., Any]]] = []

    def wrap(self, cls: type, method: str, part: str) -> None:
        original = getattr(cls, method)
        spent = self.spent
        spent.setdefault(part, 0.0)

        def timed(*args: Any, **kwargs: Any) -> Any:
            t0 = time.perf_counter()
            try:
                return original(*args, **kwargs)
            finally:
                spent[part] += time.perf_counter() - t0

        setattr(cls, method, timed)
        self._undo.append((cls, method, original))

    def remove(self) -> None:
        for cls, method, original in reversed(self._undo):
            setattr(cls, method, original)
        self._undo.clear()


def _install(t: _Timers) -> None:
    from controller_service.handler import ControllerHandler
    from estimator_service.handler import EstimatorHandler
    from robot_bridge.handler import BridgeHandler
    from sim_service.camera import PalmCamera
    from sim_service.core import SimCore
    from sim_service.judge import Judge
    from vision_service.handler import VisionHandler

    t.wrap(PalmCamera, "render", "rendering")
    t.wrap(SimCore, "step", "sim_step")  # includes rendering and judging
    t.wrap(Judge, "update", "judging")
    for cls, part in ((BridgeHandler, "bridge"), (VisionHandler, "vision"),
                      (EstimatorHandler, "estimator"), (ControllerHandler, "controller")):
        t.wrap(cls, "on_tick", part)
        t.wrap(cls, "on_message", part)


def bench_campaign(throws: int = 20, workers: int = 2, first_seed: int = 1000,
                   profile: str = "best") -> dict[str, Any]:
    """Run ``throws`` seeded throws in one process, then in ``workers``; the figures."""
    from ballcatch.campaign import result_record
    from ballcatch.workers import make_bus, parallel_results, run_throw

    seeds = list(range(first_seed, first_seed + throws))
    timers = _Timers()
    t_setup = time.perf_counter()
    bus = make_bus(profile)
    setup_s = time.perf_counter() - t_setup
    one: list[dict[str, Any]] = []
    per_throw: list[float] = []
    write_s = 0.0
    _install(timers)
    try:
        with tempfile.TemporaryDirectory(prefix="bench-campaign-") as tmp, \
                open(Path(tmp) / "results.jsonl", "w") as f:
            for i, seed in enumerate(seeds):
                t0 = time.perf_counter()
                r = run_throw(bus, i, seed)
                t1 = time.perf_counter()
                rec = result_record(r)
                f.write(json.dumps(rec) + "\n")
                f.flush()
                t2 = time.perf_counter()
                write_s += t2 - t1
                per_throw.append(t2 - t0)
                one.append(rec)
    finally:
        timers.remove()
    total = sum(per_throw)
    spent = timers.spent
    parts = {
        "rendering": spent["rendering"],
        "physics": spent["sim_step"] - spent["rendering"] - spent["judging"],
        "judging": spent["judging"],
        "bridge": spent["bridge"], "vision": spent["vision"],
        "estimator": spent["estimator"], "controller": spent["controller"],
        "writing_results": write_s,
    }
    parts["bus"] = max(total - sum(parts.values()), 0.0)
    t_par = time.perf_counter()
    par = [result_record(r) for r in parallel_results(seeds, profile, workers)]
    par_s = time.perf_counter() - t_par
    peak_kib = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss
    s_one = total / throws
    s_par = par_s / throws
    return {
        "throws": throws, "first_seed": first_seed, "profile": profile, "workers": workers,
        "cores": os.cpu_count(),
        "s_per_throw_one_process": s_one,
        "s_per_throw_one_process_median": sorted(per_throw)[len(per_throw) // 2],
        "s_per_throw_workers": s_par,
        "speedup": s_one / s_par if s_par > 0 else None,
        "identical": one == par,
        "setup_s": setup_s,
        "breakdown": {k: parts[k] / total for k in PARTS},
        "breakdown_s_per_throw": {k: parts[k] / throws for k in PARTS},
        "peak_worker_rss_mib": peak_kib / 1024.0,
        "caught": sum(r["outcome"] == "caught" for r in one),
        "note": "one process instrumented (fractions of the per-throw wall time, they add up "
                "to 1; 'bus' is what the other parts leave: delivery, message building, "
                "rounds); workers uninstrumented, wall time including their start-up",
    }
