"""Secured routers and sessions on loopback for the access-control tests.

The control PC's and the vision PC's routers run from the files of
``python -m ballcatch.security``, their link over ``tls/127.0.0.1`` (mutual TLS), every
identity's session on its host's ``tcp/127.0.0.1`` listener. Each router also gets one
test-only rule: anyone may use ``bc/acl/test/marker/**``, so that a session can send a
marker after what it tried and a test can wait for the marker instead of sleeping.
"""

from __future__ import annotations

import contextlib
import json
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import zenoh

from ballcatch.security import role_identities
from schemas.streams import STREAMS, Stream
from services.netutil import free_port

ROBOT = "acl"
MARK = f"bc/{ROBOT}/test/marker"


def wait(pred: Callable[[], bool], timeout_s: float = 10.0) -> bool:
    """Bounded polling of a condition that another thread or process makes true."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if pred():
            return True
        time.sleep(0.02)  # bounded polling
    return bool(pred())


def router_conf(folder: Path, listen: list[str], connect: list[str] = (),  # type: ignore[assignment]
                acl: bool = True, marker: bool = True) -> dict[str, Any]:
    """A generated router config with test endpoints (and the marker rule)."""
    conf: dict[str, Any] = json.loads((folder / "router.json5").read_text())
    conf["listen"] = {"endpoints": list(listen)}
    conf["connect"] = {"endpoints": list(connect)}
    ac = conf["access_control"]
    ac["enabled"] = acl
    if marker:
        ac["rules"].append({"id": "test-marker", "permission": "allow",
                            "flows": ["ingress", "egress"],
                            "messages": ["put", "delete", "declare_subscriber", "query", "reply",
                                         "declare_queryable", "liveliness_token",
                                         "liveliness_query", "declare_liveliness_subscriber"],
                            "key_exprs": [f"{MARK}/**"]})
        ac["policies"].append({"id": "test-marker", "rules": ["test-marker"],
                               "subjects": [s["id"] for s in ac["subjects"]]})
    return conf


def open_router(folder: Path, listen: list[str], connect: list[str] = (),  # type: ignore[assignment]
                acl: bool = True) -> zenoh.Session:
    """Start a router from a generated folder."""
    return zenoh.open(zenoh.Config.from_json5(json.dumps(router_conf(folder, listen, connect,
                                                                     acl))))


def open_client(folder: Path, name: str, endpoint: str) -> zenoh.Session:
    """A client session of identity ``name`` (its generated config) on ``endpoint``."""
    conf = json.loads((folder / f"{name}.json5").read_text())
    conf["connect"] = {"endpoints": [endpoint]}
    return zenoh.open(zenoh.Config.from_json5(json.dumps(conf)))


@dataclass
class Tap:
    """What one session received: (key, kind, tag) per sample; tag = attachment or payload."""

    got: list[tuple[str, str, bytes]] = field(default_factory=list)
    cond: threading.Condition = field(default_factory=threading.Condition)

    def on_sample(self, s: zenoh.Sample) -> None:
        """Subscriber callback."""
        tag = s.attachment.to_bytes() if s.attachment is not None else s.payload.to_bytes()
        with self.cond:
            self.got.append((str(s.key_expr), str(s.kind), tag))
            self.cond.notify_all()

    def wait_tag(self, tag: bytes, timeout_s: float = 10.0) -> bool:
        """Wait until a sample tagged ``tag`` has arrived."""
        with self.cond:
            return self.cond.wait_for(lambda: any(t == tag for _, _, t in self.got), timeout_s)

    def tagged(self, prefix: bytes) -> list[tuple[str, str, bytes]]:
        """Samples whose tag starts with ``prefix``."""
        with self.cond:
            return [g for g in self.got if g[2].startswith(prefix)]


@dataclass
class Member:
    """One identity's session on its host's router."""

    label: str  # identity, or "<role>/operator" for a second operator
    name: str  # the identity
    role: str
    session: zenoh.Session
    tap: Tap
    queries: list[tuple[str, bytes]] = field(default_factory=list)  # what its queryables saw
    keep: list[Any] = field(default_factory=list)


def key(s: Stream) -> str:
    """The stream's concrete key for the test robot."""
    return s.key(ROBOT)


def variants(k: str) -> list[str]:
    """``k`` and wildcard expressions that reach it: ``*``, ``**``, ``$*``, prefix, infix."""
    _, robot, tail = k.split("/", 2)
    chunks = tail.split("/")
    head, last = "/".join(chunks[:-1]), chunks[-1]
    out = [k, f"bc/*/{tail}", f"bc/{robot}/**", "bc/**", "**",
           f"bc/{robot}/{head}/*", f"bc/{robot}/{head}/**", f"bc/{robot}/{head}/{last[:3]}$*",
           f"bc/{robot}/{head}/$*{last[-2:]}", f"bc/{robot}/*/{'/'.join(chunks[1:])}",
           f"bc/{robot}/**/{last}", f"bc/{robot}/{chunks[0]}/**"]
    return list(dict.fromkeys(out))


class Lab:
    """Two secured routers linked by mutual TLS, and every identity's session."""

    def __init__(self, folders: dict[str, Path], vision_acl: bool = True) -> None:
        """Start the routers and open every session (each subscribes to what it reads)."""
        self.folders = folders
        c_tcp, c_tls, v_tcp = (free_port() for _ in range(3))
        self.control_ep, self.vision_ep = f"tcp/127.0.0.1:{c_tcp}", f"tcp/127.0.0.1:{v_tcp}"
        self.lab_ep = f"tls/127.0.0.1:{c_tls}"
        self.routers = [open_router(folders["control-pc"], [self.control_ep, self.lab_ep])]
        self.routers.append(open_router(folders["vision-pc"], [self.vision_ep], [self.lab_ep],
                                        acl=vision_acl))
        if not wait(lambda: len(list(self.routers[1].info.routers_zid())) == 1):
            raise RuntimeError("the vision router did not link to the control router")
        self.members: dict[str, Member] = {}
        for role, ep in (("control-pc", self.control_ep), ("vision-pc", self.vision_ep)):
            for name in role_identities(role):
                label = f"{role}/{name}" if role == "vision-pc" and name != "vision" else name
                m = Member(label, name, role, open_client(folders[role], name, ep), Tap())
                self.members[label] = m
        for m in self.members.values():
            for s in STREAMS:
                if m.name in s.readers and s.kind == "pubsub":
                    m.keep.append(m.session.declare_subscriber(s.read_key(ROBOT),
                                                               m.tap.on_sample))
            m.keep.append(m.session.declare_subscriber(f"{MARK}/put/**", m.tap.on_sample))
            for s in STREAMS:
                if m.name in s.writers and s.kind == "query":
                    m.keep.append(m.session.declare_queryable(key(s), self._answer(m, key(s))))
            mark = f"{MARK}/q/{_safe(m.label)}"
            m.keep.append(m.session.declare_queryable(mark, self._answer(m, mark)))

    @staticmethod
    def _answer(m: Member, declared: str) -> Callable[[zenoh.Query], None]:
        def on_query(q: zenoh.Query) -> None:
            att = q.attachment.to_bytes() if q.attachment is not None else b""
            m.queries.append((str(q.key_expr), att))
            q.reply(declared, f"legit:{m.label}".encode())
        return on_query

    def marker(self, sender: Member, tag: bytes, observers: list[Member]) -> None:
        """Send a marker put from ``sender``; wait until each observer has it."""
        sender.session.put(f"{MARK}/put/{_safe(sender.label)}", tag)
        for o in observers:
            if not o.tap.wait_tag(tag):
                raise AssertionError(f"{o.label} never got the marker of {sender.label}")

    def close(self) -> None:
        """Close every session, then the routers."""
        for m in self.members.values():
            for d in m.keep:
                with contextlib.suppress(Exception):  # the session may already be closing
                    d.undeclare()
            m.session.close()
        for r in reversed(self.routers):
            r.close()


def _safe(label: str) -> str:
    return label.replace("/", "_")


def drop_key(router_json: Path, subject: str, key: str) -> None:
    """An older version's rules in a generated router.json5: ``key`` gone from ``subject``'s."""
    conf = json.loads(router_json.read_text())
    for rule in conf["access_control"]["rules"]:
        if rule["id"].startswith(subject + ":") and key in rule["key_exprs"]:
            rule["key_exprs"].remove(key)
    router_json.write_text(json.dumps(conf))
