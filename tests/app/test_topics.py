"""``ballcatch topics``: keys, identities under the access control, echo/list/hz over Zenoh."""

from __future__ import annotations

import json
import logging
import threading
from collections.abc import Iterator
from pathlib import Path

import pytest
import zenoh

from ballcatch.cli import main
from ballcatch.security import generate
from ballcatch.topics import RateStats, expand_key, message_type, plan
from schemas.errors import ConfigError
from schemas.health import ServiceHealth
from schemas.keys import Keys
from schemas.robot import JointState
from services.netutil import free_port
from services.node import ZenohNode
from services.zenoh_config import ZenohArgs

Q7 = (0.0,) * 7


def test_short_keys_expand_with_the_robot_and_map_to_their_schema():
    """A short key gets ``bc/<robot>/``; families map to one type; unknown keys are refused."""
    assert expand_key("robot/joint_state", "smartsix") == "bc/smartsix/robot/joint_state"
    assert message_type("bc/smartsix/health/sim") is ServiceHealth
    assert message_type("bc/x/sim/joint_sensor") is JointState
    with pytest.raises(ConfigError, match="KEY 'robot/nope'"):
        expand_key("robot/nope", "smartsix")


def test_identities_follow_the_stream_table(tmp_path: Path):
    """auto: dashboard for what it reads, operator for the rest; the services' own refused."""
    secrets = generate(tmp_path / "s", ["all"])["all"]
    p = plan(ZenohArgs(connect=("tcp/127.0.0.1:1",)),
             ["robot/joint_state", "health/*", "robot/joint_cmd"], "smartsix", "auto", secrets)
    by = {s.identity: s.keys for s in p.sessions}
    assert by == {"dashboard": ("bc/smartsix/robot/joint_state",),
                  "operator": ("bc/smartsix/health/*",)}
    assert "only bridge read it" in p.refused["bc/smartsix/robot/joint_cmd"]
    none = plan(ZenohArgs(), ["robot/joint_cmd"], "smartsix", "auto", tmp_path / "absent")
    assert [s.identity for s in none.sessions] == [None] and not none.refused


def test_rate_statistics_from_receive_times_and_stamps():
    """100 Hz on receive, 500 Hz by stamp (lockstep runs slower than real time)."""
    st = RateStats()
    for i in range(11):
        st.add(10.0 + i * 0.01, i * 0.002)
    s = st.summary()
    assert s["count"] == 11 and s["rate_hz"] == pytest.approx(100.0)
    assert s["stamp_rate_hz"] == pytest.approx(500.0)
    assert s["max_gap_s"] == pytest.approx(0.01)


class _Publisher:
    """Publishes joint states (and health) on a node until stopped."""

    def __init__(self, node: ZenohNode, health: ZenohNode | None = None) -> None:
        self.node, self.health = node, health
        self.stop = threading.Event()
        self.thread = threading.Thread(target=self._run, daemon=True)
        self.thread.start()

    def _run(self) -> None:
        i = 0
        while not self.stop.wait(0.005):
            self.node.emitter.emit(self.node.keys.joint_state, JointState, stamp=i * 0.002,
                                   step=i, q=Q7, qd=Q7)
            if self.health is not None and i % 10 == 0:
                self.health.publish_health(i * 0.002, "running", {})
            i += 1

    def close(self) -> None:
        self.stop.set()
        self.thread.join(timeout=10)


def test_echo_and_hz_on_a_router_without_access_control(router: str, tmp_path: Path,
                                                         monkeypatch, capsys):
    """`topics echo` prints decoded JointState JSON lines in order; hz reports a rate."""
    monkeypatch.chdir(tmp_path)  # no local credentials here
    node = ZenohNode("bridge", ZenohArgs(mode="client", connect=(router,)), Keys("test"),
                     logging.getLogger("pub"))
    pub = _Publisher(node)
    try:
        rc = main(["topics", "echo", "robot/joint_state", "--robot", "test", "--connect",
                   router, "--count", "5", "--duration", "60"])
        lines = capsys.readouterr().out.splitlines()
        assert rc == 0 and len(lines) == 5
        msgs = [JointState.model_validate_json(x) for x in lines]
        assert [m.step for m in msgs] == list(range(msgs[0].step, msgs[0].step + 5))
        rc = main(["topics", "hz", "robot/joint_state", "--robot", "test", "--connect",
                   router, "--count", "20", "--duration", "60", "--json"])
        last = json.loads(capsys.readouterr().out.splitlines()[-1])
        assert rc == 0 and last["count"] == 20 and last["rate_hz"] > 0
        assert last["stamp_rate_hz"] == pytest.approx(500.0)
    finally:
        pub.close()
        node.close()


@pytest.fixture()
def secured(tmp_path: Path) -> Iterator[tuple[Path, str]]:
    """The local system's credentials in ``runs/secrets`` and its router on a free port."""
    folder = generate(tmp_path / "runs" / "secrets", ["all"])["all"]
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    conf = json.loads((folder / "router.json5").read_text())
    conf["listen"] = {"endpoints": [endpoint]}
    r = zenoh.open(zenoh.Config.from_json5(json.dumps(conf)))
    yield folder, endpoint
    r.close()


def test_list_under_the_access_control(secured: tuple[Path, str], tmp_path: Path,
                                       monkeypatch, capsys):
    """`topics list` reads joint states as the dashboard and health as the operator.

    And it names the keys that no inspection identity may read.
    """
    folder, endpoint = secured
    monkeypatch.chdir(tmp_path)
    bridge = ZenohNode("bridge", ZenohArgs(mode="client", connect=(endpoint,),
                                           config=folder / "bridge.json5"),
                       Keys("smartsix"), logging.getLogger("bridge"))
    sim = ZenohNode("sim", ZenohArgs(mode="client", connect=(endpoint,),
                                     config=folder / "sim.json5"),
                    Keys("smartsix"), logging.getLogger("sim"))
    pub = _Publisher(bridge, sim)
    try:
        rc = main(["topics", "echo", "health/*", "--connect", endpoint, "--count", "1",
                   "--duration", "60"])  # the operator's session: waits for the first
        first = json.loads(capsys.readouterr().out)
        assert rc == 0 and first["key"] == "bc/smartsix/health/sim"
        rc = main(["topics", "list", "--connect", endpoint, "--duration", "3", "--json"])
        rows = [json.loads(x) for x in capsys.readouterr().out.splitlines()]
    finally:
        pub.close()
        bridge.close()
        sim.close()
    assert rc == 0
    seen = {r["key"]: r for r in rows}
    assert seen["bc/smartsix/robot/joint_state"]["type"] == "JointState"
    assert seen["bc/smartsix/health/sim"]["type"] == "ServiceHealth"
    assert "only bridge read it" in seen["bc/smartsix/robot/joint_cmd"]["unavailable"]


def test_a_key_nobody_here_may_read_is_one_line_exit_2(secured: tuple[Path, str],
                                                       tmp_path: Path, monkeypatch, capsys):
    """`topics echo` of a command stream under the access control: the reason and its readers."""
    _, endpoint = secured
    monkeypatch.chdir(tmp_path)
    rc = main(["topics", "echo", "robot/joint_cmd", "--connect", endpoint, "--count", "1"])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2 and len(err) == 1 and "only bridge read it" in err[0]


def test_the_dashboards_one_session_in_use_is_named(secured: tuple[Path, str], tmp_path: Path,
                                                    monkeypatch, capsys):
    """While the dashboard identity is connected, its streams are refused with that reason.

    ``echo`` of a stream only it reads: one line, exit 2; ``list`` still reads what the
    operator may and marks the dashboard's streams as in use.
    """
    folder, endpoint = secured
    monkeypatch.chdir(tmp_path)
    held = zenoh.open(zenoh.Config.from_json5(json.dumps(
        {**json.loads((folder / "dashboard.json5").read_text()),
         "connect": {"endpoints": [endpoint]}})))
    try:
        rc = main(["topics", "echo", "robot/joint_state", "--connect", endpoint,
                   "--count", "1"])
        err = capsys.readouterr().err.strip().splitlines()
        assert rc == 2 and len(err) == 1 and "session is in use" in err[0]
        rc = main(["topics", "list", "--connect", endpoint, "--duration", "0", "--json"])
        rows = {r["key"]: r for r in map(json.loads, capsys.readouterr().out.splitlines())}
    finally:
        held.close()
    assert rc == 0 and "in use" in rows["bc/smartsix/robot/joint_state"]["unavailable"]
    assert "bc/smartsix/health/*" not in rows  # the operator's session was open


def test_a_frame_is_decoded_from_its_header_attachment():
    """Camera frames: the header (attachment) is the message; the pixels are not decoded."""
    from ballcatch.topics import decode_sample
    from schemas.camera import CameraFrameHeader, Roi
    from services.codec import encode

    h = CameraFrameHeader(stamp=1.0, seq=4, source="sim", frame_number=9, full_width=500,
                          full_height=375, roi=Roi(x0=0, y0=0, w=8, h=8))
    got = decode_sample("bc/smartsix/camera/frame", bytes(8 * 8 * 3), encode(h))
    assert got == h


def test_local_credentials_and_a_router_without_access_control(router: str, tmp_path: Path,
                                                                 monkeypatch, capsys):
    """Local credentials, but a router without access control: read without logging in.

    After a secured run the credentials stay in runs/secrets; `up --insecure`'s router
    refuses a session that logs in.
    """
    monkeypatch.chdir(tmp_path)
    generate(tmp_path / "runs" / "secrets", ["all"])
    node = ZenohNode("bridge", ZenohArgs(mode="client", connect=(router,)), Keys("smartsix"),
                     logging.getLogger("pub"))
    pub = _Publisher(node)
    try:
        rc = main(["topics", "echo", "robot/joint_state", "--connect", router,
                   "--count", "2", "--duration", "60"])
    finally:
        pub.close()
        node.close()
    lines = capsys.readouterr().out.splitlines()
    assert rc == 0 and [JointState.model_validate_json(x).source for x in lines] == ["bridge"] * 2
