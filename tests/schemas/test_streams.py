"""The stream table agrees with what the services really subscribe to and who sends it."""

from __future__ import annotations

import pytest

from schemas.keys import Keys
from schemas.streams import (
    IDENTITIES,
    PARTICIPANTS,
    PUBSUB,
    QOS_CLASSES,
    STREAMS,
    stream,
    writers_of,
)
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


def _helper_tails() -> dict[str, str]:
    """Every key of :class:`Keys` (a method: for every identity), as tail -> helper."""
    import inspect

    k = Keys("r")
    out: dict[str, str] = {}
    for name, attr in inspect.getmembers(Keys):
        if name.startswith("_") or name == "robot":
            continue
        if isinstance(attr, property):
            out[getattr(k, name).split("/", 2)[2]] = name
        elif callable(attr):
            for ident in IDENTITIES:
                out[getattr(k, name)(ident).split("/", 2)[2]] = f"{name}({ident})"
    return out


def test_every_key_helper_is_a_stream_and_every_stream_has_one():
    """A ``Keys`` tail is a stream's (or a wildcard over a family); each stream has a helper.

    A method gives a key for every identity: those that are no stream (``health/operator``)
    are not asked for; the wildcards are the families' patterns.
    """
    tails = {s.tail for s in STREAMS}
    families = {s.family for s in STREAMS if s.family}
    helpers = _helper_tails()
    props = {t for t, h in helpers.items() if "(" not in h}
    assert props <= tails | families, sorted(props - tails - families)
    assert {t for t in helpers if "(" in helpers[t] and t in tails}, "methods name streams"
    assert tails <= set(helpers), sorted(tails - set(helpers))


def test_every_published_stream_has_a_message_type_and_a_qos_class():
    """A pub/sub stream names what it carries and its QoS; a query or a token does not."""
    for s in STREAMS:
        assert s.qos in QOS_CLASSES, s.tail
        assert (s.message is not None) == (s.kind == PUBSUB), s.tail
    by_family: dict[str, set[type]] = {}
    for s in STREAMS:
        if s.message is not None:
            by_family.setdefault(s.pattern, set()).add(s.message)
    assert all(len(v) == 1 for v in by_family.values()), by_family


def test_message_types_and_qos_are_the_tables():
    """``ballcatch topics`` decodes and every publisher declares as the table says."""
    from ballcatch.topics import MESSAGE_TYPES, message_type
    from services.qos import CLASSES, FRAMES_LOCKSTEP, qos_for

    for s in STREAMS:
        key = s.key("smartsix")
        assert message_type(key) is s.message, s.tail
        if s.message is not None:
            assert MESSAGE_TYPES[s.pattern] is s.message
        assert qos_for(key) == CLASSES[s.qos], s.tail
    assert qos_for(Keys("smartsix").camera_frame, lockstep=True) == FRAMES_LOCKSTEP
    assert qos_for("bc/robot/health/sim") == CLASSES["data"]  # no substring of the robot's
