"""Every identity attacks every stream it does not own, on one router and across two.

The control PC's and the vision PC's routers, linked by mutual TLS on loopback, run from
the generated files; each identity's session subscribes to what it may read and answers
the queries it may answer. An attacker then sends, on every key it does not write, the
exact key and its wildcard forms (``*``, ``**``, ``$*``, prefix, infix) as puts, deletes,
queries, queryables and liveliness tokens. A marker sent after the attack on the same
session (same link, same priority: delivered after it) bounds each wait. Nothing may reach
anyone; the owners' own traffic still does.
"""

from __future__ import annotations

import json
from collections.abc import Iterator
from pathlib import Path

import pytest
import zenoh

from ballcatch.security import crosses, generate
from schemas.streams import PUBSUB, QUERY, STREAMS, TOKEN, Stream
from services.netutil import free_port
from tests.deploy.lab import (
    MARK,
    ROBOT,
    Lab,
    Member,
    Tap,
    key,
    open_client,
    open_router,
    variants,
    wait,
)

LABELS = ["sim", "bridge", "estimator", "controller", "dashboard", "c4g_emulator", "operator",
          "vision", "vision-pc/operator"]


@pytest.fixture(scope="module")
def lab(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Lab]:
    """The two routers and every identity's session, for the whole module."""
    folders = generate(tmp_path_factory.mktemp("secrets"))
    lab = Lab(folders)
    yield lab
    lab.close()


def _foreign(m: Member, kind: str) -> list[Stream]:
    return [s for s in STREAMS if s.kind == kind and m.name not in s.writers]


def _reaches(writer: Member, reader: Member, s: Stream) -> bool:
    """Whether ``reader`` may legitimately get ``writer``'s traffic on ``s``."""
    if reader.name not in s.readers or writer.name not in s.writers:
        return False
    return writer.role == reader.role or (crosses(writer.role, "control-pc", writer.name, s)
                                          and crosses(reader.role, "control-pc", reader.name, s))


def test_zenoh_acl_applies_a_rule_only_to_keys_it_includes(tmp_path: Path):
    """Zenoh 1.10's semantics that the generated ACL rests on, shown on a bare router.

    An allow rule on the exact ``robot/joint_cmd`` lets the exact put through and no
    wildcard put that reaches it (``robot/*``, ``bc/**``, ``joint_c$*``): a rule applies to
    a message only when its key expression includes the message's. The old scheme (allow
    ``bc/**``, deny the exact key) therefore let every wildcard through to the subscriber.
    """
    exact = f"bc/{ROBOT}/robot/joint_cmd"
    wild = [f"bc/{ROBOT}/robot/*", "bc/**", f"bc/{ROBOT}/robot/joint_c$*"]
    mark = f"{MARK}/semantics"
    (tmp_path / "d.txt").write_text("w:pw\nr:pr\n")

    def run(rules: list[dict[str, object]]) -> list[str]:
        """Put the wildcards, the exact key and a marker; return what the reader got."""
        port = free_port()
        writer = [*rules, {"id": "mark", "permission": "allow", "messages": ["put"],
                           "flows": ["ingress"], "key_exprs": [mark]}]
        reader = {"id": "read", "permission": "allow", "flows": ["ingress", "egress"],
                  "messages": ["put", "delete", "declare_subscriber"], "key_exprs": ["bc/**"]}
        conf = {"mode": "router", "listen": {"endpoints": [f"tcp/127.0.0.1:{port}"]},
                "scouting": {"multicast": {"enabled": False}},
                "transport": {"auth": {"usrpwd": {"user": "x", "password": "y",
                                                  "dictionary_file": str(tmp_path / "d.txt")}}},
                "access_control": {
                    "enabled": True, "default_permission": "deny", "rules": [*writer, reader],
                    "subjects": [{"id": "w", "usernames": ["w"]}, {"id": "r", "usernames": ["r"]}],
                    "policies": [{"rules": [r["id"] for r in writer], "subjects": ["w"]},
                                 {"rules": ["read"], "subjects": ["r"]}]}}
        router = zenoh.open(zenoh.Config.from_json5(json.dumps(conf)))
        sessions: list[zenoh.Session] = []
        try:
            for user, pw in (("w", "pw"), ("r", "pr")):
                c = {"mode": "client", "connect": {"endpoints": [f"tcp/127.0.0.1:{port}"]},
                     "scouting": {"multicast": {"enabled": False}},
                     "transport": {"auth": {"usrpwd": {"user": user, "password": pw}}}}
                sessions.append(zenoh.open(zenoh.Config.from_json5(json.dumps(c))))
            w, r = sessions
            tap = Tap()
            subs = [r.declare_subscriber("bc/**", tap.on_sample)]
            # the subscription is in place once a marker put gets through
            assert wait(lambda: w.put(mark, b"ready") or tap.wait_tag(b"ready", 0.1))
            for k in [*wild, exact, mark]:
                w.put(k, k.encode())
            assert tap.wait_tag(mark.encode())
            for sub in subs:
                sub.undeclare()
            return [t.decode() for k, _, t in tap.got if k != mark and t != b"ready"]
        finally:
            for x in sessions:
                x.close()
            router.close()

    allow_exact = [{"id": "own", "permission": "allow", "messages": ["put"],
                    "flows": ["ingress"], "key_exprs": [exact]}]
    assert run(allow_exact) == [exact]
    old = [{"id": "all", "permission": "allow", "messages": ["put"], "flows": ["ingress"],
            "key_exprs": ["bc/**"]},
           {"id": "deny", "permission": "deny", "messages": ["put"], "flows": ["ingress"],
            "key_exprs": [exact]}]
    # the bypass of issue 14: the deny on the exact key never applies to these
    assert run(old) == wild


def test_owners_get_through_on_both_routers(lab: Lab):
    """Every writer's put reaches every legitimate reader, here and across the link."""
    sent: list[tuple[Member, Member, bytes]] = []
    for w in lab.members.values():
        for s in STREAMS:
            if s.kind != PUBSUB or w.name not in s.writers:
                continue
            tag = f"legit:{w.label}:{s.tail}".encode()
            # as the services do: a declared publisher, which sends only once it has been
            # told of a matching subscriber (so the writer must be told of its readers)
            pub = w.session.declare_publisher(key(s))
            if any(_reaches(w, r, s) and r is not w for r in lab.members.values()):
                assert wait(lambda pub=pub: pub.matching_status.matching), (w.label, s.tail)
            pub.put(tag)
            pub.undeclare()
            sent += [(w, r, tag) for r in lab.members.values() if _reaches(w, r, s)]
    missing = [(w.label, r.label, t) for w, r, t in sent if not r.tap.wait_tag(t, 5.0)]
    assert not missing
    for r in lab.members.values():  # and nobody got what it may not read
        for k, _, t in r.tap.tagged(b"legit:"):
            label, tail = t.decode().split(":")[1:]
            s = next(x for x in STREAMS if x.tail == tail)
            assert _reaches(lab.members[label], r, s), (r.label, k, t)


def test_owners_answer_queries_and_declare_tokens(lab: Lab):
    """The operator starts throws, vision asks the bridge's clock, the simulator sees tokens."""
    op, vision, sim = lab.members["operator"], lab.members["vision"], lab.members["sim"]

    def answers(m: Member, k: str) -> list[bytes]:
        return [r.ok.payload.to_bytes() for r in m.session.get(k, timeout=5) if r.ok is not None]

    # a queryable on the other host is reached once its declaration has crossed both
    # routers (in a shuffled order this test may be the lab's first): ask until it answers
    for m, k, want in ((op, f"bc/{ROBOT}/sim/throw", b"legit:sim"),
                       (vision, f"bc/{ROBOT}/time/sync/bridge", b"legit:bridge"),
                       (op, f"bc/{ROBOT}/test/echo", b"legit:vision-pc/operator")):
        assert wait(lambda m=m, k=k, want=want: want in answers(m, k), 20.0), (m.label, k)
    assert answers(op, f"bc/{ROBOT}/sim/throw") == [b"legit:sim"]
    assert answers(vision, f"bc/{ROBOT}/time/sync/bridge") == [b"legit:bridge"]
    tokens = [m.session.liveliness().declare_token(f"bc/{ROBOT}/alive/{m.name}")
              for m in lab.members.values() if m.name not in ("operator",)]
    try:
        expected = {f"bc/{ROBOT}/alive/{m.name}" for m in lab.members.values()
                    if m.name != "operator"}
        for reader in (sim, op):
            def seen(r: Member = reader) -> bool:
                return {str(x.ok.key_expr) for x in r.session.liveliness().get(
                    f"bc/{ROBOT}/alive/*", timeout=2) if x.ok is not None} == expected
            assert wait(seen), reader.label
    finally:
        for t in tokens:
            t.undeclare()
        assert wait(lambda: not [x for x in sim.session.liveliness().get(
            f"bc/{ROBOT}/alive/*", timeout=2) if x.ok is not None])


@pytest.mark.parametrize("attacker", LABELS)
def test_no_foreign_put_or_delete_reaches_anyone(lab: Lab, attacker: str):
    """Exact and wildcard puts and deletes on every key the attacker does not write."""
    a = lab.members[attacker]
    # ";" ends the tag: "attack:vision" must not be a prefix of "attack:vision-pc/operator",
    # whose own puts its own tap holds when that case ran first (a shuffled order)
    tag = f"attack:{attacker};".encode()
    tried = 0
    for s in _foreign(a, PUBSUB):
        for k in variants(key(s)):
            a.session.put(k, tag, attachment=tag)
            a.session.delete(k, attachment=tag)
            tried += 2
    assert tried > 100
    lab.marker(a, f"marker:{attacker}".encode(), list(lab.members.values()))
    # (the attacker's own subscribers get its puts inside its session: no router sees them)
    reached = {m.label: m.tap.tagged(tag) for m in lab.members.values()
               if m.tap.tagged(tag) and m is not a}
    assert reached == {}


@pytest.mark.parametrize("attacker", LABELS)
def test_no_foreign_query_reaches_a_queryable(lab: Lab, attacker: str):
    """Queries on ``sim/throw``, ``time/sync/*`` and the echo from those that may not ask."""
    a = lab.members[attacker]
    tag = f"attack-q:{attacker}".encode()
    for s in STREAMS:
        if s.kind != QUERY or a.name in s.readers:
            continue
        for k in variants(key(s)):
            a.session.get(k, lambda _r: None, attachment=tag, timeout=2.0)
    # the marker query follows the attack on the same link: once every queryable answered
    # it, the attack's queries (had they passed) would have been there before it
    answers = [r for r in a.session.get(f"{MARK}/q/**", timeout=5) if r.ok is not None]
    assert len(answers) == len(lab.members)
    reached = {m.label: q for m in lab.members.values() for q in m.queries
               if q[1] == tag and m is not a}
    assert reached == {}


@pytest.mark.parametrize("attacker", LABELS)
def test_rogue_queryables_never_answer(lab: Lab, attacker: str):
    """Queryables declared on others' ``sim/throw`` and ``time/sync/<name>`` get no query."""
    a = lab.members[attacker]
    rogue: list[object] = []
    hits: list[str] = []
    own = {f"{MARK}/d/{attacker.replace('/', '_')}"} | {
        key(s) for s in STREAMS if s.kind == QUERY and a.name in s.writers}
    for s in STREAMS:
        if s.kind != QUERY or a.name in s.writers:
            continue
        for k in variants(key(s)):
            def answer(q: zenoh.Query, k: str = k) -> None:
                if str(q.key_expr) not in own:  # (its own queries fan out in its session)
                    hits.append(str(q.key_expr))
                q.reply(str(q.key_expr) if "*" not in str(q.key_expr) else k, b"rogue")
            rogue.append(a.session.declare_queryable(k, answer))
    mark = a.session.declare_queryable(f"{MARK}/d/{attacker.replace('/', '_')}",
                                       lambda q: q.reply(str(q.key_expr), b"m"))
    try:
        op, vision = lab.members["operator"], lab.members["vision"]
        for asker in (op, vision):  # the declarations before the marker have been handled
            assert wait(lambda asker=asker: any(  # type: ignore[misc]
                r.ok is not None for r in asker.session.get(
                    f"{MARK}/d/{attacker.replace('/', '_')}", timeout=1))), asker.label
        asks = [(op, "sim/throw"), (vision, "time/sync/bridge"), (vision, "time/sync/sim"),
                (op, "test/echo")]
        for asker, tail in asks:
            if asker is a or f"bc/{ROBOT}/{tail}" in own:
                continue  # its own queryables answer inside its session: no router involved
            replies = [r.ok.payload.to_bytes() for r in
                       asker.session.get(f"bc/{ROBOT}/{tail}", timeout=5) if r.ok is not None]
            assert b"rogue" not in replies, (asker.label, tail, replies)
            assert replies, (asker.label, tail)
        assert hits == []
    finally:
        for q in [*rogue, mark]:
            q.undeclare()  # type: ignore[attr-defined]


@pytest.mark.parametrize("attacker", LABELS)
def test_rogue_liveliness_tokens_are_not_seen(lab: Lab, attacker: str):
    """Tokens on others' ``alive/<name>`` (exact or wildcard) are seen by no one."""
    a = lab.members[attacker]
    tokens = []
    for s in STREAMS:
        if s.kind == TOKEN and a.name not in s.writers:
            tokens += [a.session.liveliness().declare_token(k) for k in variants(key(s))]
    mark_key = f"{MARK}/t/{attacker.replace('/', '_')}"
    tokens.append(a.session.liveliness().declare_token(mark_key))
    try:
        for reader in (lab.members["sim"], lab.members["operator"]):
            if reader is a:  # its own tokens, inside its session
                continue

            def has_mark(r: Member = reader) -> bool:
                return any(x.ok is not None for x in r.session.liveliness().get(mark_key,
                                                                                timeout=1))
            assert wait(has_mark), reader.label
            seen = [str(x.ok.key_expr) for x in reader.session.liveliness().get(
                f"bc/{ROBOT}/alive/*", timeout=2) if x.ok is not None]
            assert seen == [], (reader.label, seen)
    finally:
        for t in tokens:
            t.undeclare()


@pytest.mark.parametrize("spy", LABELS)
def test_a_reader_gets_nothing_it_may_not_read(lab: Lab, spy: str):
    """Subscriptions on ``bc/**`` and on every key the spy does not read stay empty."""
    m = lab.members[spy]
    tap = Tap()
    subs = [m.session.declare_subscriber(k, tap.on_sample)
            for k in ("bc/**", f"bc/{ROBOT}/**", "**")]
    subs += [m.session.declare_subscriber(key(s), tap.on_sample) for s in STREAMS
             if s.kind == PUBSUB and m.name not in s.readers]
    subs.append(m.session.declare_subscriber(f"{MARK}/spy/**", tap.on_sample))
    try:
        # the spy's declarations are in place once a marker from each writer reaches it
        for w in lab.members.values():
            k = f"{MARK}/spy/{w.label.replace('/', '_')}"
            r = f"ready:{w.label}".encode()
            assert wait(lambda w=w, k=k, r=r: w.session.put(k, r)  # type: ignore[misc]
                        or tap.wait_tag(r, 0.05)), w.label
        tag = f"secret:{spy};".encode()  # ";": no spy's tag is a prefix of another's
        for w in lab.members.values():
            for s in STREAMS:
                if (s.kind == PUBSUB and w.name in s.writers and m.name not in s.readers
                        and w is not m):  # (its own puts reach it inside its session)
                    w.session.put(key(s), tag)
        # a marker from every writer, after its puts: then everything sent has arrived
        for w in lab.members.values():
            w.session.put(f"{MARK}/spy/{w.label.replace('/', '_')}", f"m:{w.label}".encode())
            assert tap.wait_tag(f"m:{w.label}".encode()), w.label
        assert tap.tagged(tag) == []
    finally:
        for s in subs:
            s.undeclare()


def test_a_tampered_vision_router_still_cannot_command_the_robot(tmp_path: Path):
    """With the vision router's ACL off, the control router stops vision's attack at its face.

    The control router grants the vision router's face exactly the vision host's streams:
    vision's exact and wildcard puts on the controller's and the simulator's keys, and its
    queries on ``sim/throw``, reach nobody on the control PC.
    """
    lab = Lab(generate(tmp_path / "s"), vision_acl=False)
    try:
        v = lab.members["vision"]
        tag = b"tampered"
        for s in STREAMS:
            if s.kind == PUBSUB and "vision" not in s.writers:
                for k in variants(key(s)):
                    v.session.put(k, tag, attachment=tag)
        for k in variants(f"bc/{ROBOT}/sim/throw"):
            v.session.get(k, lambda _r: None, attachment=tag, timeout=2.0)
        control = [m for m in lab.members.values() if m.role == "control-pc"]
        lab.marker(v, b"marker", control)
        answers = [r for r in v.session.get(f"{MARK}/q/**", timeout=5) if r.ok is not None]
        assert len(answers) == len(lab.members)
        assert {m.label: m.tap.tagged(tag) for m in control if m.tap.tagged(tag)} == {}
        assert [q for m in control for q in m.queries if q[1] == tag] == []
    finally:
        lab.close()


def test_a_host_refuses_the_other_hosts_identities(lab: Lab):
    """The vision PC's router knows no controller; the control PC's knows no vision."""
    for folder, name, ep in ((lab.folders["control-pc"], "controller", lab.vision_ep),
                             (lab.folders["vision-pc"], "vision", lab.control_ep)):
        with pytest.raises(zenoh.ZError):
            open_client(folder, name, ep)


def test_routers_start_from_the_generated_files_alone(tmp_path: Path):
    """The generated ``router.json5`` of every role starts a router as it is written."""
    folders = generate(tmp_path / "s")
    for role, folder in folders.items():
        conf_port = free_port()
        r = open_router(folder, [f"tcp/127.0.0.1:{conf_port}"])
        try:
            s = open_client(folder, "operator", f"tcp/127.0.0.1:{conf_port}")
            s.close()
        finally:
            r.close()
        assert role
