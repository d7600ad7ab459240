"""Access control on a secured router (zenoh 1.10): who may connect, who may publish what."""

from __future__ import annotations

import json
import threading
import time
from collections.abc import Iterator
from pathlib import Path

import pytest
import zenoh

from services.netutil import free_port
from services.security import generate
from services.zenoh_config import ZenohArgs, build_config

ROBOT = "acl"
MARKER = f"bc/{ROBOT}/test/marker"  # not a protected stream: anyone may publish it


def _open_router(folder: Path, listen: str, connect: tuple[str, ...] = (),
                 acl: bool = True) -> zenoh.Session:
    conf = json.loads((folder / "router.json5").read_text())
    conf["listen"] = {"endpoints": [listen]}
    conf["connect"] = {"endpoints": list(connect)}
    conf["access_control"]["enabled"] = acl
    return zenoh.open(zenoh.Config.from_json5(json.dumps(conf)))


def _client(folder: Path, name: str, endpoint: str) -> zenoh.Session:
    return zenoh.open(build_config(ZenohArgs(mode="client", connect=(endpoint,),
                                             config=folder / f"{name}.json5")))


def _wait(pred, timeout_s: float = 10.0) -> bool:  # type: ignore[no-untyped-def]
    """Bounded polling of a condition that another thread makes true."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if pred():
            return True
        time.sleep(0.02)
    return bool(pred())


class Inbox:
    """Samples received by one subscriber, with an event per key."""

    def __init__(self, session: zenoh.Session, key_expr: str) -> None:
        """Subscribe ``session`` to ``key_expr``."""
        self.got: list[tuple[str, bytes]] = []
        self.cond = threading.Condition()
        self.sub = session.declare_subscriber(key_expr, self._on)

    def _on(self, s: zenoh.Sample) -> None:
        with self.cond:
            self.got.append((str(s.key_expr), s.payload.to_bytes()))
            self.cond.notify_all()

    def wait_for(self, payload: bytes, timeout_s: float = 10.0) -> bool:
        """Wait until a sample with ``payload`` has arrived."""
        with self.cond:
            return self.cond.wait_for(lambda: any(p == payload for _, p in self.got),
                                      timeout_s)

    def payloads(self, key: str) -> list[bytes]:
        """Payloads received on ``key``."""
        with self.cond:
            return [p for k, p in self.got if k == key]


def _matched(session: zenoh.Session, key: str) -> zenoh.Publisher:
    """A publisher on ``key`` that already knows a subscriber matches it."""
    pub = session.declare_publisher(key)
    assert _wait(lambda: pub.matching_status.matching), f"no subscriber seen for {key}"
    return pub


@pytest.fixture()
def secured(tmp_path: Path) -> Iterator[tuple[Path, str]]:
    """The one-machine role's router (every identity local) on a free loopback port."""
    folders = generate(tmp_path / "secrets")
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    router = _open_router(folders["all"], endpoint)
    yield folders["all"], endpoint
    router.close()


def test_generated_files_are_private_and_accepted_by_zenoh(tmp_path: Path):
    """Every generated file is mode 0600 and parses as a zenoh config."""
    folders = generate(tmp_path / "s")
    for folder in folders.values():
        for f in folder.iterdir():
            assert f.stat().st_mode & 0o077 == 0, f
            if f.suffix == ".json5":
                zenoh.Config.from_file(str(f))
    assert (folders["vision-pc"] / "vision.json5").is_file()
    assert not (folders["vision-pc"] / "controller.json5").exists()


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


@pytest.mark.parametrize(("key", "owner", "intruder"), [
    ("robot/joint_cmd", "controller", "vision"),
    ("robot/joint_cmd", "controller", "operator"),
    ("hand/cmd", "controller", "bridge"),
    ("sim/joint_ref", "bridge", "controller"),
    ("sim/joint_ref", "c4g_emulator", "vision"),
    ("robot/joint_cmd", "controller", "c4g_emulator"),
    ("sim/truth", "sim", "estimator"),
    ("clock/ack/bridge", "bridge", "controller"),
])
def test_only_the_owner_gets_a_protected_put_through(secured: tuple[Path, str], key: str,
                                                     owner: str, intruder: str):
    """The intruder's put (sent: its publisher matched) never arrives; the owner's does."""
    folder, endpoint = secured
    full = f"bc/{ROBOT}/{key}"
    receiver = "dashboard" if "bridge" in (owner, intruder) else "bridge"
    sessions = [_client(folder, n, endpoint) for n in (receiver, intruder, owner)]
    try:
        rx, bad, good = sessions
        inbox = Inbox(rx, f"bc/{ROBOT}/**")
        bad_pub, good_pub = _matched(bad, full), _matched(good, full)
        marker = _matched(bad, MARKER)
        bad_pub.put(b"intruder")
        marker.put(b"marker")  # same session, same priority: delivered after the put above
        good_pub.put(b"owner")
        assert inbox.wait_for(b"marker") and inbox.wait_for(b"owner")
        assert inbox.payloads(full) == [b"owner"]
    finally:
        for s in sessions:
            s.close()


def _two_routers(tmp_path: Path, vision_acl: bool = True):  # type: ignore[no-untyped-def]
    """Control-PC router, and the vision-PC router connected to it (loopback ports)."""
    folders = generate(tmp_path / "s")
    control_ep, vision_ep = (f"tcp/127.0.0.1:{free_port()}" for _ in range(2))
    routers = [_open_router(folders["control-pc"], control_ep)]
    routers.append(_open_router(folders["vision-pc"], vision_ep, (control_ep,), vision_acl))
    assert _wait(lambda: len(list(routers[1].info.routers_zid())) == 1)
    return folders, control_ep, vision_ep, routers


def test_two_secured_routers_pass_the_system_streams_both_ways(tmp_path: Path):
    """Sim truth flows to the vision PC and vision's ball to the control PC (default deny).

    User/password authenticates only the side that connects; the connecting (vision)
    router knows the accepting one by its fixed Zenoh id, so traffic from it is allowed.
    """
    folders, control_ep, vision_ep, routers = _two_routers(tmp_path)
    sessions: list[zenoh.Session] = []
    try:
        sim = _client(folders["control-pc"], "sim", control_ep)
        est = _client(folders["control-pc"], "estimator", control_ep)
        vision = _client(folders["vision-pc"], "vision", vision_ep)
        sessions += [sim, est, vision]
        at_vision, at_control = Inbox(vision, f"bc/{ROBOT}/**"), Inbox(est, f"bc/{ROBOT}/**")
        _matched(sim, f"bc/{ROBOT}/camera/frame").put(b"frame")
        _matched(vision, f"bc/{ROBOT}/vision/ball").put(b"ball")
        assert at_vision.wait_for(b"frame") and at_control.wait_for(b"ball")
    finally:
        for s in sessions:
            s.close()
        for r in routers:
            r.close()


@pytest.mark.parametrize("vision_acl", [True, False])
def test_vision_identity_cannot_command_the_robot_across_two_routers(tmp_path: Path,
                                                                      vision_acl: bool):
    """Vision's joint_cmd put never reaches the bridge on the control PC.

    Its own router stops it; and with the vision router's ACL off (a tampered vision PC),
    the control router stops it at the vision router's face.
    """
    folders, control_ep, vision_ep, routers = _two_routers(tmp_path, vision_acl)
    sessions: list[zenoh.Session] = []
    try:
        bridge = _client(folders["control-pc"], "bridge", control_ep)
        vision = _client(folders["vision-pc"], "vision", vision_ep)
        sessions += [bridge, vision]
        inbox = Inbox(bridge, f"bc/{ROBOT}/**")
        cmd = _matched(vision, f"bc/{ROBOT}/robot/joint_cmd")
        marker = _matched(vision, MARKER)
        cmd.put(b"intruder")
        marker.put(b"marker")
        assert inbox.wait_for(b"marker")
        assert inbox.payloads(f"bc/{ROBOT}/robot/joint_cmd") == []
    finally:
        for s in sessions:
            s.close()
        for r in routers:
            r.close()
