"""Credentials and access control for the routers (``python -m services.security``).

Every service is an *identity* (its service name: ``sim``, ``bridge``, ``vision``,
``estimator``, ``controller``, ``dashboard``, plus ``operator`` for ``ballcatch throw`` and
the launcher's throw injection) with its own user name and password; every host's router
is an identity too (``router-<role>``). ``generate`` writes one folder per role of
:data:`services.launcher.ROLES`::

    OUT/<role>/credentials.txt   the router's user:password dictionary (mode 0600)
    OUT/<role>/router.json5      the router: usrpwd + access_control (endpoints from flags
                                 or from a lab file, see services.launcher.router_config)
    OUT/<role>/<identity>.json5  one client config per service of that role (+ operator)

Copy ``OUT/<role>/`` to the host that runs that role (and nothing else: a host's folder
holds the passwords of its own services and of the routers only).

Zenoh 1.10 semantics this relies on (checked by ``tests/deploy/test_acl.py``):

- a router with a ``dictionary_file`` refuses a session without valid credentials;
- user/password authenticates the side that *opens* the link only: on the router that
  connects out, the accepting router's face has no user name. Each router therefore has a
  fixed Zenoh id, and the remote routers are subjects both by user name and by id;
- ``default_permission: deny``, one allow rule over ``bc/**`` for every known subject, and
  deny rules for publishing the protected streams; a deny that matches wins over the allow,
  so a face that matches several subjects gets the union of their denials.

Who may publish what (ingress on the router, put/delete unless said otherwise):

- controller: ``robot/joint_cmd``, ``hand/cmd``, ``controller/status``
- bridge: ``robot/joint_state``, ``sim/joint_ref``, ``sim/hand_ref``; with ``--backend c4g``
  the C4G emulator (identity ``c4g_emulator``, on the hosts that run both the simulator and
  the bridge) publishes ``sim/joint_ref`` in the bridge's place
- sim: ``sim/truth``, ``sim/joint_sensor``, ``sim/throw_result``, ``camera/frame``,
  ``hand/state``, ``clock/tick``; the ``sim/throw`` queryable and its replies
- vision: ``vision/ball``, ``vision/pitcher``, ``camera/roi``; estimator:
  ``estimator/estimate``
- each identity: its own ``clock/ack/<name>``, ``health/<name>`` and liveliness token
  ``alive/<name>``.

A remote router is denied a protected stream when its owner runs on this router's host
(nothing legitimate can come from outside); otherwise it may forward it, the owner's own
router having checked the publisher.
"""

from __future__ import annotations

import argparse
import json
import os
import secrets
import sys
from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from services.errors import ConfigError

OPERATOR = "operator"
C4G_EMULATOR = "c4g_emulator"
PUBLISH = ("put", "delete")
ALL_MESSAGES = (
    "put", "delete", "declare_subscriber", "query", "reply", "declare_queryable",
    "liveliness_token", "declare_liveliness_subscriber", "liveliness_query",
)
DEFAULT_LISTEN = "tcp/127.0.0.1:7447"


@dataclass(frozen=True)
class Protected:
    """Streams only ``owners`` may publish: ``messages`` on ``tails`` under ``bc/*/``."""

    owners: tuple[str, ...]
    messages: tuple[str, ...]
    tails: tuple[str, ...]

    def key_exprs(self) -> list[str]:
        """The key expressions of the rule (any robot name)."""
        return [f"bc/*/{t}" for t in self.tails]


def _services() -> tuple[str, ...]:
    from services.launcher import SERVICE_MODULES

    return tuple(SERVICE_MODULES)


def _roles() -> dict[str, tuple[str, ...]]:
    from services.launcher import ROLES

    return dict(ROLES)


def protected_streams(identities: Iterable[str]) -> list[Protected]:
    """The protected streams: the fixed owners, then each identity's own keys."""
    fixed = [
        Protected(("controller",), PUBLISH,
                  ("robot/joint_cmd", "hand/cmd", "controller/status")),
        Protected(("bridge",), PUBLISH, ("robot/joint_state", "sim/hand_ref")),
        Protected(("bridge", C4G_EMULATOR), PUBLISH, ("sim/joint_ref",)),
        Protected(("sim",), PUBLISH, ("sim/truth", "sim/joint_sensor", "sim/throw_result",
                                      "camera/frame", "hand/state", "clock/tick")),
        Protected(("sim",), ("declare_queryable", "reply"), ("sim/throw",)),
        Protected(("vision",), PUBLISH, ("vision/ball", "vision/pitcher", "camera/roi")),
        Protected(("estimator",), PUBLISH, ("estimator/estimate",)),
    ]
    own = []
    for name in identities:
        own.append(Protected((name,), PUBLISH, (f"clock/ack/{name}", f"health/{name}")))
        own.append(Protected((name,), ("liveliness_token",), (f"alive/{name}",)))
    return fixed + own


def router_user(role: str) -> str:
    """User name of the router of a role."""
    return f"router-{role}"


def role_identities(role: str) -> list[str]:
    """The client identities whose sessions connect to the router of ``role``.

    A role that runs both the simulator and the bridge may run them with ``--backend c4g``,
    which adds the C4G emulator (:func:`services.launcher.with_backend`).
    """
    names = list(_roles()[role])
    if {"sim", "bridge"} <= set(names):
        names.append(C4G_EMULATOR)
    return [*names, OPERATOR]


@dataclass(frozen=True)
class Secrets:
    """Passwords of every identity and the Zenoh id of every router."""

    passwords: Mapping[str, str]
    zids: Mapping[str, str]  # role -> hex Zenoh id of its router

    @staticmethod
    def fresh(roles: Iterable[str]) -> Secrets:
        """New random passwords (32 url-safe bytes) and router ids."""
        roles = list(roles)
        names = [*_services(), OPERATOR, *(router_user(r) for r in roles)]
        return Secrets(
            passwords={n: secrets.token_urlsafe(32) for n in names},
            # 128 bits, top bit set: zenoh refuses ids written with a leading 0
            zids={r: format(secrets.randbits(127) | 1 << 127, "032x") for r in roles},
        )


def access_control(role: str, sec: Secrets) -> dict[str, Any]:
    """The ``access_control`` block of the router of ``role``.

    Raises:
        ConfigError: ``role`` is not one of the launcher's roles.
    """
    roles = _roles()
    if role not in roles:
        raise ConfigError(f"role {role!r}: expected one of {sorted(roles)}")
    local = role_identities(role)
    remote = [r for r in sec.zids if r != role]
    subjects: list[dict[str, Any]] = [{"id": f"user-{n}", "usernames": [n]} for n in local]
    for r in remote:
        subjects.append({"id": f"router-user-{r}", "usernames": [router_user(r)]})
        subjects.append({"id": f"router-zid-{r}", "zids": [sec.zids[r]]})
    remote_subjects = [s["id"] for s in subjects if s["id"].startswith("router-")]
    rules: list[dict[str, Any]] = [{
        "id": "allow-bc", "permission": "allow", "flows": ["ingress", "egress"],
        "messages": list(ALL_MESSAGES), "key_exprs": ["bc/**"],
    }]
    policies: list[dict[str, Any]] = [{"rules": ["allow-bc"],
                                       "subjects": [s["id"] for s in subjects]}]
    for i, p in enumerate(protected_streams([*_services(), OPERATOR])):
        denied = [f"user-{n}" for n in local if n not in p.owners]
        if set(p.owners) & set(local):
            denied += remote_subjects
        if not denied:  # zenoh refuses empty lists
            continue
        rid = f"only-{'-'.join(p.owners)}-{i}"
        rules.append({"id": rid, "permission": "deny", "flows": ["ingress"],
                      "messages": list(p.messages), "key_exprs": p.key_exprs()})
        policies.append({"rules": [rid], "subjects": denied})
    return {"enabled": True, "default_permission": "deny", "rules": rules,
            "subjects": subjects, "policies": policies}


def dictionary(role: str, sec: Secrets) -> str:
    """The router's ``dictionary_file``: its clients and every router, ``user:password``."""
    names = [*role_identities(role), *(router_user(r) for r in sec.zids)]
    return "".join(f"{n}:{sec.passwords[n]}\n" for n in names)


def router_config(role: str, sec: Secrets, dictionary_file: Path,
                  listen: Iterable[str] = (DEFAULT_LISTEN,),
                  connect: Iterable[str] = ()) -> dict[str, Any]:
    """The router of ``role`` as a JSON-compatible dict (plain JSON is valid JSON5)."""
    user = router_user(role)
    return {
        "id": sec.zids[role],
        "mode": "router",
        "listen": {"endpoints": list(listen)},
        "connect": {"endpoints": list(connect)},
        "scouting": {"multicast": {"enabled": False}},
        "transport": {"auth": {"usrpwd": {
            "user": user, "password": sec.passwords[user],
            "dictionary_file": str(dictionary_file),
        }}},
        "access_control": access_control(role, sec),
    }


def client_config(name: str, sec: Secrets, connect: str = DEFAULT_LISTEN) -> dict[str, Any]:
    """The client session of one identity (the launcher still passes ``--connect``)."""
    return {
        "mode": "client",
        "connect": {"endpoints": [connect]},
        "scouting": {"multicast": {"enabled": False}},
        "transport": {"auth": {"usrpwd": {"user": name, "password": sec.passwords[name]}}},
    }


def _write_secret(path: Path, text: str) -> None:
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
    with os.fdopen(fd, "w") as f:
        f.write(text)
    os.chmod(path, 0o600)


def generate(out: Path, roles: Iterable[str] | None = None,
             sec: Secrets | None = None) -> dict[str, Path]:
    """Write the credential folders of ``roles`` (default: every role) under ``out``.

    Returns:
        role -> its folder.
    """
    roles = list(roles or _roles())
    sec = sec or Secrets.fresh(roles)
    out.mkdir(parents=True, exist_ok=True)
    os.chmod(out, 0o700)
    folders: dict[str, Path] = {}
    for role in roles:
        d = (out / role).resolve()
        d.mkdir(exist_ok=True)
        os.chmod(d, 0o700)
        _write_secret(d / "credentials.txt", dictionary(role, sec))
        conf = router_config(role, sec, d / "credentials.txt")
        _write_secret(d / "router.json5", json.dumps(conf, indent=2) + "\n")
        for name in role_identities(role):
            _write_secret(d / f"{name}.json5", json.dumps(client_config(name, sec), indent=2)
                          + "\n")
        folders[role] = d
    return folders


def main(argv: list[str] | None = None) -> int:
    """``python -m services.security --out secrets [--role vision-pc ...]``."""
    p = argparse.ArgumentParser(prog="ballcatch-credentials", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--out", type=Path, default=Path("secrets"), help="output folder")
    p.add_argument("--role", action="append", choices=sorted(_roles()), default=None,
                   help="only these roles (default: all); one generation for all hosts, "
                   "since the routers' passwords must agree")
    p.add_argument("--force", action="store_true", help="overwrite an existing folder")
    ns = p.parse_args(argv)
    if ns.out.exists() and any(ns.out.iterdir()) and not ns.force:
        print(f"{ns.out} exists and is not empty; --force replaces every password",
              file=sys.stderr)
        return 2
    for role, d in generate(ns.out, ns.role).items():
        print(f"{role}: {d}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
