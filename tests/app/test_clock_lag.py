"""``--clock wall``: a simulator that falls behind the wall clock is named at the console.

The warning is words on the simulator's own health report (``rt_factor_permille``,
``realtime_resync``); the end-to-end case runs the real simulator node on a real Zenoh
router with its step made slower than its period, and reads what the watcher of
``ballcatch up`` says.
"""

from __future__ import annotations

import logging
import threading
import time
from typing import Any

import pytest

from ballcatch.launcher import ClockLagWarning, watch_sim_clock
from schemas.keys import Keys
from services.node import ZenohNode
from services.world import WorldConfig
from services.zenoh_config import ZenohArgs, build_config
from sim_service.config import SimConfig
from sim_service.driver import SimDriver
from sim_service.node import SimNode
from sim_service.throws import ThrowGenerator

ON_PACE = {"rt_factor_permille": 998, "time_scale_permille": 1000, "lag_max_ms": 1}
BEHIND = {"rt_factor_permille": 400, "time_scale_permille": 1000, "lag_max_ms": 120,
          "realtime_resync": 7}


class FakeClock:
    """A monotonic clock the test moves by hand."""

    def __init__(self) -> None:
        self.t = 100.0

    def __call__(self) -> float:
        return self.t


def test_no_line_on_pace_or_in_lockstep() -> None:
    """Keeping up, or a lockstep health report (no pace figures), says nothing."""
    w = ClockLagWarning(clock=FakeClock())
    assert w.line(ON_PACE) is None
    assert w.line({"received": 5}) is None


def test_one_line_suggesting_a_time_scale_then_quiet() -> None:
    """Behind: one line with the pace and a --time-scale that fits; repeated at most every_s."""
    clock = FakeClock()
    w = ClockLagWarning(every_s=30.0, clock=clock)
    line = w.line(BEHIND)
    assert line is not None
    assert "falls behind the wall clock" in line and "40% of its pace" in line
    assert "--time-scale 0.32" in line  # 0.8 x 40 % x 1.0: room to spare
    clock.t += 29.0
    assert w.line(BEHIND) is None  # rate-limited
    clock.t += 2.0
    assert w.line(BEHIND) is not None


def test_a_new_skip_ahead_warns_even_at_pace() -> None:
    """A second whose average pace looks fine but that skipped ahead is behind too."""
    w = ClockLagWarning(clock=FakeClock())
    assert w.line(ON_PACE | {"realtime_resync": 0}) is None
    assert w.line(ON_PACE | {"realtime_resync": 3}) is not None


def test_time_scale_suggestion_is_relative_to_the_one_in_use() -> None:
    """At --time-scale 0.5 and half its pace the fit is 0.8 x 0.5 x 0.5."""
    w = ClockLagWarning(clock=FakeClock())
    line = w.line({"rt_factor_permille": 500, "time_scale_permille": 500})
    assert line is not None and "--time-scale 0.5 " in line and "--time-scale 0.2" in line


@pytest.mark.realtime  # the simulator on the wall clock (forced 2.5x slower than its period)
def test_slow_simulator_is_warned_about(router: str) -> None:
    """The real simulator, its 2 ms step made to take 5 ms: the watcher prints the warning."""
    keys = Keys("lag")
    node = ZenohNode("sim", ZenohArgs(mode="client", connect=(router,)), keys,
                     logging.getLogger("sim"))
    said: list[str] = []
    heard = threading.Event()
    stop = threading.Event()

    def say(line: str) -> None:
        said.append(line)
        heard.set()

    def simulate() -> None:  # the renderer's GL context belongs to the thread that made it
        driver = SimDriver(SimConfig(), keys, WorldConfig())
        advance = driver.advance

        def slow_advance(*args: Any, **kwargs: Any) -> Any:
            time.sleep(0.005)  # the forced slow step (not synchronisation): 2.5x the period
            return advance(*args, **kwargs)

        driver.advance = slow_advance  # type: ignore[method-assign]
        try:
            SimNode(node, driver, ThrowGenerator(world=WorldConfig()),
                    (("bridge",),)).serve_realtime(stop)
        finally:
            driver.core.close()

    watch = watch_sim_clock(build_config(ZenohArgs(mode="client", connect=(router,))), keys,
                            say)
    runner = threading.Thread(target=simulate, daemon=True)
    runner.start()
    try:
        assert heard.wait(60.0), "no warning from the watcher"
    finally:
        stop.set()
        runner.join(10.0)
        watch.close()
        node.close()
    assert "falls behind the wall clock" in said[0] and "Try --time-scale" in said[0]
    assert len(said) == 1  # one line, not one a second
