"""A stuck observer cannot stop the control chain (the routers' QoS overwrite for observers).

The dashboard's session subscribes to the bridge's joint states with a callback that never
returns, so it stops reading its link; the bridge then sends far more than every buffer on
the way holds (64 KiB samples, BLOCK congestion control like the services' control
streams) to the controller and the dashboard. The router drops what it cannot hand the
dashboard: the controller gets every sample. Without the overwrite the router waits on the
dashboard's face and the controller's stream stops (shown with the overwrite removed).
The router here waits up to 60 s on a blocked face before closing it (zenoh's default is
5 s), so a stall is a stall and not a slow run.
"""

from __future__ import annotations

import json
import threading
from pathlib import Path

import pytest
import zenoh

from services.netutil import free_port
from services.security import generate
from tests.deploy.lab import open_client, router_conf, wait

N = 2000  # x 64 KiB = 125 MiB: more than the sockets' and zenoh's queues hold
KEY = "bc/slow/robot/joint_state"


def _run(folder: Path, overwrite: bool, timeout_s: float) -> tuple[int, int]:
    """(samples the controller got within ``timeout_s``, samples the stuck dashboard saw)."""
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    conf = router_conf(folder, [endpoint], marker=False)
    conf["transport"]["link"]["tx"] = {"queue": {"congestion_control": {
        "block": {"wait_before_close": 60_000_000}}}}  # [us]
    if not overwrite:
        conf["qos"] = {"network": []}
    router = zenoh.open(zenoh.Config.from_json5(json.dumps(conf)))
    release = threading.Event()
    got = [0, 0]
    sessions: list[zenoh.Session] = []
    try:
        bridge, controller, dashboard = (open_client(folder, n, endpoint)
                                         for n in ("bridge", "controller", "dashboard"))
        sessions += [bridge, controller, dashboard]

        def on_controller(_s: zenoh.Sample) -> None:
            got[0] += 1

        def on_dashboard(_s: zenoh.Sample) -> None:
            got[1] += 1
            release.wait()  # stuck: the dashboard's session stops reading its link

        keep = [controller.declare_subscriber(KEY, on_controller),
                dashboard.declare_subscriber(KEY, on_dashboard)]
        pub = bridge.declare_publisher(KEY, congestion_control=zenoh.CongestionControl.BLOCK,
                                       priority=zenoh.Priority.REAL_TIME)
        assert wait(lambda: pub.matching_status.matching)
        payload = bytes(64 * 1024)

        def send() -> None:
            for _ in range(N):
                pub.put(payload)

        sender = threading.Thread(target=send, daemon=True)
        sender.start()
        wait(lambda: got[0] >= N, timeout_s)
        del keep
        return got[0], got[1]
    finally:
        release.set()
        for s in sessions:
            s.close()
        router.close()


@pytest.fixture(scope="module")
def folder(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """One machine's generated credentials."""
    return generate(tmp_path_factory.mktemp("slow"), ["all"])["all"]


def test_a_stuck_dashboard_does_not_stop_the_controllers_stream(folder: Path):
    """Every sample reaches the controller while the dashboard's callback never returns."""
    controller, dashboard = _run(folder, overwrite=True, timeout_s=30.0)
    assert controller == N
    assert dashboard == 1  # it took one, and never came back


def test_without_the_overwrite_the_stuck_dashboard_stalls_the_router(folder: Path):
    """The problem the overwrite solves: with BLOCK to the dashboard too, the stream stops."""
    controller, _ = _run(folder, overwrite=False, timeout_s=3.0)
    assert controller < N
