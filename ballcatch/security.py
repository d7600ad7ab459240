"""Credentials, certificates and access control for the routers (``python -m ballcatch.security``).

Every service is an *identity* (its service name: ``sim``, ``bridge``, ``vision``,
``estimator``, ``controller``, ``dashboard``, ``c4g_emulator``, plus ``operator`` for
``ballcatch throw`` and the launcher's throw injection) with its own user name and, on each
host, its own password (one host's folder opens no session on another's router);
every host's router is an identity too (``router-<role>``), with a certificate of that
common name. ``generate`` writes one folder per role of :data:`ballcatch.topology.ROLES`::

    OUT/<role>/credentials.txt   the router's user:password dictionary (mode 0600)
    OUT/<role>/router.json5      the router: usrpwd, TLS (mutual) and access_control
    OUT/<role>/<identity>.json5  one client config per identity of that role
    OUT/<role>/ca.pem            the lab's CA certificate (its key is never written)
    OUT/<role>/router-cert.pem   this host's router certificate: CN router-<role>, valid for
    OUT/<role>/router-key.pem    localhost, 127.0.0.1 and the host's lab address
    OUT/<role>/router-peers.json the other routers: Zenoh id and the addresses their
                                 certificates name (``services.router --peers``)

Copy ``OUT/<role>/`` to the host that runs that role, and nothing else.

**Least privilege by construction.** The access control is ``default_permission: deny``
with, for each identity, allow rules for exactly the keys of :data:`schemas.streams.STREAMS`
it writes or reads (put/delete, declare_subscriber and the puts delivered to it, query and
reply, declare_queryable, liveliness token and liveliness query). Zenoh 1.10 applies a rule
to a message only when the rule's key expression *includes* the message's, so a wildcard
put (``bc/smartsix/robot/*``, ``bc/**``, ``joint_c$*``) is allowed only where one of the
identity's own keys covers every key it can reach; anything else is denied at the router
(``tests/deploy/test_attacks.py`` tries it all). A local identity is a subject only on the
loopback interface (a stolen password is of no use from another host).

**Remote routers** are subjects by user name, certificate common name and Zenoh id together
where they connect to us, and by common name and Zenoh id where we connect to them (Zenoh's
user/password authenticates only the side that opens the link). A remote router may bring
in exactly the streams whose writers run behind it and whose readers run on this side, and
take out the converse (:data:`DEPLOYMENTS` says which hosts sit behind which router); an
operator's rights stay on its own host, except on the hub (the control PC).

**TLS.** Lab endpoints are ``tls/``: the routers present their host certificate both ways
(``enable_mtls``) and verify the other's name; a session without a certificate signed by
the lab's CA is refused. Loopback stays ``tcp/`` (user/password, interface ``lo``).
"""

from __future__ import annotations

import argparse
import datetime as dt
import ipaddress
import json
import os
import secrets
import sys
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from ballcatch.topology import DEFAULT_ROUTER, SECRETS_DIR
from schemas.errors import ConfigError
from schemas.streams import (
    C4G_EMULATOR,
    OPERATOR,
    PUBSUB,
    QUERY,
    STREAMS,
    Stream,
)
from services.router import PEERS_FILE

__all__ = ["C4G_EMULATOR", "OPERATOR"]

DEFAULT_LISTEN = DEFAULT_ROUTER
DEPLOYMENTS: tuple[tuple[str, ...], ...] = (
    ("control-pc", "vision-pc"),
    ("control-pc-nosim", "vision-pc", "sim-host"),
)
"""Roles deployed together; the first is the hub, to which the others' routers connect."""
LAB_ADDRESSES: dict[str, tuple[str, ...]] = {
    "control-pc": ("192.168.10.12",), "control-pc-nosim": ("192.168.10.12",),
    "vision-pc": ("192.168.10.11",),
}
"""Lab addresses in the certificates by default (``deploy/*.json5``; ``--address``)."""
LEAF_OPERATOR_STREAMS = ("test/echo",)
"""Streams an operator on a leaf host (not the hub) may use across the link."""
LOCAL_INTERFACES = ("lo",)
OBSERVERS = ("dashboard",)
"""Identities that only watch: the router drops what it cannot hand them at once, instead of
waiting (a stuck observer must not stop the control chain). Each has a fixed Zenoh id,
part of its ACL subject, so that the router can tell its face (one session at a time)."""
TLS_FILES = ("ca.pem", "router-cert.pem", "router-key.pem")

Grant = tuple[str, str, str]  # (flow, message, key expression)


def _roles() -> dict[str, tuple[str, ...]]:
    from ballcatch.topology import ROLES

    return dict(ROLES)


def router_user(role: str) -> str:
    """User name (and certificate common name) of the router of a role."""
    return f"router-{role}"


def role_identities(role: str) -> list[str]:
    """The client identities whose sessions connect to the router of ``role``.

    A role that runs both the simulator and the bridge may run them with ``--backend c4g``,
    which adds the C4G emulator (:func:`ballcatch.launcher.with_backend`).
    """
    names = list(_roles()[role])
    if {"sim", "bridge"} <= set(names):
        names.append(C4G_EMULATOR)
    return [*names, OPERATOR]


# --------------------------------------------------------------------------- grants
def _own_grants(name: str, s: Stream) -> list[Grant]:
    """What identity ``name`` may do on its own router for stream ``s``."""
    out: list[Grant] = []
    if name in s.writers:
        # (a publisher sends only once it knows of a subscriber: it is told of the readers')
        out += _writer_grants(s, "ingress", "egress")
    if name in s.readers:
        out += _reader_grants(s, "ingress", "egress")
    return out


def _reader_grants(s: Stream, toward: str, back: str) -> list[Grant]:
    """A reader's declarations (``toward`` the router) and what comes ``back`` to it."""
    r = s.read_key()
    if s.kind == PUBSUB:
        return [(toward, "declare_subscriber", r), (back, "put", s.key()),
                (back, "delete", s.key())]
    if s.kind == QUERY:
        return [(toward, "query", r), (back, "reply", s.key()),
                (back, "declare_queryable", s.key())]
    return [(toward, "liveliness_query", r), (toward, "declare_liveliness_subscriber", r),
            (back, "liveliness_token", s.key())]


def _writer_grants(s: Stream, toward: str, back: str) -> list[Grant]:
    """A writer's traffic (``toward`` the router) and what it is sent ``back``."""
    if s.kind == PUBSUB:
        return [(toward, "put", s.key()), (toward, "delete", s.key()),
                (back, "declare_subscriber", s.read_key())]
    if s.kind == QUERY:
        return [(toward, "declare_queryable", s.key()), (toward, "reply", s.key()),
                (back, "query", s.read_key())]
    return [(toward, "liveliness_token", s.key()), (back, "liveliness_query", s.read_key()),
            (back, "declare_liveliness_subscriber", s.read_key())]


def crosses(role: str, hub: str, name: str, s: Stream) -> bool:
    """Whether identity ``name`` of host ``role`` uses stream ``s`` across the link."""
    return name != OPERATOR or role == hub or s.tail in LEAF_OPERATOR_STREAMS


def _peer_grants(role: str, peer: str, s: Stream) -> list[Grant]:
    """What the router of ``peer`` may do on the router of ``role`` for stream ``s``."""
    out: list[Grant] = []
    for dep in DEPLOYMENTS:
        if role not in dep or peer not in dep:
            continue
        hub = dep[0]
        behind = [r for r in dep if r != role] if peer == hub else [peer]
        far: set[str] = set()
        near: set[str] = set()
        for r in dep:
            for n in role_identities(r):
                if crosses(r, hub, n, s):
                    (far if r in behind else near).add(n)
        if far & set(s.writers) and near & set(s.readers):
            out += _writer_grants(s, "ingress", "egress")
        if far & set(s.readers) and near & set(s.writers):
            out += _reader_grants(s, "ingress", "egress")
    return out


def peers(role: str) -> list[str]:
    """The roles whose routers link to the router of ``role`` (:data:`DEPLOYMENTS`).

    The hub links to every other role of its deployments; another role to the hub only.
    """
    out: set[str] = set()
    for dep in DEPLOYMENTS:
        if role == dep[0]:
            out |= set(dep[1:])
        elif role in dep:
            out.add(dep[0])
    return sorted(out)


@dataclass(frozen=True)
class Secrets:
    """Passwords of every identity on every host, and the Zenoh ids of routers and observers.

    A client identity has its own password **on each host** (``passwords[(role, name)]``):
    the operator of the vision PC and the operator of the control PC are two passwords, so
    one host's folder opens no session on another host's router. A router's password
    (``passwords[router-<role>]``) is in its own folder and in the dictionary of the router
    it logs in to, and nowhere else. An observer's fixed Zenoh id is per host too
    (``client_zids[(role, name)]``), written only in that host's folder.
    """

    passwords: Mapping[str | tuple[str, str], str]
    zids: Mapping[str, str]  # role -> hex Zenoh id of its router
    client_zids: Mapping[tuple[str, str], str] = field(default_factory=dict)

    @staticmethod
    def fresh(roles: Iterable[str]) -> Secrets:
        """New random passwords (32 url-safe bytes), router and observer ids."""
        roles = list(roles)
        clients = [(r, n) for r in roles for n in role_identities(r)]
        keys: list[str | tuple[str, str]] = [*clients, *(router_user(r) for r in roles)]
        return Secrets(
            passwords={k: secrets.token_urlsafe(32) for k in keys},
            zids={r: _zid() for r in roles},
            client_zids={(r, n): _zid() for r, n in clients if n in OBSERVERS},
        )

    def password(self, role: str, name: str) -> str:
        """The password of identity ``name`` on the router of ``role``."""
        return self.passwords[(role, name)]


def _zid() -> str:
    """A random Zenoh id: 128 bits, top bit set (zenoh refuses ids written with a leading 0)."""
    return format(secrets.randbits(127) | 1 << 127, "032x")


def _rules_of(subject: str, grants: Iterable[Grant]) -> list[dict[str, Any]]:
    """Allow rules for one subject: one rule per (flow, message), its keys sorted."""
    by: dict[tuple[str, str], set[str]] = {}
    for flow, msg, key in grants:
        by.setdefault((flow, msg), set()).add(key)
    return [{"id": f"{subject}:{flow}:{msg}", "permission": "allow", "flows": [flow],
             "messages": [msg], "key_exprs": sorted(keys)}
            for (flow, msg), keys in sorted(by.items())]


def grants_of(role: str, subject: str) -> list[Grant]:
    """Every grant of an identity (``user-<name>``) or a peer (``router-<role>``) on ``role``."""
    if subject.startswith("user-"):
        name = subject[len("user-"):]
        return [g for s in STREAMS for g in _own_grants(name, s)]
    peer = subject[len("router-"):]
    return [g for s in STREAMS for g in _peer_grants(role, peer, s)]


def access_control(role: str, sec: Secrets) -> dict[str, Any]:
    """The ``access_control`` block of the router of ``role``.

    Raises:
        ConfigError: ``role`` is not one of the launcher's roles.
    """
    roles = _roles()
    if role not in roles:
        raise ConfigError(f"role {role!r}: expected one of {sorted(roles)}")
    subjects: list[dict[str, Any]] = []
    for n in role_identities(role):
        local: dict[str, Any] = {"id": f"user-{n}", "usernames": [n],
                                 "interfaces": list(LOCAL_INTERFACES)}
        if (role, n) in sec.client_zids:  # an observer: only with its own id (qos drops to)
            local["zids"] = [sec.client_zids[(role, n)]]
        subjects.append(local)
    for p in peers(role):
        if p not in sec.zids:
            continue
        subject: dict[str, Any] = {"id": f"router-{p}", "cert_common_names": [router_user(p)],
                                   "zids": [sec.zids[p]]}
        if not _is_hub_of(p, role):  # it connects to us: it also logs in
            subject["usernames"] = [router_user(p)]
        subjects.append(subject)
    rules: list[dict[str, Any]] = []
    policies: list[dict[str, Any]] = []
    for subj in subjects:
        mine = _rules_of(subj["id"], grants_of(role, subj["id"]))
        if not mine:  # zenoh refuses empty lists
            continue
        rules += mine
        policies.append({"id": f"policy-{subj['id']}", "rules": [r["id"] for r in mine],
                         "subjects": [subj["id"]]})
    return {"enabled": True, "default_permission": "deny", "rules": rules,
            "subjects": subjects, "policies": policies}


def _is_hub_of(peer: str, role: str) -> bool:
    """Whether ``peer`` is the hub ``role`` connects to (it never logs in to ``role``)."""
    return any(dep[0] == peer and role in dep for dep in DEPLOYMENTS)


def dictionary(role: str, sec: Secrets) -> str:
    """The router's ``dictionary_file``: its clients and the routers that connect to it."""
    lines = [f"{n}:{sec.password(role, n)}\n" for n in role_identities(role)]
    lines += [f"{router_user(p)}:{sec.passwords[router_user(p)]}\n" for p in peers(role)
              if p in sec.zids and not _is_hub_of(p, role)]
    return "".join(lines)


# ----------------------------------------------------------------------- certificates
CERT_LOOPBACK = ("127.0.0.1", "::1")
"""Addresses every router certificate names besides its host's lab addresses."""


def cert_addresses(role: str, addresses: Mapping[str, Iterable[str]]) -> list[str]:
    """The IP addresses the certificate of ``role``'s router names."""
    return [*CERT_LOOPBACK, *addresses.get(role, ())]


def peer_routers(role: str, sec: Secrets,
                 addresses: Mapping[str, Iterable[str]]) -> list[dict[str, Any]]:
    """What the router of ``role`` knows of the routers it links with (``router-peers.json``).

    For each: its name, its Zenoh id and the addresses its certificate names. Zenoh 1.10
    authenticates a router by its certificate and password, which a copied folder carries,
    and has no access-control subject for the remote address; ``services.router --peers``
    checks every link against this list (a known router's id from an address its certificate
    does not name is a copied folder: the router stops, naming it).
    """
    return [{"name": router_user(p), "zid": sec.zids[p],
             "addresses": cert_addresses(p, addresses)}
            for p in peers(role) if p in sec.zids]


@dataclass(frozen=True)
class Pki:
    """The lab's CA certificate and one certificate + key per router (PEM bytes)."""

    ca_pem: bytes
    certs: Mapping[str, tuple[bytes, bytes]]  # role -> (certificate, private key)

    @staticmethod
    def fresh(roles: Iterable[str], addresses: Mapping[str, Iterable[str]],
              days: int = 3650) -> Pki:
        """A new CA (its key is dropped) and router certificates signed by it.

        Each certificate (CN ``router-<role>``) is valid for ``localhost``, ``127.0.0.1``,
        ``::1`` and the role's ``addresses``, for both TLS server and client use.

        Raises:
            ConfigError: an address is not an IP address.
        """
        from cryptography import x509
        from cryptography.hazmat.primitives import hashes, serialization
        from cryptography.hazmat.primitives.asymmetric import ec
        from cryptography.x509.oid import ExtendedKeyUsageOID, NameOID

        now = dt.datetime.now(dt.UTC) - dt.timedelta(minutes=5)
        until = now + dt.timedelta(days=days)
        ca_key = ec.generate_private_key(ec.SECP256R1())
        ca_name = x509.Name([x509.NameAttribute(NameOID.COMMON_NAME, "ballcatch lab CA")])
        ca = (x509.CertificateBuilder().subject_name(ca_name).issuer_name(ca_name)
              .public_key(ca_key.public_key()).serial_number(x509.random_serial_number())
              .not_valid_before(now).not_valid_after(until)
              .add_extension(x509.BasicConstraints(ca=True, path_length=0), critical=True)
              .add_extension(x509.KeyUsage(digital_signature=True, key_cert_sign=True,
                                           crl_sign=True, content_commitment=False,
                                           key_encipherment=False, data_encipherment=False,
                                           key_agreement=False, encipher_only=False,
                                           decipher_only=False), critical=True)
              .sign(ca_key, hashes.SHA256()))
        certs: dict[str, tuple[bytes, bytes]] = {}
        for role in roles:
            key = ec.generate_private_key(ec.SECP256R1())
            alt: list[x509.GeneralName] = [x509.DNSName("localhost")]
            for a in cert_addresses(role, addresses):
                try:
                    alt.append(x509.IPAddress(ipaddress.ip_address(a)))
                except ValueError as exc:
                    raise ConfigError(f"--address {role}={a}: not an IP address") from exc
            cert = (x509.CertificateBuilder()
                    .subject_name(x509.Name([x509.NameAttribute(NameOID.COMMON_NAME,
                                                                router_user(role))]))
                    .issuer_name(ca_name).public_key(key.public_key())
                    .serial_number(x509.random_serial_number())
                    .not_valid_before(now).not_valid_after(until)
                    .add_extension(x509.SubjectAlternativeName(alt), critical=False)
                    .add_extension(x509.BasicConstraints(ca=False, path_length=None),
                                   critical=True)
                    .add_extension(x509.ExtendedKeyUsage([ExtendedKeyUsageOID.SERVER_AUTH,
                                                          ExtendedKeyUsageOID.CLIENT_AUTH]),
                                   critical=False)
                    .sign(ca_key, hashes.SHA256()))
            certs[role] = (
                cert.public_bytes(serialization.Encoding.PEM),
                key.private_bytes(serialization.Encoding.PEM,
                                  serialization.PrivateFormat.PKCS8,
                                  serialization.NoEncryption()))
        return Pki(ca.public_bytes(serialization.Encoding.PEM), certs)


def tls_config(folder: Path) -> dict[str, Any]:
    """The router's ``transport.link.tls`` block: mutual TLS with the files in ``folder``."""
    return {
        "root_ca_certificate": str(folder / "ca.pem"),
        "listen_certificate": str(folder / "router-cert.pem"),
        "listen_private_key": str(folder / "router-key.pem"),
        "connect_certificate": str(folder / "router-cert.pem"),
        "connect_private_key": str(folder / "router-key.pem"),
        "enable_mtls": True,
        "verify_name_on_connect": True,
    }


def router_config(role: str, sec: Secrets, folder: Path,
                  listen: Iterable[str] = (DEFAULT_LISTEN,),
                  connect: Iterable[str] = ()) -> dict[str, Any]:
    """The router of ``role`` as a JSON-compatible dict (plain JSON is valid JSON5).

    ``folder`` holds its dictionary and TLS files (:func:`generate`).
    """
    user = router_user(role)
    return {
        "id": sec.zids[role],
        "mode": "router",
        "listen": {"endpoints": list(listen)},
        "connect": {"endpoints": list(connect)},
        "scouting": {"multicast": {"enabled": False}},
        "transport": {
            "auth": {"usrpwd": {"user": user, "password": sec.passwords[user],
                                "dictionary_file": str(folder / "credentials.txt")}},
            "link": {"tls": tls_config(folder), "tx": {"queue": {
                # what may be dropped (frames; anything to an observer) is dropped at once
                # when a face's queue is full: zenoh's default waits (1 ms, 50 ms for a
                # fragmented sample) hold up the router for every other face meanwhile
                "congestion_control": {"drop": {"wait_before_drop": 1,  # [us]
                                                "max_wait_before_drop_fragments": 1}},
                # room for 8 frames (2 batches each) per face, where zenoh has 1: a frame
                # is dropped only for a reader that is 8 behind, never for a moment's delay
                "size": {"data_high": 16}}}},
        },
        "access_control": access_control(role, sec),
        "qos": {"network": observer_qos(role, sec)},
    }


def observer_qos(role: str, sec: Secrets) -> list[dict[str, Any]]:
    """The router's QoS overwrite: what goes out to an observer may be dropped, never waits.

    The publishers' BLOCK congestion control would make the router wait for an observer
    whose session has stopped reading (a callback that never returns) and, through the
    router, stall every participant; for the observers' faces it becomes DROP.
    """
    zids = [sec.client_zids[(role, n)] for n in role_identities(role)
            if (role, n) in sec.client_zids]
    if not zids:
        return []
    return [{"id": "observers-drop", "zids": zids, "flows": ["egress"],
             "messages": ["put", "delete"], "overwrite": {"congestion_control": "drop"}}]


def relocate(conf: dict[str, Any], folder: Path) -> dict[str, Any]:
    """A generated router config with its files' paths pointing into ``folder``."""
    conf["transport"]["auth"]["usrpwd"]["dictionary_file"] = str(folder / "credentials.txt")
    if "link" in conf["transport"]:
        conf["transport"]["link"]["tls"] = tls_config(folder)
    return conf


def client_config(name: str, sec: Secrets, role: str,
                  connect: str = DEFAULT_LISTEN) -> dict[str, Any]:
    """The client session of identity ``name`` on the host of ``role``.

    (The launcher still passes ``--connect``.)
    """
    conf: dict[str, Any] = {
        "mode": "client",
        "connect": {"endpoints": [connect]},
        "scouting": {"multicast": {"enabled": False}},
        "transport": {"auth": {"usrpwd": {"user": name,
                                          "password": sec.password(role, name)}}},
    }
    if (role, name) in sec.client_zids:
        conf["id"] = sec.client_zids[(role, name)]
    return conf


def write_secret(path: Path, data: str | bytes) -> None:
    """Write ``data`` to ``path`` readable by its owner only (mode 0600)."""
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
    with os.fdopen(fd, "wb") as f:
        f.write(data.encode() if isinstance(data, str) else data)
    os.chmod(path, 0o600)


def generate(out: Path, roles: Iterable[str] | None = None, sec: Secrets | None = None,
             addresses: Mapping[str, Iterable[str]] | None = None) -> dict[str, Path]:
    """Write the credential folders of ``roles`` (default: every role) under ``out``.

    ``addresses``: lab addresses per role for the certificates (default
    :data:`LAB_ADDRESSES`).

    Returns:
        role -> its folder.
    """
    roles = list(roles or _roles())
    sec = sec or Secrets.fresh(roles)
    addresses = LAB_ADDRESSES if addresses is None else addresses
    pki = Pki.fresh(roles, addresses)
    out.mkdir(parents=True, exist_ok=True)
    os.chmod(out, 0o700)
    folders: dict[str, Path] = {}
    for role in roles:
        d = (out / role).resolve()
        d.mkdir(exist_ok=True)
        os.chmod(d, 0o700)
        write_secret(d / "credentials.txt", dictionary(role, sec))
        write_secret(d / "ca.pem", pki.ca_pem)
        write_secret(d / "router-cert.pem", pki.certs[role][0])
        write_secret(d / "router-key.pem", pki.certs[role][1])
        conf = router_config(role, sec, d)
        write_secret(d / "router.json5", json.dumps(conf, indent=2) + "\n")
        write_secret(d / PEERS_FILE, json.dumps(
            {"peers": peer_routers(role, sec, addresses)}, indent=2) + "\n")
        for name in role_identities(role):
            write_secret(d / f"{name}.json5", json.dumps(client_config(name, sec, role), indent=2)
                         + "\n")
        folders[role] = d
    return folders


LOCAL_SECRETS = SECRETS_DIR
"""Folder of the one-machine credentials under ``ballcatch up``'s ``--run-dir``."""


def stale_rules(conf: dict[str, Any], role: str) -> list[str]:
    """What a generated router config's access rules lack or have against this code's.

    The rules are made from :data:`schemas.streams.STREAMS`: a credential folder generated by
    an older version (before a stream gained a reader, say) would deny that reader, and the
    system would wait for data its router drops. Each subject of ``conf`` is given the rules
    :func:`access_control` would give it now; the result names every rule that differs
    (empty: up to date).
    """
    acl = conf.get("access_control") or {}
    have = {str(r.get("id")): r for r in acl.get("rules", []) if isinstance(r, dict)}
    want: dict[str, dict[str, Any]] = {}
    for subj in acl.get("subjects", []):
        sid = str(subj.get("id", "")) if isinstance(subj, dict) else ""
        if sid.startswith(("user-", "router-")):
            want.update((r["id"], r) for r in _rules_of(sid, grants_of(role, sid)))
    out = []
    for rid in sorted(set(have) | set(want)):
        if rid not in have:
            out.append(f"{rid}: missing ({', '.join(want[rid]['key_exprs'])})")
        elif rid not in want:
            out.append(f"{rid}: no longer a rule")
        elif have[rid] != want[rid]:
            miss = sorted(set(want[rid]["key_exprs"]) - set(have[rid].get("key_exprs", [])))
            extra = sorted(set(have[rid].get("key_exprs", [])) - set(want[rid]["key_exprs"]))
            parts = ([f"lacks {', '.join(miss)}"] if miss else []) + (
                [f"has {', '.join(extra)}"] if extra else [])
            out.append(f"{rid}: {'; '.join(parts) or 'differs'}")
    return out


def check_folder(folder: Path, role: str) -> None:
    """Refuse a credential folder whose router rules are not this code's (:func:`stale_rules`).

    Raises:
        ConfigError: the folder's ``router.json5`` is unreadable or its rules are stale; the
            message names the rules and how to make new ones.
    """
    path = folder / "router.json5"
    try:
        conf = json.loads(path.read_text())
    except (OSError, ValueError) as exc:
        raise ConfigError(f"{path}: unreadable ({exc})") from exc
    stale = stale_rules(conf, role)
    if stale:
        shown = "; ".join(stale[:4]) + (f"; and {len(stale) - 4} more" if len(stale) > 4 else "")
        raise ConfigError(
            f"{path}: its access rules were generated from another stream table (an older "
            f"version?): {shown}. Generate the credentials again "
            f"(python -m ballcatch.security --out DIR) and give every PC its new folder")


def local_credentials(run_dir: Path) -> Path:
    """The one-machine (role ``all``) credentials in ``run_dir/secrets``, made on first use.

    Made again when their access rules are not this code's (:func:`stale_rules`): they are
    this machine's own, and an older version's rules would deny a stream added since.
    Returns the folder to pass as ``--secure`` (it holds ``all/``, mode 0700, files 0600).
    """
    out = run_dir / LOCAL_SECRETS
    router = out / "all" / "router.json5"
    if router.is_file():
        try:
            stale = stale_rules(json.loads(router.read_text()), "all")
        except ValueError:
            stale = ["unreadable"]
        if stale:
            print(f"credentials: {out / 'all'} had access rules of another version "
                  f"({len(stale)} differ): made again")
            generate(out, ["all"])
    else:
        generate(out, ["all"])
    return out


def _addresses(items: list[str]) -> dict[str, tuple[str, ...]]:
    """``ROLE=IP`` flags over the defaults (a role named replaces its default)."""
    out: dict[str, tuple[str, ...]] = {}
    for item in items:
        role, sep, ip = item.partition("=")
        if not sep or role not in _roles():
            raise ConfigError(f"--address {item!r}: expected ROLE=IP with ROLE one of "
                              f"{', '.join(sorted(_roles()))}")
        out[role] = (*out.get(role, ()), ip)
    merged = dict(LAB_ADDRESSES)
    if "control-pc" in out and "control-pc-nosim" not in out:
        out["control-pc-nosim"] = out["control-pc"]
    merged.update(out)
    return merged


def main(argv: list[str] | None = None) -> int:
    """``python -m ballcatch.security --out secrets [--role vision-pc ...] [--address R=IP]``."""
    p = argparse.ArgumentParser(prog="ballcatch-credentials", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--out", type=Path, default=Path("secrets"), help="output folder")
    p.add_argument("--role", action="append", choices=sorted(_roles()), default=None,
                   help="only these roles (default: all); one generation for all hosts, "
                   "since the routers' passwords, ids and CA must agree")
    p.add_argument("--address", action="append", default=[], metavar="ROLE=IP",
                   help="a lab address of ROLE's host for its certificate (default: "
                   + ", ".join(f"{r}={a[0]}" for r, a in LAB_ADDRESSES.items()) + ")")
    p.add_argument("--force", action="store_true", help="overwrite an existing folder")
    ns = p.parse_args(argv)
    try:
        addresses = _addresses(ns.address)
    except ConfigError as exc:
        print(exc, file=sys.stderr)
        return 2
    if ns.out.exists() and any(ns.out.iterdir()) and not ns.force:
        print(f"{ns.out} exists and is not empty; --force replaces every password",
              file=sys.stderr)
        return 2
    try:
        folders = generate(ns.out, ns.role, addresses=addresses)
    except ConfigError as exc:
        print(exc, file=sys.stderr)
        return 2
    for role, d in folders.items():
        print(f"{role}: {d}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
