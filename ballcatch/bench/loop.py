"""``ballcatch bench loop``: the real-time 2 ms loop with every service running.

Starts a router and all services in real time (``--clock wall``) on this machine, injects
throws one after another for ``seconds``, then stops everything and reads the controller's
loop statistics: lateness of each cycle against its absolute deadline (period error),
compute time of the cycle body, late cycles (> 200 us) and skipped deadlines.

``time_scale`` (default: ``$BALLCATCH_TIME_SCALE`` or 1) runs every service on the scaled
time base of :mod:`services.process` (e.g. 0.25: four times slower than real time, for a
machine that cannot simulate and render in real time). The output adds the simulator's
last health figures (``sim``: real-time factor, lag, resyncs) so a machine too slow for
the chosen scale shows as such.
"""

from __future__ import annotations

import json
import tempfile
import threading
import time
from pathlib import Path
from typing import Any


def bench_loop(seconds: float = 60.0, time_scale: float | None = None) -> dict[str, Any]:
    """Run the system in real time for ``seconds`` and return the loop figures."""
    import os

    import zenoh

    from ballcatch.launcher import ServiceSpec, start_system
    from ballcatch.throw_client import ThrowFailed, request_throw, wait_alive
    from schemas.health import ServiceHealth
    from schemas.keys import Keys
    from services.codec import decode
    from services.netutil import free_port
    from services.process import TIME_SCALE_ENV
    from services.zenoh_config import ZenohArgs, build_config

    tmp = Path(tempfile.mkdtemp(prefix="bench-loop-"))
    stats_file = tmp / "loop.json"
    port = free_port()
    endpoint = f"tcp/127.0.0.1:{port}"
    services = ["sim", "bridge", "vision", "estimator", "controller"]
    results: list[str] = []
    scale = float(os.environ.get(TIME_SCALE_ENV, "1.0")) if time_scale is None else time_scale
    sim_health: dict[str, int] = {}
    worst: dict[str, int] = {}

    def on_health(sample: Any) -> None:
        try:
            h = decode(ServiceHealth, sample.payload.to_bytes())
        except Exception:  # a report we cannot read is left out
            return
        sim_health.update(h.counters)
        for k in ("lag_max_ms", "realtime_resync"):
            if k in h.counters:
                worst[k] = max(worst.get(k, 0), h.counters[k])
        if "rt_factor_permille" in h.counters:
            worst["rt_factor_permille_min"] = min(worst.get("rt_factor_permille_min", 10**6),
                                                  h.counters["rt_factor_permille"])
    spec = ServiceSpec(endpoint, clock="wall", time_scale=scale,
                       extra={"controller": ["--stats-out", str(stats_file)]})
    launch = start_system(tmp, spec, services)
    try:
        keys = Keys("smartsix")
        with zenoh.open(build_config(ZenohArgs(mode="client", connect=(endpoint,)))) as s:
            hsub = s.declare_subscriber(keys.health("sim"), on_health)
            wait_alive(s, keys, services, timeout_s=120.0)
            stop = threading.Event()

            def thrower() -> None:
                seed = 0
                while not stop.is_set():
                    try:
                        r = request_throw(s, keys, seed=seed, timeout_s=10.0 + 10.0 / scale)
                        results.append(r.outcome)
                    except ThrowFailed:
                        results.append("no-answer")
                    seed += 1
                    stop.wait(0.5)

            th = threading.Thread(target=thrower, daemon=True)
            t0 = time.monotonic()
            th.start()
            while time.monotonic() - t0 < seconds:
                time.sleep(0.5)
            stop.set()
            th.join(timeout=15.0 + 10.0 / scale)
            hsub.undeclare()
    finally:
        launch.stop(grace_s=10.0)
    if not stats_file.is_file():
        raise RuntimeError(f"controller wrote no loop statistics; see the logs in {tmp}")
    out: dict[str, Any] = json.loads(stats_file.read_text())
    out["seconds"] = seconds
    out["time_scale"] = scale
    out["sim"] = {k: sim_health[k] for k in ("rt_factor_permille", "lag_ms", "step_us_p50",
                                              "step_us_max") if k in sim_health} | worst
    out["throws"] = len(results)
    out["outcomes"] = {k: results.count(k) for k in sorted(set(results))}
    out["logs"] = str(tmp)
    return out
