"""The stream table agrees with what the services really subscribe to and who sends it."""

from __future__ import annotations

import pytest

from schemas.keys import Keys
from schemas.streams import IDENTITIES, PARTICIPANTS, PUBSUB, STREAMS, stream, writers_of
from services.process import base_parser


def _handler(name: str):  # type: ignore[no-untyped-def]
    import importlib

    mod = importlib.import_module({"bridge": "robot_bridge.__main__",
                                   "estimator": "estimator_service.__main__",
                                   "controller": "controller_service.__main__",
                                   "vision": "vision_service.__main__"}[name])
    ns = base_parser(name).parse_args([])
    ns.profile = None  # (the controller's own flag)
    return mod.make(ns, Keys("t"))


@pytest.mark.parametrize("name", ["bridge", "estimator", "controller", "vision"])
def test_every_subscription_is_a_stream_the_service_reads(name: str):
    """Each subscription is a stream the service reads; the sources it takes are writers."""
    for sub in _handler(name).subscriptions():
        s = stream(sub.key.split("/", 2)[2])
        assert s is not None and s.kind == PUBSUB, sub.key
        assert name in s.readers, (name, sub.key)
        assert sub.sources is None or set(sub.sources) <= set(s.writers), (sub.key, sub.sources)


def test_the_dashboard_reads_only_table_streams():
    """The dashboard's subscriptions are all streams it is a reader of."""
    import rerun as rr

    from ballcatch.dashboard import DashboardRecorder

    rec = DashboardRecorder(Keys("t"), rr.RecordingStream("streams-test"))
    for sub in rec.subscriptions():
        s = stream(sub.key.split("/", 2)[2])
        assert s is not None and "dashboard" in s.readers, sub.key


def test_identities_and_participants_match_the_launcher():
    """Every service the launcher starts is an identity; the rounds' members participate."""
    from ballcatch.builders import lockstep_rounds
    from ballcatch.topology import SERVICE_MODULES

    assert set(SERVICE_MODULES) <= set(IDENTITIES)
    assert {p for r in lockstep_rounds() for p in r} == set(PARTICIPANTS)


def test_each_key_has_one_entry_and_writers():
    """A key is described once, and every stream but the unread ones has a reader."""
    tails = [s.tail for s in STREAMS]
    assert len(tails) == len(set(tails))
    assert all(s.writers for s in STREAMS)
    assert writers_of("bc/smartsix/robot/joint_cmd") == ("controller",)
    assert writers_of("bc/smartsix/robot/*") is None
    assert writers_of("elsewhere") is None
