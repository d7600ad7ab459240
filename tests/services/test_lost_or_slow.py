"""The lockstep master tells a lost participant from one it cannot see (a stalled router)."""

from __future__ import annotations

import pytest

from services.lockstep import LockstepMaster


@pytest.mark.parametrize(("seen", "state"), [
    ({"sim", "bridge", "vision"}, "present"),
    ({"sim", "bridge"}, "gone"),
    ({"sim"}, "unknown"),  # only its own token: the query never went through the router
    (set(), "unknown"),
])
def test_the_state_of_a_silent_participant(make_node, seen: set[str], state: str):
    """Present, gone, or unknown when no other token came back (slow, not declared gone)."""
    master = LockstepMaster(make_node("sim"), (("bridge", "vision"),))
    master.alive = lambda timeout_s=1.0: set(seen)  # type: ignore[method-assign]
    got = master._state_of("vision")
    assert got.startswith({"present": "its liveliness token is present",
                           "gone": "its process is gone",
                           "unknown": "unknown"}[state]), got
