"""Frames are not rendered while the controller holds a caught ball, and no outcome moves.

In its phases hold and return the controller reads nothing of the vision
(``controller_service.phases``), so the simulator renders no frame from the ball's arrival
on once the controller reports one of them (``CameraConfig.render_while_holding``, off by
default). The same seeded throw with the frames rendered gives the same result.
"""

from __future__ import annotations

from typing import Any

import pytest

from ballcatch.inprocess import InProcessBus
from ballcatch.workers import build_handlers
from schemas.camera import CameraFrameHeader
from schemas.health import ControllerStatus
from schemas.keys import Keys
from schemas.throw import ThrowResult
from services.world import WorldConfig
from sim_service.conditions import ConditionedThrows
from sim_service.config import CameraConfig, SimConfig
from sim_service.driver import HOLDING_PHASES, SimDriver

SEED = 1003


def _throw(render_while_holding: bool) -> tuple[ThrowResult, list[tuple[str, float]]]:
    keys = Keys("smartsix")
    cfg = SimConfig(camera=CameraConfig(render_while_holding=render_while_holding))
    bus = InProcessBus(SimDriver(cfg, keys, WorldConfig()), build_handlers(keys, "best"))
    events: list[tuple[str, float]] = []

    def tap(key: str, msg: Any, payload: bytes | None) -> None:
        if isinstance(msg, CameraFrameHeader):
            events.append(("frame", msg.stamp))
        elif isinstance(msg, ControllerStatus):
            events.append((msg.phase, msg.stamp))

    bus.taps.append(tap)
    result = bus.run_episode(ConditionedThrows(world=WorldConfig()).sample(SEED))
    return result, events


def _fields(r: ThrowResult) -> dict[str, Any]:
    d = r.model_dump()
    for volatile in ("stamp", "seq", "source", "session"):
        d.pop(volatile)
    return d


@pytest.mark.slow
def test_no_frame_after_the_catch_and_the_same_result() -> None:
    """No frame after arrival and the first hold status; the result as with the frames."""
    lean, ev_lean = _throw(False)
    full, ev_full = _throw(True)
    assert lean.outcome == "caught"
    assert _fields(lean) == _fields(full)
    hold_at = min(t for kind, t in ev_lean if kind == "hold")
    after = [t for kind, t in ev_lean if kind == "frame" and t > max(hold_at, lean.arrival_time)]
    assert after == []
    # with the frames rendered the camera goes on to the end of the episode
    frames_full = [t for kind, t in ev_full if kind == "frame"]
    assert max(frames_full) > lean.arrival_time + 0.4
    assert len(frames_full) > len([1 for kind, _ in ev_lean if kind == "frame"]) + 40


def test_holding_and_returning_read_no_vision() -> None:
    """From hold and return, the next phase does not depend on what the vision gives.

    Every event that comes from the ball's measurements, the pitcher tracker or the
    estimates is toggled; only time, the arm's rest and the joint states may decide. This
    is what lets the simulator stop the camera in these phases.
    """
    import itertools
    from dataclasses import fields

    from controller_service.phases import Phase, PhaseEvents, next_phase

    assert (Phase.HOLD.value, Phase.RETURN.value) == HOLDING_PHASES  # the sim's copy of them
    own = {"catch_time_passed", "hold_done", "return_done", "joint_stale", "at_rest"}
    seen = [f.name for f in fields(PhaseEvents) if f.name not in own]
    assert "estimate_stable" in seen and "measurement_stale" in seen
    for phase in (Phase.HOLD, Phase.RETURN):
        for base in itertools.product((False, True), repeat=len(own)):
            ref = next_phase(phase, PhaseEvents(**dict(zip(sorted(own), base, strict=True))))
            for vis in itertools.product((False, True), repeat=len(seen)):
                ev = PhaseEvents(**dict(zip(sorted(own), base, strict=True)),
                                 **dict(zip(seen, vis, strict=True)))
                assert next_phase(phase, ev) is ref, (phase, ev)
