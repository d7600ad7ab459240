"""The lab's delays in lockstep, end to end: a delayed message arrives exactly that late.

One throw in one process (``InProcessBus``, the services' handlers and the simulator) with
the camera and the lab link delayed (``camera_latency_ms``, ``link_latency_ms``): every
frame reaches the vision service, every measurement the estimator and the controller,
exactly that many control steps after it was published, in the round it would have reached
them undelayed; the same throw over Zenoh (separate processes, lockstep) gives the same
result, with jitter too.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import pytest

from ballcatch.campaign import multi_process_results
from ballcatch.inprocess import InProcessBus
from ballcatch.workers import build_handlers
from schemas.keys import Keys
from services.world import WorldConfig
from sim_service.conditions import ConditionedThrows, Conditions
from sim_service.config import SimConfig
from sim_service.driver import SimDriver

SEED = 1003
KEYS = Keys("smartsix")


def _run(conditions: Conditions) -> tuple[Any, dict[tuple[str, str, int], tuple[int, int]],
                                          dict[tuple[str, int], tuple[int, int]]]:
    """One throw; (result, (reader, key, seq) -> (step, round) delivered, published)."""
    bus = InProcessBus(SimDriver(SimConfig(), KEYS, WorldConfig()), build_handlers(KEYS, "best"))
    published: dict[tuple[str, int], tuple[int, int]] = {}
    delivered: dict[tuple[str, str, int], tuple[int, int]] = {}
    bus.taps.append(lambda k, m, p: published.setdefault((k, m.seq), bus._now))
    for h in bus.handlers:
        def on_message(key: str, msg: Any, payload: bytes | None, h: Any = h,
                       inner: Any = h.on_message) -> None:
            delivered.setdefault((h.name, key, msg.seq), bus._now)
            inner(key, msg, payload)
        h.on_message = on_message  # type: ignore[method-assign]
    result = bus.run_episode(ConditionedThrows(conditions, world=WorldConfig()).sample(SEED))
    return result, delivered, published


def _lags(delivered: dict[tuple[str, str, int], tuple[int, int]],
          published: dict[tuple[str, int], tuple[int, int]], reader: str,
          key: str) -> list[tuple[int, int, int]]:
    """(steps later, published round, delivered round) of each message of key to reader."""
    return [(d[0] - published[(k, s)][0], published[(k, s)][1], d[1])
            for (r, k, s), d in delivered.items() if r == reader and k == key]


@pytest.mark.slow
def test_a_delayed_message_arrives_exactly_that_many_steps_later() -> None:
    """Camera 8 ms = 4 steps, link 6 ms = 3 steps; undelayed: the same step, the next round."""
    _, d0, p0 = _run(Conditions())
    result, d, p = _run(Conditions(camera_latency_ms=8.0, link_latency_ms=6.0))
    checks = [("vision", KEYS.camera_frame, 4), ("estimator", KEYS.ball, 3),
              ("controller", KEYS.ball, 3), ("controller", KEYS.pitcher, 3),
              ("vision", KEYS.estimate, 3), ("vision", KEYS.joint_state, 3),
              ("controller", KEYS.joint_state, 0), ("controller", KEYS.estimate, 0)]
    for reader, key, steps in checks:
        undelayed, delayed = _lags(d0, p0, reader, key), _lags(d, p, reader, key)
        assert len(undelayed) > 5 and len(delayed) > 5, (reader, key)
        # undelayed: in the first round after the one it was published in (the
        # simulator's frames, published before round 0, in round 0); delayed: `steps`
        # steps later, in that same round
        assert {(lag, got - pub) for lag, pub, got in undelayed} == {(0, 1)}, (reader, key)
        assert {(lag, got - pub) for lag, pub, got in delayed} == {(steps, 1)}, (reader, key)
    assert result.outcome in ("caught", "intercepted", "missed")


@pytest.mark.slow
def test_delays_over_zenoh_give_the_one_process_result(tmp_path: Path) -> None:
    """The lab's delays with jitter: separate processes in lockstep equal one process."""
    text = "{camera_latency_ms: [3.0, 7.0], link_latency_ms: 1.0, latency_jitter_ms: 4.0}"
    path = tmp_path / "lab.json5"
    path.write_text(text)
    from sim_service.conditions import load_conditions

    in_process, _, _ = _run(load_conditions(path))
    (mp,) = multi_process_results([SEED], "best", None, tmp_path / "mp", conditions=path)
    a, b = in_process.model_dump(), mp.model_dump()
    for volatile in ("stamp", "seq", "source", "session", "throw_id"):
        a.pop(volatile), b.pop(volatile)
    assert a == b
    assert a["conditions"]["latency_jitter_ms"] == 4.0
    undelayed, _, _ = _run(Conditions())  # the delays did change this throw: not a no-op
    assert undelayed.miss_distance != in_process.miss_distance
