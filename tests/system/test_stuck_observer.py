"""A throw is caught while an observer's callback never returns (issue 14).

The secured one-machine system (router with the generated access control and QoS, every
service a process logging in) runs one throw while a session with the dashboard's
credentials subscribes to everything the dashboard may read, and blocks forever in the
first callback: its session stops reading its link. The router drops what it cannot hand
it instead of waiting, so lockstep never stalls and the throw is caught with no fault.
(``tests/deploy/test_slow_reader.py`` shows the stall without the router's overwrite.)
"""

from __future__ import annotations

import json
import threading
from pathlib import Path

import zenoh

from schemas.keys import Keys
from schemas.streams import PUBSUB, STREAMS
from services.launcher import Launch, ServiceSpec, start_router, start_services
from services.netutil import free_port
from services.security import generate
from services.throw_client import request_throw, wait_alive
from tests.deploy.lab import open_client

SERVICES = ("sim", "bridge", "vision", "estimator", "controller")


def test_a_stuck_dashboard_does_not_stop_a_throw(tmp_path: Path):
    """Seed 0 is caught, fault-free, with the dashboard's session stuck all along."""
    folder = generate(tmp_path / "secrets", ["all"])["all"]
    port = free_port()
    endpoint = f"tcp/127.0.0.1:{port}"
    conf = json.loads((folder / "router.json5").read_text())
    conf["listen"] = {"endpoints": [endpoint]}
    # a router waits this long on a blocked face before closing it (zenoh: 5 s): a stall on
    # the stuck face would outlast the simulator's acknowledgement timeout below
    conf["transport"]["link"]["tx"]["queue"]["congestion_control"]["block"] = {
        "wait_before_close": 60_000_000}  # [us]
    router_file = tmp_path / "router.json5"
    router_file.write_text(json.dumps(conf))
    run = tmp_path / "run"
    run.mkdir()
    launch = Launch(run)
    release = threading.Event()
    sessions: list[zenoh.Session] = []
    try:
        start_router(launch, "127.0.0.1", port, ["--config", str(router_file)], listen=False)
        # a long acknowledgement timeout: a busy machine loses no participant, a stalled
        # router (60 s) still does
        spec = ServiceSpec(endpoint, configs={n: folder / f"{n}.json5" for n in SERVICES},
                           extra={"sim": ["--ack-timeout", "30"]})
        start_services(launch, spec, SERVICES)
        stuck = open_client(folder, "dashboard", endpoint)
        operator = open_client(folder, "operator", endpoint)
        sessions += [stuck, operator]
        seen = [0]

        def never_returns(_s: zenoh.Sample) -> None:
            seen[0] += 1
            release.wait()

        keep = [stuck.declare_subscriber(s.read_key("smartsix"), never_returns)
                for s in STREAMS if s.kind == PUBSUB and "dashboard" in s.readers]
        keys = Keys("smartsix")
        wait_alive(operator, keys, list(SERVICES), timeout_s=120.0)
        result = request_throw(operator, keys, seed=0, timeout_s=240.0)
        assert seen[0] >= 1  # it did get stuck
        assert result.fault is None, result.fault
        assert result.outcome == "caught", result
        del keep
    finally:
        release.set()
        for s in sessions:
            s.close()
        launch.stop()
