"""Credentials on a secured router (zenoh 1.10): the files, and who may connect at all.

Who may publish, query, answer and declare what is ``tests/deploy/test_attacks.py``.
"""

from __future__ import annotations

import json
from collections.abc import Iterator
from pathlib import Path

import pytest
import zenoh

from ballcatch.security import generate
from services.netutil import free_port
from services.zenoh_config import ZenohArgs, build_config
from tests.deploy.lab import drop_key


def _open_router(folder: Path, listen: str) -> zenoh.Session:
    conf = json.loads((folder / "router.json5").read_text())
    conf["listen"] = {"endpoints": [listen]}
    return zenoh.open(zenoh.Config.from_json5(json.dumps(conf)))


@pytest.fixture()
def secured(tmp_path: Path) -> Iterator[tuple[Path, str]]:
    """The one-machine role's router (every identity local) on a free loopback port."""
    folders = generate(tmp_path / "secrets")
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    router = _open_router(folders["all"], endpoint)
    yield folders["all"], endpoint
    router.close()


def test_generated_files_are_private_and_accepted_by_zenoh(tmp_path: Path):
    """Every generated file is mode 0600 and parses as a zenoh config; no CA key is kept."""
    folders = generate(tmp_path / "s")
    for folder in folders.values():
        for f in folder.iterdir():
            assert f.stat().st_mode & 0o077 == 0, f
            if f.suffix == ".json5":
                zenoh.Config.from_file(str(f))
        assert sorted(p.name for p in folder.glob("*.pem")) == [
            "ca.pem", "router-cert.pem", "router-key.pem"]
    assert (folders["vision-pc"] / "vision.json5").is_file()
    assert not (folders["vision-pc"] / "controller.json5").exists()
    assert not list((tmp_path / "s").rglob("*ca-key*"))


def test_no_blanket_allow_and_default_deny(tmp_path: Path):
    """Default deny; every allow rule names keys of the stream table, never ``bc/**``."""
    for folder in generate(tmp_path / "s").values():
        ac = json.loads((folder / "router.json5").read_text())["access_control"]
        assert ac["default_permission"] == "deny"
        assert {r["permission"] for r in ac["rules"]} == {"allow"}
        keys = {k for r in ac["rules"] for k in r["key_exprs"]}
        assert not {k for k in keys if k.endswith("**") or k in ("bc/*", "bc/*/*")}, keys


def test_session_without_valid_credentials_cannot_connect(secured: tuple[Path, str],
                                                          tmp_path: Path):
    """No credentials, or a wrong password, and the router refuses the session."""
    _, endpoint = secured
    with pytest.raises(zenoh.ZError):
        zenoh.open(build_config(ZenohArgs(mode="client", connect=(endpoint,))))
    bad = tmp_path / "bad.json5"
    bad.write_text(json.dumps({"mode": "client", "transport": {"auth": {"usrpwd": {
        "user": "controller", "password": "not-the-password"}}}}))
    with pytest.raises(zenoh.ZError):
        zenoh.open(build_config(ZenohArgs(mode="client", connect=(endpoint,), config=bad)))


def test_local_credentials_are_made_once_and_private(tmp_path: Path):
    """``ballcatch up`` (role all) makes its credentials on first use and keeps them.

    The folder is 0700, every file 0600, a second call changes nothing, and the router
    started from them refuses a session without credentials.
    """
    from ballcatch.security import local_credentials

    folder = local_credentials(tmp_path / "runs")
    assert folder == tmp_path / "runs" / "secrets"
    assert (folder / "all").stat().st_mode & 0o077 == 0
    assert all(f.stat().st_mode & 0o077 == 0 for f in (folder / "all").iterdir())
    before = (folder / "all" / "operator.json5").read_text()
    assert local_credentials(tmp_path / "runs") == folder
    assert (folder / "all" / "operator.json5").read_text() == before
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    router = _open_router(folder / "all", endpoint)
    try:
        with pytest.raises(zenoh.ZError):
            zenoh.open(build_config(ZenohArgs(mode="client", connect=(endpoint,))))
        zenoh.open(build_config(ZenohArgs(mode="client", connect=(endpoint,),
                                          config=folder / "all" / "operator.json5"))).close()
    finally:
        router.close()



def test_every_generated_folder_has_this_codes_rules(tmp_path: Path):
    """stale_rules is empty for every role's fresh folder (the check accepts what we make)."""
    from ballcatch.security import stale_rules

    for role, folder in generate(tmp_path / "sec").items():
        assert stale_rules(json.loads((folder / "router.json5").read_text()), role) == [], role


def test_rules_of_an_older_version_are_refused_with_the_rules_named(tmp_path: Path):
    """A lab folder whose sim may not read controller/status (made before #16): refused.

    That folder once started a system that waited on data its router dropped (every throw
    a lockstep fault); `ballcatch up --secure` now fails at start, naming the rules.
    """
    from ballcatch.launcher import secure_folder
    from schemas.errors import ConfigError

    folder = generate(tmp_path / "sec", ["control-pc"])["control-pc"]
    drop_key(folder / "router.json5", "user-sim", "bc/*/controller/status")
    with pytest.raises(ConfigError) as err:
        secure_folder(tmp_path / "sec", "control-pc")
    msg = str(err.value)
    assert "user-sim:ingress:declare_subscriber: lacks bc/*/controller/status" in msg
    assert "python -m ballcatch.security --out DIR" in msg


def test_stale_local_credentials_are_made_again(tmp_path: Path):
    """The one-machine folder is this machine's own: made again, with this code's rules."""
    from ballcatch.security import local_credentials, stale_rules

    folder = local_credentials(tmp_path / "runs")
    router = folder / "all" / "router.json5"
    drop_key(router, "user-sim", "bc/*/controller/status")
    assert stale_rules(json.loads(router.read_text()), "all")
    assert local_credentials(tmp_path / "runs") == folder
    assert stale_rules(json.loads(router.read_text()), "all") == []


def _passwords(folder: Path) -> dict[str, str]:
    return dict(line.split(":", 1) for line in (folder / "credentials.txt").read_text().split())


def test_each_host_has_its_own_password_for_every_identity(tmp_path: Path):
    """No password opens a session on two hosts' routers (issue 30 item 4).

    The operator of every folder and the services present on several hosts each have a
    password of their own; a router's password is in its folder and in the dictionary of
    the router it logs in to.
    """
    folders = generate(tmp_path / "s")
    seen: dict[str, list[str]] = {}
    for role, folder in folders.items():
        for name, pw in _passwords(folder).items():
            if not name.startswith("router-"):
                seen.setdefault(pw, []).append(f"{role}/{name}")
    assert all(len(v) == 1 for v in seen.values()), [v for v in seen.values() if len(v) > 1]
    vision_router = json.loads((folders["vision-pc"] / "router.json5").read_text())
    pw = vision_router["transport"]["auth"]["usrpwd"]["password"]
    holders = sorted(r for r, f in folders.items() if pw in _passwords(f).values())
    assert holders == ["control-pc", "control-pc-nosim"]  # the hubs it logs in to


def test_another_hosts_folder_opens_no_session_here(tmp_path: Path):
    """The vision PC's operator and vision identities, tried on the control PC's router."""
    folders = generate(tmp_path / "s")
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    router = _open_router(folders["control-pc"], endpoint)
    try:
        zenoh.open(build_config(ZenohArgs(  # the control PC's own operator gets in
            mode="client", connect=(endpoint,),
            config=folders["control-pc"] / "operator.json5"))).close()
        for name in ("operator", "vision"):
            with pytest.raises(zenoh.ZError):
                zenoh.open(build_config(ZenohArgs(
                    mode="client", connect=(endpoint,),
                    config=folders["vision-pc"] / f"{name}.json5")))
    finally:
        router.close()


def test_the_dashboards_id_is_written_only_in_its_own_hosts_folder(tmp_path: Path):
    """Its fixed Zenoh id (issue 30 item 5) is per host, and no other host's folder has it."""
    folders = generate(tmp_path / "s")
    ids = {r: json.loads((f / "dashboard.json5").read_text())["id"]
           for r, f in folders.items() if (f / "dashboard.json5").is_file()}
    assert len(set(ids.values())) == len(ids) >= 2
    for role, zid in ids.items():
        having = sorted(r for r, f in folders.items()
                        if any(zid in p.read_text() for p in f.glob("*.json5")))
        assert having == [role]
