"""A release declared too early, over the real handlers in process (MuJoCo frames).

The vision's held / thrown thresholds are lowered (``throw_depart_sigmas``,
``throw_depart_min_px``) so that the departure test fires in the wind-up, on the ball still
in the glove. The decision is taken back (the ball stayed on the glove), the controller
returns to waiting each time, and the real release is caught; no hand closes while the
pitcher holds the ball.
"""

from __future__ import annotations

from typing import Any

import pytest

from ballcatch.campaign import Overrides, close_handlers, make_bus, run_throw
from schemas.estimate import TrajectoryEstimate
from schemas.health import ControllerStatus
from schemas.robot import HandCommand
from schemas.vision import PitcherHandState

EARLY = (("vision", "throw_depart_sigmas=0.5"), ("vision", "throw_depart_min_px=0.02"))


@pytest.fixture(scope="module")
def story() -> dict[str, Any]:
    """One seeded throw with the early-firing vision: what each service said, and when."""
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
        seen["result"] = run_throw(bus, 0, 5200)
    finally:
        close_handlers(bus.handlers)
    seen["true_release"] = core.truth().release_time
    return seen


def test_the_early_decisions_are_withdrawn(story: dict[str, Any]) -> None:
    """Declared in the wind-up, taken back; the last declaration is the real release."""
    t_rel = story["true_release"]
    early = [t for t in story["declared"] if t < t_rel - 0.05]
    assert early, story["declared"]  # the knob did make the test fire early
    assert sorted(story["withdrawn"]) == sorted(early)
    assert abs(story["declared"][-1] - t_rel) < 2.0 / 112.0


def test_the_controller_returns_to_waiting(story: dict[str, Any]) -> None:
    """INTERCEPT on each early decision, IDLE at each withdrawal, CATCH only on the real one."""
    phases = [p for _, p in story["phases"]]
    n_early = len(story["withdrawn"])
    assert phases[: 2 * n_early + 1] == ["idle"] + ["intercept", "idle"] * n_early
    t_catch = next(t for t, p in story["phases"] if p == "catch")
    assert t_catch > story["true_release"]


def test_no_hand_closes_before_the_ball_left_the_glove(story: dict[str, Any]) -> None:
    """The close comes once, with the ball in flight, and the throw is caught."""
    assert story["closes"] and not any(held for _, held in story["closes"])
    assert min(t for t, _ in story["closes"]) > story["true_release"]
    assert all(t >= story["true_release"] - 3.0 / 112.0 for t in story["free_stable"])
    assert story["result"].outcome == "caught"
