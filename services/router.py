"""A Zenoh router in a Python process (one per host, started by the deploy scripts).

With ``--peers FILE`` (the credential folder's ``router-peers.json``, written by
``python -m ballcatch.security``) the router checks every link it has against the routers it
links with: a link from a known router's Zenoh id whose remote address is not one its
certificate names is a copied credential folder used from another host. Zenoh 1.10 has no
access-control subject for a remote address and no call that closes one link, so the router
cannot refuse that link alone: it stops (exit status 3), naming the router, its address and
the addresses it may come from. The robot comes to the stop its services make when their
router goes (a lost participant, stale measurements); nothing the copy sends is carried on.
"""

from __future__ import annotations

import ipaddress
import json
import logging
import sys
import threading
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from schemas.errors import BallCatchError, ConfigError
from services.log import log_event, setup_logging
from services.netutil import endpoint_host
from services.process import install_stop
from services.zenoh_config import ZenohArgs, add_zenoh_flags, build_config

PEERS_FILE = "router-peers.json"
"""The routers a host's router links with, and from where (``ballcatch.security``); found
beside ``--config`` when ``--peers`` is not given."""
EXIT_FOREIGN_LINK = 3
"""Exit status of a router that stopped on a known router's link from a foreign address."""

IpAddress = ipaddress.IPv4Address | ipaddress.IPv6Address


def locator_address(locator: str) -> IpAddress | None:
    """The IP address of a Zenoh locator (``tls/10.0.0.1:7447``, ``tcp/[::1]:4000#...``)."""
    try:
        return ipaddress.ip_address(endpoint_host(locator))
    except ValueError:
        return None


@dataclass(frozen=True)
class PeerRouter:
    """A router this one links with: its name, and the addresses its certificate names."""

    name: str
    addresses: frozenset[IpAddress]


class LinkGuard:
    """Which remote addresses each known router's Zenoh id may link from."""

    def __init__(self, peers: dict[str, PeerRouter]) -> None:
        self.peers = peers  # zid (lower-case hex) -> its router

    @staticmethod
    def load(path: Path) -> LinkGuard:
        """Read a ``router-peers.json``.

        Raises:
            ConfigError: the file is missing, not JSON, or a field is wrong (named).
        """
        try:
            data = json.loads(path.read_text())
        except (OSError, ValueError) as exc:
            raise ConfigError(f"--peers {path}: unreadable ({exc})") from exc
        peers: dict[str, PeerRouter] = {}
        items = data.get("peers") if isinstance(data, dict) else None
        if not isinstance(items, list):
            raise ConfigError(f"--peers {path}: expected {{\"peers\": [...]}}")
        for i, p in enumerate(items):
            try:
                zid = str(p["zid"]).lower()
                int(zid, 16)
                addrs = frozenset(ipaddress.ip_address(a) for a in p["addresses"])
                peers[zid] = PeerRouter(str(p["name"]), addrs)
            except (KeyError, TypeError, ValueError) as exc:
                raise ConfigError(f"--peers {path}: peers[{i}]: expected name, zid (hex) and "
                                  f"addresses (IP addresses): {exc}") from exc
        return LinkGuard(peers)

    def check(self, zid: str, remote: str) -> str | None:
        """Why a link from ``zid`` at locator ``remote`` is foreign, or None when it is not.

        Links from ids that are not a known router's (this host's clients, a stranger the
        access control gives nothing) are not this check's business.
        """
        peer = self.peers.get(zid.lower())
        if peer is None:
            return None
        addr = locator_address(remote)
        if addr is not None and addr in peer.addresses:
            return None
        allowed = ", ".join(sorted(str(a) for a in peer.addresses))
        return (f"{peer.name} (zid {zid}) linked from {remote}, an address its certificate "
                f"does not name ({allowed}): a copy of its credential folder on another host")


def guard_links(session: Any, guard: LinkGuard, log: logging.Logger,
                stop: threading.Event, faults: list[str]) -> Any:
    """Check every link now and from now on; on a foreign one log a fault and set ``stop``.

    Returns the link-events listener (keep it referenced).
    """
    def judge(link: Any) -> None:
        reason = guard.check(str(link.zid), str(link.dst))
        if reason is not None:
            faults.append(reason)
            log_event(log, logging.ERROR, "fault: foreign router link, stopping",
                      reason=reason)
            stop.set()

    def on_event(event: Any) -> None:
        if str(event.kind).endswith("PUT"):  # a link opened (DELETE: one closed)
            judge(event.link)

    listener = session.info.declare_link_events_listener(on_event)
    for link in session.info.links():
        judge(link)
    return listener


def main(argv: list[str] | None = None) -> int:
    """``python -m services.router --listen tcp/0.0.0.0:7447 [--connect ...] [--peers F]``."""
    import argparse

    import zenoh

    p = argparse.ArgumentParser(prog="ballcatch-router")
    add_zenoh_flags(p)
    p.add_argument("--peers", type=Path, default=None,
                   help="router-peers.json: stop on a known router's link from an address "
                   "its certificate does not name")
    ns = p.parse_args(argv)
    log = setup_logging("router")
    stop = install_stop()
    args = ZenohArgs(mode="router", connect=tuple(ns.connect), listen=tuple(ns.listen),
                     config=ns.config)
    try:
        peers = ns.peers
        if peers is None and ns.config is not None and (Path(ns.config).parent
                                                        / PEERS_FILE).is_file():
            peers = Path(ns.config).parent / PEERS_FILE
        guard = LinkGuard.load(peers) if peers is not None else None
        session = zenoh.open(build_config(args))
    except BallCatchError as exc:
        log_event(log, logging.ERROR, "cannot start", error=str(exc))
        return 2
    faults: list[str] = []
    listener = guard_links(session, guard, log, stop, faults) if guard is not None else None
    log_event(log, logging.INFO, "router up", zid=str(session.zid()), listen=list(ns.listen),
              guarded=None if guard is None else len(guard.peers))
    stop.wait()
    if listener is not None:
        listener.undeclare()
    session.close()
    log_event(log, logging.INFO, "router stopped", faults=faults)
    return EXIT_FOREIGN_LINK if faults else 0


if __name__ == "__main__":
    sys.exit(main())
