"""``ballcatch bench c4g``: does this PC keep the C4G's 2 ms cycle?

The bridge as ``--backend c4g-robot`` runs it (``--clock wall``, its own process) and the
stand-alone C4G emulator (``robot_bridge.c4g.standalone``, one packet every 2 ms) run for
``seconds``; nothing commands the robot, so the bridge holds it (the limit core still runs
and sets a reference every cycle). The timing faults are switched off for the measurement
(late-cycle bound 1 s, a stale reference allowed) and counted instead:

- ``gap_ms_*``: time between consecutive C4G packets as the bridge's server received them
  (the joint states' stamps): the emulator's pacing plus the receiving side's scheduling;
  ``late_rate``: gaps over the production bound of 4 ms, each of which drives the robot off;
- ``stale_reference_rate``: cycles answered with the previous cycle's reference because
  the bridge had not run since the previous packet, each of which drives the robot off with
  ``require_fresh_reference`` (the production setting);
- ``unpublished_cycles``: cycles the server answered that got no joint state (two packets
  came before the bridge ran once; counted over the health reports' window, approximate);
- ``gate_limited``: answers whose command the C4G session's slew gate had to limit (the
  bridge's reference asked for more than the velocity or acceleration limits allow).
"""

from __future__ import annotations

import tempfile
import threading
import time
from pathlib import Path
from typing import Any

import numpy as np

PRODUCTION_LATE_MS = 4.0  # [ms] C4gConfig.late_cycle_ms default


def bench_c4g(seconds: float = 20.0) -> dict[str, Any]:
    """Run the pair for ``seconds`` and return the figures (see the module docstring)."""
    import zenoh

    from ballcatch.launcher import ServiceSpec, free_udp_port, start_system
    from ballcatch.throw_client import wait_alive
    from schemas.health import ServiceHealth
    from schemas.keys import Keys
    from schemas.robot import JointState
    from services.codec import decode
    from services.netutil import free_port
    from services.zenoh_config import ZenohArgs, build_config

    robot = "benchc4g"
    keys = Keys(robot)
    tmp = Path(tempfile.mkdtemp(prefix="bench-c4g-"))
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    port = free_udp_port()
    spec = ServiceSpec(endpoint, clock="wall", robot=robot, backend="c4g-robot", c4g_port=port,
                       extra={"bridge": ["--set", "c4g.host=127.0.0.1",
                                         "--set", "c4g.late_cycle_ms=1000",
                                         "--set", "c4g.require_fresh_reference=false"]})
    launch = start_system(tmp, spec, ["bridge"])
    stamps: list[float] = []
    health: dict[str, int] = {}
    lock = threading.Lock()

    def on_state(sample: Any) -> None:
        m = decode(JointState, sample.payload.to_bytes())
        with lock:
            stamps.append(m.stamp)

    def on_health(sample: Any) -> None:
        h = decode(ServiceHealth, sample.payload.to_bytes())
        with lock:
            health.update(h.counters)

    try:
        with zenoh.open(build_config(ZenohArgs(mode="client", connect=(endpoint,)))) as s:
            subs = [s.declare_subscriber(keys.joint_state, on_state),
                    s.declare_subscriber(keys.health("bridge"), on_health)]
            wait_alive(s, keys, ["bridge"], timeout_s=60.0)
            launch.start("c4g", ["robot_bridge.c4g.standalone", "--set",
                                 "server_host=127.0.0.1", "--set", f"server_port={port}"])
            deadline = time.monotonic() + 30.0
            while not stamps and time.monotonic() < deadline:
                time.sleep(0.05)
            with lock:
                stamps.clear()
                h0 = dict(health)
            time.sleep(seconds)
            with lock:
                st = np.array(stamps)
            time.sleep(1.2)  # one more health report after the window
            with lock:
                h1 = dict(health)
            for sub in subs:
                sub.undeclare()
    finally:
        launch.stop()
    if len(st) < 3:
        raise RuntimeError(f"no C4G cycles reached the bus; see the logs in {tmp}")
    gaps = np.diff(st) * 1000.0
    cycles = h1.get("cycles", 0) - h0.get("cycles", 0)
    stale = h1.get("stale_reference", 0) - h0.get("stale_reference", 0)
    gated = h1.get("gate_limited", 0) - h0.get("gate_limited", 0)
    return {
        "seconds": seconds,
        "cycles": len(st),
        "cycles_per_s": float(len(st) / (st[-1] - st[0])),
        "gap_ms_p50": float(np.percentile(gaps, 50)),
        "gap_ms_p99": float(np.percentile(gaps, 99)),
        "gap_ms_max": float(gaps.max()),
        "late_rate": float(np.mean(gaps > PRODUCTION_LATE_MS)),
        "late_cycles": int(np.sum(gaps > PRODUCTION_LATE_MS)),
        "stale_reference_rate": float(stale / cycles) if cycles > 0 else None,
        "stale_references": int(stale),
        "server_cycles": int(cycles),
        "gate_limited": int(gated),
        "unpublished_cycles": int(max(cycles - len(st), 0)),
        "note": "bridge + stand-alone C4G emulator as processes on this machine, timing "
                "faults off and counted; late = gap over the production bound of "
                f"{PRODUCTION_LATE_MS} ms",
    }
