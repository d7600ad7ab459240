"""``ballcatch bench loop``: the real-time 2 ms loop with every service running.

Starts a router and all services in real time (``--clock wall``) on this machine, injects
throws one after another for ``seconds``, then stops everything and reads the controller's
loop statistics: lateness of each cycle against its absolute deadline (period error),
compute time of the cycle body, late cycles (> 200 us) and skipped deadlines.
"""

from __future__ import annotations

import json
import tempfile
import threading
import time
from pathlib import Path
from typing import Any


def bench_loop(seconds: float = 60.0) -> dict[str, Any]:
    """Run the system in real time for ``seconds`` and return the loop figures."""
    import zenoh

    from schemas.keys import Keys
    from services.launcher import SERVICE_MODULES, Launch, wait_port
    from services.netutil import free_port
    from services.throw_client import ThrowFailed, request_throw, wait_alive
    from services.zenoh_config import ZenohArgs, build_config

    tmp = Path(tempfile.mkdtemp(prefix="bench-loop-"))
    stats_file = tmp / "loop.json"
    port = free_port()
    endpoint = f"tcp/127.0.0.1:{port}"
    launch = Launch(tmp)
    services = ["sim", "bridge", "vision", "estimator", "controller"]
    results: list[str] = []
    try:
        launch.start("router", ["services.router", "--listen", endpoint])
        wait_port("127.0.0.1", port)
        for name in services:
            argv = [SERVICE_MODULES[name], "--connect", endpoint, "--clock", "wall"]
            if name == "controller":
                argv += ["--stats-out", str(stats_file)]
            launch.start(name, argv, env={"MUJOCO_GL": "egl"})
        keys = Keys("smartsix")
        with zenoh.open(build_config(ZenohArgs(mode="client", connect=(endpoint,)))) as s:
            wait_alive(s, keys, services, timeout_s=120.0)
            stop = threading.Event()

            def thrower() -> None:
                seed = 0
                while not stop.is_set():
                    try:
                        r = request_throw(s, keys, seed=seed, timeout_s=30.0)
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
            th.join(timeout=35)
    finally:
        launch.stop(grace_s=10.0)
    if not stats_file.is_file():
        raise RuntimeError(f"controller wrote no loop statistics; see the logs in {tmp}")
    out: dict[str, Any] = json.loads(stats_file.read_text())
    out["seconds"] = seconds
    out["throws"] = len(results)
    out["outcomes"] = {k: results.count(k) for k in sorted(set(results))}
    out["logs"] = str(tmp)
    return out
