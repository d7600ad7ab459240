"""One builder per service: the table, the derived rounds, overrides reaching each handler."""

from __future__ import annotations

import pytest

from ballcatch.builders import BUILDERS, builder, lockstep_rounds, service_config, split_overrides
from ballcatch.overrides import Overrides
from ballcatch.workers import build_handlers, close_handlers
from schemas.errors import ConfigError
from schemas.keys import Keys
from services.world import Ball, WorldConfig

KEYS = Keys("builders")


def test_every_builder_has_the_same_shape() -> None:
    """NAME matches the table, the handler's rounds exist, base configs validate."""
    for name in BUILDERS:
        b = builder(name)
        assert name == b.NAME
        assert b.__name__ == BUILDERS[name]  # the registry's builder module
        assert b.HANDLER.rounds and all(r >= 0 for r in b.HANDLER.rounds)
        for profile in ("best", "paper"):
            assert isinstance(b.base_config(profile), b.CONFIG)


def test_rounds_come_from_the_handlers() -> None:
    """Round i holds the services whose handler runs in i, in the table's order."""
    rounds = lockstep_rounds()
    for name in BUILDERS:
        for i, members in enumerate(rounds):
            assert (name in members) == (i in builder(name).HANDLER.rounds)
    assert rounds[0].index("c4g_emulator") < rounds[0].index("bridge")


def test_profiles_pick_the_estimator_and_the_controller() -> None:
    """The paper profile is the paper's estimator and gains; best is this project's."""
    assert service_config("estimator", "paper").method == "paper"
    assert service_config("estimator", "best").method == "best"
    assert service_config("controller", "paper").profile == "paper"
    assert service_config("controller", "best").stability_test == "cov"


def test_set_and_world_reach_the_in_process_handlers() -> None:
    """--set NAME.FIELD=VALUE changes that service's config; --world-set every handler's world."""
    ov = Overrides(world_set=("ball.drag_k=0.03",),
                   sets=(("estimator", "drag=off"), ("controller", "hand_close_time=0.2")))
    handlers = build_handlers(KEYS, "best", overrides=ov)
    try:
        by = {h.name: h for h in handlers}
        assert by["estimator"].cfg.drag == "off"
        assert by["controller"].cfg.hand_close_time == 0.2
        assert by["controller"].cfg.stability_test == "cov"  # the rest is the profile's
        want = WorldConfig(ball=Ball(drag_k=0.03))
        assert by["estimator"].world == want and by["controller"].world == want
    finally:
        close_handlers(handlers)


def test_bad_overrides_are_named() -> None:
    """An unknown service, a field without a service, an unknown field: each named."""
    with pytest.raises(ConfigError, match=r"SERVICE\.FIELD=VALUE"):
        split_overrides(["drag=off"], tuple(BUILDERS))
    with pytest.raises(ConfigError, match="nosuch"):
        split_overrides(["nosuch.x=1"], tuple(BUILDERS))
    with pytest.raises(ConfigError, match="bogus"):
        Overrides(sets=(("estimator", "bogus=1"),)).config("estimator", "best")
    with pytest.raises(ConfigError, match="gravity"):
        Overrides(world_set=("gravity=1",)).world()
