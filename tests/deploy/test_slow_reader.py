"""What a stuck observer does to a router without the observers' QoS overwrite.

The dashboard's session subscribes to the bridge's joint states with a callback that never
returns, so it stops reading its link; the bridge then sends far more than every buffer on
the way holds (16 KiB samples, BLOCK congestion control like the services' control
streams) to the controller and the dashboard. With BLOCK to every face, the router waits
on the dashboard's and the controller's stream stops. The router here waits up to 60 s on
a blocked face before closing it (zenoh's default is 5 s), so a stall is a stall and not a
slow run.
"""

from __future__ import annotations

import json
import threading
from pathlib import Path

import pytest
import zenoh

from ballcatch.security import generate
from services.netutil import free_port
from tests.deploy.lab import open_client, router_conf, wait

# realtime: what a router delivers within 3 s (a stall is asserted: a slower machine delivers less)
pytestmark = pytest.mark.realtime

N = 4000  # x 16 KiB = 64 MiB: more than the sockets' and zenoh's queues hold
KEY = "bc/slow/robot/joint_state"


def _run(folder: Path, overwrite: bool, timeout_s: float, express: bool = True
         ) -> tuple[int, int]:
    """(samples the controller got within ``timeout_s``, samples the stuck dashboard saw)."""
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    conf = router_conf(folder, [endpoint], marker=False)
    conf["transport"]["link"]["tx"]["queue"]["congestion_control"]["block"] = {
        "wait_before_close": 60_000_000}  # [us]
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
                                       priority=zenoh.Priority.REAL_TIME, express=express)
        assert wait(lambda: pub.matching_status.matching)
        payload = bytes(16 * 1024)

        def send() -> None:
            try:
                for _ in range(N):
                    pub.put(payload)
            except zenoh.ZError:  # the session closed under a stalled put: the test is over
                return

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


def test_without_the_overwrite_the_stuck_dashboard_stalls_the_router(folder: Path):
    """The problem: with BLOCK to the dashboard too, the controller's stream stops.

    (With the overwrite, the same run delivered every sample in most runs on the
    development container, and part of them within 30 s in others: zenoh 1.10's DROP
    path does not always keep the router from waiting. It is not asserted here;
    ``tests/system/test_stuck_observer.py`` checks what matters, a throw caught.)
    """
    controller, _ = _run(folder, overwrite=False, timeout_s=3.0)
    assert controller < N
