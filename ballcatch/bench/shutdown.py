"""``ballcatch bench shutdown``: how long a service takes to stop on SIGTERM.

Each of the four services that run without the simulator (bridge, estimator, vision,
controller) is started ``n`` times as its own process (``python -m <package>``, lockstep
clock, connected to a router in this process), waited for (its liveliness token), then sent
SIGTERM. Measured from the signal:

- ``exit_ms``: until the process has exited (its session closed, "stopped" logged);
- ``token_gone_ms``: until a watching session saw the service's liveliness token deleted
  (what the lockstep master and the launcher see of a stop).

Figures: per service ``<name>_exit_ms_p50`` / ``_max``; over the four services
``exit_ms_median_of_services`` (the median of the four per-service medians), ``exit_ms_p50``
and ``exit_ms_max`` over every stop, ``token_gone_ms_p50``; ``nonzero_exits`` counts stops
that did not exit with 0 (a clean stop is checked by ``tests/services/test_shutdown.py``; this
benchmark only measures).
"""

from __future__ import annotations

import os
import signal
import statistics
import subprocess
import sys
import threading
import time
from collections.abc import Callable
from typing import Any

from ballcatch.topology import SERVICE_MODULES

SERVICES = {n: SERVICE_MODULES[n] for n in ("bridge", "estimator", "vision", "controller")}
HANG_S = 60.0  # [s] a service still running this long after SIGTERM is killed (and counted)


def bench_shutdown(n: int = 3) -> dict[str, Any]:
    """Stop each service ``n`` times; the figures of the module docstring."""
    import zenoh

    from ballcatch.throw_client import wait_alive
    from schemas.keys import Keys
    from services.netutil import free_port
    from services.zenoh_config import ZenohArgs, build_config

    robot = "benchstop"
    keys = Keys(robot)
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    gone: dict[str, float] = {}
    cond = threading.Condition()

    def on_alive(sample: zenoh.Sample) -> None:
        if sample.kind == zenoh.SampleKind.DELETE:
            with cond:
                gone[str(sample.key_expr).rsplit("/", 1)[-1]] = time.monotonic()
                cond.notify_all()

    exit_ms: dict[str, list[float]] = {name: [] for name in SERVICES}
    token_ms: list[float] = []
    nonzero = 0
    env = {**os.environ, "PYTHONPATH": os.getcwd()}
    with zenoh.open(build_config(ZenohArgs(mode="router", listen=(endpoint,)))), \
            zenoh.open(build_config(ZenohArgs(mode="client", connect=(endpoint,)))) as watch:
        sub = watch.liveliness().declare_subscriber(keys.alive_all, on_alive)
        for _ in range(n):
            for name, module in SERVICES.items():
                proc = subprocess.Popen(
                    [sys.executable, "-m", module, "--connect", endpoint, "--robot", robot],
                    env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
                try:
                    wait_alive(watch, keys, [name], timeout_s=120.0)
                    with cond:
                        gone.pop(name, None)
                    t0 = time.monotonic()
                    proc.send_signal(signal.SIGTERM)
                    try:
                        rc = proc.wait(timeout=HANG_S)
                    except subprocess.TimeoutExpired:
                        rc = None
                    exit_ms[name].append((time.monotonic() - t0) * 1e3)
                    nonzero += rc != 0
                    with cond:
                        if cond.wait_for(_seen(gone, name), 30.0):
                            token_ms.append((gone[name] - t0) * 1e3)
                finally:
                    if proc.poll() is None:
                        proc.kill()
                        proc.wait()
        sub.undeclare()
    every = [x for xs in exit_ms.values() for x in xs]
    out: dict[str, Any] = {"stops": len(every), "nonzero_exits": nonzero}
    for name, xs in exit_ms.items():
        out[f"{name}_exit_ms_p50"] = statistics.median(xs)
        out[f"{name}_exit_ms_max"] = max(xs)
    out["exit_ms_median_of_services"] = statistics.median(
        statistics.median(xs) for xs in exit_ms.values())
    out["exit_ms_p50"] = statistics.median(every)
    out["exit_ms_max"] = max(every)
    out["token_gone_ms_p50"] = statistics.median(token_ms) if token_ms else None
    out["token_gone_seen"] = len(token_ms)
    return out


def _seen(gone: dict[str, float], name: str) -> Callable[[], bool]:
    """The predicate "``name``'s token was deleted"."""
    return lambda: name in gone
