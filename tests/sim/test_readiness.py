"""On the wall clock a throw starts only once every service of the pipeline is alive.

Issue 26's case: `ballcatch up --clock wall`, then `ballcatch throw` from another shell a few
seconds after "running": once missed with 4 estimates. The estimator, the last service to
come up on a loaded machine, was not alive yet when the simulator began the throw; it joined
in the middle of the flight. The real simulator here, with its participants' liveliness
tokens declared by hand (no other service runs).
"""

from __future__ import annotations

import logging
import threading
import time

import pytest
import zenoh

from ballcatch.throw_client import ThrowFailed, request_throw
from schemas.clock import ClockTick
from schemas.keys import Keys
from services.codec import decode
from services.node import ZenohNode
from services.world import WorldConfig
from services.zenoh_config import ZenohArgs, build_config
from sim_service.config import SimConfig
from sim_service.driver import SimDriver
from sim_service.node import SimNode
from sim_service.throws import ThrowGenerator


@pytest.mark.slow
def test_a_throw_waits_for_missing_services_then_is_refused_naming_them(router: str) -> None:
    keys = Keys("ready")
    node = ZenohNode("sim", ZenohArgs(mode="client", connect=(router,)), keys,
                     logging.getLogger("sim"))
    stop = threading.Event()
    up = threading.Event()

    def simulate() -> None:  # the renderer's GL context belongs to the thread that made it
        driver = SimDriver(SimConfig(), keys, WorldConfig())
        try:
            sim = SimNode(node, driver, ThrowGenerator(world=WorldConfig()),
                          (("bridge", "estimator"),))
            up.set()
            sim.serve_realtime(stop, 1.0, ready_timeout_s=3.0)
        finally:
            driver.core.close()

    runner = threading.Thread(target=simulate, daemon=True)
    runner.start()
    tokens = []
    try:
        with zenoh.open(build_config(ZenohArgs(mode="client", connect=(router,)))) as s:
            assert up.wait(60.0)
            time.sleep(0.5)  # the throw queryable's declaration reaches the router
            t0 = time.monotonic()
            with pytest.raises(ThrowFailed, match=r"not alive after 3 s: \['bridge', "
                                                  r"'estimator'\]; the throw was not started"):
                request_throw(s, keys, seed=3, timeout_s=30.0)
            assert time.monotonic() - t0 >= 2.9  # it waited before refusing
            tokens.append(s.liveliness().declare_token(keys.alive("bridge")))
            with pytest.raises(ThrowFailed, match=r"\['estimator'\]"):
                request_throw(s, keys, seed=3, timeout_s=30.0)

            # the estimator comes up while the throw waits: the throw starts (its episode
            # marker) and its judged result comes back (no other service runs: a miss)
            started = threading.Event()

            def on_tick(sample: zenoh.Sample) -> None:
                if decode(ClockTick, sample.payload.to_bytes()).episode >= 1:
                    started.set()

            early: list[bool] = []

            def late_estimator() -> None:
                time.sleep(1.0)
                early.append(started.is_set())  # started before the estimator was alive?
                tokens.append(s.liveliness().declare_token(keys.alive("estimator")))

            sub = s.declare_subscriber(keys.clock_tick, on_tick)
            threading.Thread(target=late_estimator, daemon=True).start()
            result = request_throw(s, keys, seed=3, timeout_s=90.0)
            assert early == [False]  # it waited for the estimator
            assert started.is_set() and result.seed == 3 and result.throw_id == 1
            assert node.counters["throws_waited"] == 3
            assert node.counters["throws_refused"] == 2
            sub.undeclare()
            for t in tokens:
                t.undeclare()
    finally:
        stop.set()
        runner.join(15.0)
        node.close()
