"""The secured system under attack: a stuck observer, and every other identity commanding.

One secured one-machine system (the router with the generated access control and QoS,
every service a process logging in) serves two throws of the same seed, which lockstep
makes identical when nothing interferes:

- a session with the dashboard's credentials subscribes to everything the dashboard may
  read and blocks forever in its first callback (its session stops reading its link): the
  router drops what it cannot hand it instead of waiting, so the throw is caught, no fault;
- sessions of the estimator, vision, dashboard and operator identities spray, all through
  the throw, joint and hand commands and servo references claiming the controller's and the
  bridge's names, on the exact keys and as wildcards: the throw is the first one exactly
  (same miss distance, same catch time), so the robot never took one of them.
(``tests/deploy/test_slow_reader.py`` shows the stall without the router's overwrite.)
"""

from __future__ import annotations

import json
import threading
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import pytest
import zenoh

from ballcatch.launcher import Launch, ServiceSpec, start_router, start_services
from ballcatch.security import generate
from ballcatch.throw_client import request_throw, wait_alive
from schemas.keys import Keys
from schemas.robot import HandCommand, JointCommand
from schemas.streams import PUBSUB, STREAMS
from schemas.throw import ThrowResult
from services.netutil import free_port
from tests.deploy.lab import open_client, variants

SERVICES = ("sim", "bridge", "vision", "estimator", "controller")
SEED = 0


@dataclass
class Secured:
    """The running system."""

    folder: Path
    endpoint: str
    operator: zenoh.Session

    def throw(self) -> ThrowResult:
        """One throw of ``SEED``."""
        return request_throw(self.operator, Keys("smartsix"), seed=SEED, timeout_s=240.0)


@pytest.fixture(scope="module")
def system(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Secured]:
    """Router and services from generated credentials, on a free port."""
    tmp = tmp_path_factory.mktemp("secured")
    folder = generate(tmp / "secrets", ["all"])["all"]
    port = free_port()
    endpoint = f"tcp/127.0.0.1:{port}"
    conf = json.loads((folder / "router.json5").read_text())
    conf["listen"] = {"endpoints": [endpoint]}
    # a router waits this long on a blocked face before closing it (zenoh: 5 s): a stall on
    # the stuck face would outlast the simulator's acknowledgement timeout below
    conf["transport"]["link"]["tx"]["queue"]["congestion_control"]["block"] = {
        "wait_before_close": 60_000_000}  # [us]
    router_file = tmp / "router.json5"
    router_file.write_text(json.dumps(conf))
    run = tmp / "run"
    run.mkdir()
    launch = Launch(run)
    operator = None
    try:
        start_router(launch, "127.0.0.1", port, ["--config", str(router_file)], listen=False)
        # a long acknowledgement timeout: a busy machine loses no participant, a stalled
        # router (60 s) still does
        spec = ServiceSpec(endpoint, configs={n: folder / f"{n}.json5" for n in SERVICES},
                           extra={"sim": ["--ack-timeout", "30"]})
        start_services(launch, spec, SERVICES)
        operator = open_client(folder, "operator", endpoint)
        wait_alive(operator, Keys("smartsix"), list(SERVICES), timeout_s=120.0)
        yield Secured(folder, endpoint, operator)
    finally:
        if operator is not None:
            operator.close()
        launch.stop()


@pytest.fixture(scope="module")
def stuck_throw(system: Secured) -> ThrowResult:
    """The throw with the dashboard's session stuck all along."""
    stuck = open_client(system.folder, "dashboard", system.endpoint)
    release = threading.Event()
    seen = [0]

    def never_returns(_s: zenoh.Sample) -> None:
        seen[0] += 1
        release.wait()

    keep = [stuck.declare_subscriber(s.read_key("smartsix"), never_returns)
            for s in STREAMS if s.kind == PUBSUB and "dashboard" in s.readers]
    try:
        result = system.throw()
        assert seen[0] >= 1  # it did get stuck
        return result
    finally:
        release.set()
        del keep
        stuck.close()


@pytest.mark.slow
def test_a_stuck_dashboard_does_not_stop_a_throw(stuck_throw: ThrowResult):
    """Seed 0 is caught, fault-free, with the dashboard's session stuck all along."""
    assert stuck_throw.fault is None, stuck_throw.fault
    assert stuck_throw.outcome == "caught", stuck_throw


@pytest.mark.slow
def test_commands_from_every_other_identity_never_reach_the_robot(system: Secured,
                                                                  stuck_throw: ThrowResult):
    """The same throw under a stream of forged commands is the clean one exactly."""
    names = ("estimator", "vision", "dashboard", "operator")
    sprayers = [open_client(system.folder, n, system.endpoint) for n in names]
    stop = threading.Event()
    sent = [0]
    cmd = JointCommand(source="controller", seq=10**9, stamp=0.5, step=250,
                       q_ref=(0.0, 0.6, 0.0, 0.0, 0.0, 0.0, 0.0), qd_ref=(0.0,) * 7)
    hand = HandCommand(source="controller", seq=10**9, stamp=0.5, close=True)
    ref = cmd.model_copy(update={"source": "bridge"})
    keys = [(k, cmd) for k in variants("bc/smartsix/robot/joint_cmd")]
    keys += [(k, hand) for k in variants("bc/smartsix/hand/cmd")]
    keys += [(k, ref) for k in variants("bc/smartsix/sim/joint_ref")]

    def spray() -> None:
        i = 0
        while not stop.is_set():
            for s in sprayers:
                for k, m in keys:
                    try:
                        s.put(k, m.model_copy(update={"seq": 10**9 + i}).model_dump_json())
                    except zenoh.ZError:  # closing
                        return
                    i += 1
            sent[0] = i
            stop.wait(0.005)

    th = threading.Thread(target=spray, daemon=True)
    th.start()
    try:
        attacked = system.throw()
    finally:
        stop.set()
        th.join(timeout=5)
        for s in sprayers:
            s.close()
    assert sent[0] > 1000
    assert attacked.fault is None, attacked.fault
    assert (attacked.outcome, attacked.miss_distance, attacked.catch_time_error) == (
        stuck_throw.outcome, stuck_throw.miss_distance, stuck_throw.catch_time_error)
