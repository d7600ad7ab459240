"""A release declared too early, over the real handlers in process (MuJoCo frames).

The vision's held / thrown thresholds are lowered (``throw_depart_sigmas``,
``throw_depart_min_px``) so that the departure test fires in the wind-up, on the ball still
in the glove. The decision is taken back (the ball stayed on the glove), the controller
returns to waiting each time, no hand closes while the pitcher holds the ball, and the hand
reaches the ball's path after the real release.

Several seeds, and what is asserted has margin: the hand's closest approach to the ball
within the palm's half side (5.5 cm; these throws pass about 3 cm from the palm centre),
not the knife-edge of a catch on one throw. (Seed 5200 was missed by 14 cm: the early
INTERCEPTs had chased an estimate of the ball in the glove that the estimator no longer
stood by, and the real release then started from a hand 30 cm low; see
``ControllerCore._observe``.)
"""

from __future__ import annotations

import functools
import inspect
from typing import Any

import pytest

from ballcatch.overrides import Overrides
from ballcatch.workers import close_handlers, make_bus, run_throw
from schemas.estimate import TrajectoryEstimate
from schemas.health import ControllerStatus
from schemas.robot import HandCommand
from schemas.vision import PitcherHandState
from sim_service.judge import Judge

EARLY = (("vision", "throw_depart_sigmas=0.5"), ("vision", "throw_depart_min_px=0.02"))
SEEDS = (5200, 5205, 5210)
# [m] the judge's "intercepted": the ball's centre within the palm square
PALM_HALF_SIDE_M = inspect.signature(Judge).parameters["palm_side"].default / 2


@functools.cache
def _story(seed: int) -> dict[str, Any]:
    """A seeded throw with the early-firing vision: what each service said, and when.

    Each seed's throw runs once per session, whatever order its tests run in.
    """
    bus = make_bus("best", overrides=Overrides(sets=EARLY))
    core = bus.driver.core
    seen: dict[str, Any] = {"declared": [], "withdrawn": [], "phases": [], "closes": [],
                            "free_stable": []}

    def tap(key: str, msg: Any, payload: bytes | None) -> None:
        if isinstance(msg, PitcherHandState):
            if msg.state == "thrown" and msg.release_time not in seen["declared"]:
                seen["declared"].append(msg.release_time)
            if msg.withdrawn_release is not None and (
                    msg.withdrawn_release not in seen["withdrawn"]):
                seen["withdrawn"].append(msg.withdrawn_release)
        elif isinstance(msg, ControllerStatus) and msg.detail:
            seen["phases"].append((msg.stamp, msg.phase))
        elif isinstance(msg, HandCommand) and msg.close:
            seen["closes"].append((msg.stamp, core.truth().ball_held_by_pitcher))
        elif isinstance(msg, TrajectoryEstimate) and msg.free_flight and msg.stable_cov:
            seen["free_stable"].append(msg.release_time)

    bus.taps.append(tap)
    try:
        seen["result"] = run_throw(bus, 0, seed)
    finally:
        close_handlers(bus.handlers)
    seen["true_release"] = core.truth().release_time
    return seen


@pytest.fixture(params=SEEDS)
def story(request: pytest.FixtureRequest) -> dict[str, Any]:
    """The story of one of :data:`SEEDS`."""
    return _story(request.param)


def test_the_early_decisions_are_withdrawn(story: dict[str, Any]) -> None:
    """Declared in the wind-up, taken back; the last declaration is the real release."""
    t_rel = story["true_release"]
    early = [t for t in story["declared"] if t < t_rel - 0.05]
    assert early, story["declared"]  # the knob did make the test fire early
    assert sorted(story["withdrawn"]) == sorted(early)
    # within four frames: the lowered thresholds' re-armed tracker decides the real release
    # one to three frames after it (two was a knife-edge: seed 5205's came at 2.4 frames)
    assert abs(story["declared"][-1] - t_rel) < 4.0 / 112.0


def test_the_controller_returns_to_waiting(story: dict[str, Any]) -> None:
    """INTERCEPT on each early decision, IDLE at each withdrawal, CATCH only on the real one."""
    phases = [p for _, p in story["phases"]]
    n_early = len(story["withdrawn"])
    assert phases[: 2 * n_early + 1] == ["idle"] + ["intercept", "idle"] * n_early
    t_catch = next(t for t, p in story["phases"] if p == "catch")
    assert t_catch > story["true_release"]


def test_no_hand_closes_before_the_ball_left_the_glove(story: dict[str, Any]) -> None:
    """The hand closes only with the ball in flight; no free-flight fit of the glove."""
    assert story["closes"] and not any(held for _, held in story["closes"])
    assert min(t for t, _ in story["closes"]) > story["true_release"]
    assert all(t >= story["true_release"] - 3.0 / 112.0 for t in story["free_stable"])
    assert not story["result"].early_close


def test_the_hand_reaches_the_balls_path(story: dict[str, Any]) -> None:
    """After the withdrawn decisions the hand still meets the ball, well inside the palm."""
    r = story["result"]
    assert r.fault is None
    assert r.outcome in ("caught", "intercepted"), r
    assert r.miss_distance < PALM_HALF_SIDE_M, r.miss_distance
