"""A copied credential folder used from another address stops the router (issue 30 item 4).

Zenoh 1.10 authenticates a router by its certificate and password, both in a copied folder,
and has no access-control subject for the remote address: ``services.router`` checks each
link against ``router-peers.json`` (the addresses the peer's certificate names) and stops on
a known router's id from any other address, naming it. The real router, from its address,
links as before.
"""

from __future__ import annotations

import json
import subprocess
import sys
import time
from pathlib import Path

import pytest

from ballcatch.security import PEERS_FILE, generate
from services.netutil import free_port
from services.router import EXIT_FOREIGN_LINK, LinkGuard, locator_address
from tests.deploy.lab import open_router, router_conf, wait

ROOT = Path(__file__).resolve().parents[2]


def test_locators_give_their_address():
    """tls/tcp, IPv4 and bracketed IPv6, with or without metadata; a name gives None."""
    assert str(locator_address("tls/10.0.0.1:7447")) == "10.0.0.1"
    assert str(locator_address("tcp/[::1]:41000#iface=lo")) == "::1"
    assert locator_address("tcp/localhost:7447") is None


def test_the_generated_peers_name_each_linked_router_and_its_addresses(tmp_path: Path):
    """Each hub lists the vision router with its id and its certificate's addresses."""
    folders = generate(tmp_path / "s", ["vision-pc", "control-pc"],
                       addresses={"vision-pc": ("10.9.0.1",), "control-pc": ("10.9.0.2",)})
    guard = LinkGuard.load(folders["control-pc"] / PEERS_FILE)
    zid = json.loads((folders["vision-pc"] / "router.json5").read_text())["id"]
    assert [p.name for p in guard.peers.values()] == ["router-vision-pc"]
    assert guard.check(zid, "tls/10.9.0.1:50000") is None
    assert guard.check(zid, "tls/127.0.0.1:50000") is None  # its certificate names it
    reason = guard.check(zid, "tls/10.9.0.77:50000")
    assert reason is not None and "router-vision-pc" in reason and "10.9.0.77" in reason
    assert guard.check("ab" * 16, "tls/10.9.0.77:50000") is None  # not a router's id


@pytest.mark.parametrize("bad", [
    "not json", json.dumps({"peers": [{"name": "r", "zid": "xyz", "addresses": []}]}),
    json.dumps({"peers": [{"name": "r", "zid": "ab", "addresses": ["no-ip"]}]}),
    json.dumps([1, 2]),
])
def test_a_bad_peers_file_fails_at_start_with_the_field_named(tmp_path: Path, bad: str):
    from schemas.errors import ConfigError

    (tmp_path / "p.json").write_text(bad)
    with pytest.raises(ConfigError, match="--peers"):
        LinkGuard.load(tmp_path / "p.json")


def _hub(tmp_path: Path, folder: Path, listen: list[str], peers: dict[str, object]):
    conf = tmp_path / "hub.json5"
    conf.write_text(json.dumps(router_conf(folder, listen, marker=False)))
    (tmp_path / "peers.json").write_text(json.dumps(peers))
    log = open(tmp_path / "hub.log", "wb")  # noqa: SIM115 - closed with the process
    return subprocess.Popen([sys.executable, "-m", "services.router", "--config", str(conf),
                             "--peers", str(tmp_path / "peers.json")], cwd=ROOT,
                            env={"PYTHONPATH": str(ROOT), "PATH": "/usr/bin:/bin"},
                            stdout=log, stderr=subprocess.STDOUT)


def test_a_known_router_from_a_foreign_address_stops_the_hub(tmp_path: Path):
    """The vision router's own folder, linking from an address its peers entry does not name.

    First the entry names 127.0.0.1 (where it links from): the hub stays up with it linked.
    Then the entry names only the lab address 10.9.0.1, as on a lab whose vision PC is at
    10.9.0.1, and the same folder links from 127.0.0.1, another host for that entry: the hub
    stops with its exit status for this fault and logs the router, the address and the
    allowed ones.
    """
    folders = generate(tmp_path / "s", ["vision-pc", "control-pc"],
                       addresses={"vision-pc": ("10.9.0.1",), "control-pc": ("10.9.0.2",)})
    entry = json.loads((folders["control-pc"] / PEERS_FILE).read_text())
    for allowed, expect_up in ((["127.0.0.1"], True), (["10.9.0.1"], False)):
        run = tmp_path / ("ok" if expect_up else "copy")
        run.mkdir()
        port = free_port()
        lab = f"tls/127.0.0.1:{port}"
        entry["peers"][0]["addresses"] = allowed
        hub = _hub(run, folders["control-pc"], [lab], entry)
        vision = None
        try:
            log_file = run / "hub.log"
            assert wait(lambda f=log_file: b"router up" in f.read_bytes(), 30.0)
            vision = v = open_router(folders["vision-pc"], [f"tcp/127.0.0.1:{free_port()}"],
                                     [lab], acl=False)
            if expect_up:
                assert wait(lambda v=v: len(list(v.info.routers_zid())) == 1, 30.0)
                time.sleep(1.0)
                assert hub.poll() is None, (run / "hub.log").read_text()
            else:
                hub.wait(timeout=30.0)
                assert hub.returncode == EXIT_FOREIGN_LINK, (run / "hub.log").read_text()
                log = (run / "hub.log").read_text()
                assert "foreign router link" in log and "router-vision-pc" in log
                assert "127.0.0.1" in log and "10.9.0.1" in log
        finally:
            if vision is not None:
                vision.close()
            if hub.poll() is None:
                hub.terminate()
                hub.wait(timeout=15.0)
