"""``ballcatch record`` / ``replay``: MCAP with JSON-schema channels, exact lockstep replay."""

from __future__ import annotations

import json
import logging
from pathlib import Path

import pytest

from ballcatch.cli import main
from ballcatch.mcap_log import read_messages, replay
from schemas.camera import CameraFrameHeader
from schemas.keys import Keys
from schemas.robot import JointState
from services.node import ZenohNode
from services.zenoh_config import ZenohArgs
from tests.app.test_topics import _Publisher


@pytest.fixture(scope="module")
def recorded(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """One in-process throw (seed 3) recorded through the bus's taps, pixels included."""
    path = tmp_path_factory.mktemp("mcap") / "throw.mcap"
    assert main(["record", str(path), "--in-process", "--seed", "3", "--frames"]) == 0
    return path


def test_channels_are_json_with_json_schemas_from_the_models(recorded: Path):
    """Every channel is JSON with a jsonschema named after its model; messages validate."""
    from mcap.reader import make_reader

    with open(recorded, "rb") as f:
        summary = make_reader(f, validate_crcs=True).get_summary()
    assert summary is not None
    schemas = {s.id: s for s in summary.schemas.values()}
    topics = {c.topic: c for c in summary.channels.values()}
    assert {"bc/smartsix/robot/joint_state", "bc/smartsix/vision/ball",
            "bc/smartsix/estimator/estimate", "bc/smartsix/camera/frame"} <= set(topics)
    for c in topics.values():
        s = schemas[c.schema_id]
        if c.topic.endswith("/image"):
            continue
        assert c.message_encoding == "json" and s.encoding == "jsonschema"
        assert json.loads(s.data)["title"] == s.name.removeprefix("ballcatch.")
    msgs = list(read_messages(recorded))
    frames = [m for k, m, _ in msgs if k.endswith("camera/frame")]
    assert frames and all(isinstance(m, CameraFrameHeader) for m in frames)
    jsonschema = pytest.importorskip("jsonschema")
    with open(recorded, "rb") as f:
        for schema, _, m in make_reader(f).iter_messages(topics=["bc/smartsix/vision/ball"]):
            jsonschema.validate(json.loads(m.data), json.loads(schema.data))


def test_frames_are_foxglove_raw_images_of_their_window(recorded: Path):
    """With frames: each header has a foxglove.RawImage of its window's RGB pixels."""
    import base64

    from mcap.reader import make_reader

    headers = {m.seq: m for k, m, _ in read_messages(recorded) if k.endswith("camera/frame")}
    with open(recorded, "rb") as f:
        images = [(s, json.loads(m.data), m.sequence) for s, _, m in make_reader(f)
                  .iter_messages(topics=["bc/smartsix/camera/frame/image"])]
    assert len(images) == len(headers) > 0
    for schema, img, seq in images:
        h = headers[seq]
        assert schema.name == "foxglove.RawImage" and img["encoding"] == "rgb8"
        assert (img["width"], img["height"], img["step"]) == (h.roi.w, h.roi.h, h.roi.w * 3)
        assert len(base64.b64decode(img["data"])) == h.payload_size()
        ns = img["timestamp"]["sec"] * 10**9 + img["timestamp"]["nsec"]
        assert ns == round(h.stamp * 1e9)


def test_replay_reproduces_the_estimator_and_controller_exactly(recorded: Path):
    """A fresh estimator and controller fed the recorded inputs give the recorded outputs."""
    [r] = replay(recorded)
    assert r["estimates_recorded"] > 10
    assert r["estimates_equal"] == r["estimates_replayed"] == r["estimates_recorded"]
    assert r["commands_equal"] == r["commands_recorded"] == r["joint_states"]
    assert r["phases_equal"] == r["phases_compared"] > 0
    assert r["max_catch_point_diff_m"] == 0.0


def test_replay_shows_a_different_estimator(recorded: Path, capsys):
    """The paper's estimator on a recording of the best one: the summary shows differences."""
    rc = main(["replay", str(recorded), "--profile", "paper", "--no-controller"])
    out = capsys.readouterr().out
    assert rc == 0 and "differences above" in out
    [r] = replay(recorded, profile="paper", controller=False)
    assert r["estimates_equal"] < r["estimates_recorded"]
    assert "commands_recorded" in r and r["commands_replayed"] == 0


def test_record_from_a_live_router(router: str, tmp_path: Path, monkeypatch, capsys):
    """``ballcatch record`` over Zenoh writes the messages it receives, decoded, in order."""
    monkeypatch.chdir(tmp_path)  # no local credentials: the router has no access control
    node = ZenohNode("bridge", ZenohArgs(mode="client", connect=(router,)), Keys("test"),
                     logging.getLogger("pub"))
    pub = _Publisher(node)
    out = tmp_path / "live.mcap"
    try:
        rc = main(["record", str(out), "--connect", router, "--robot", "test",
                   "--count", "20", "--duration", "60"])
    finally:
        pub.close()
        node.close()
    assert rc == 0 and "20 messages" in capsys.readouterr().out
    msgs = [(k, m) for k, m, _ in read_messages(out)]
    assert len(msgs) == 20 and {k for k, _ in msgs} == {"bc/test/robot/joint_state"}
    steps = [m.step for _, m in msgs if isinstance(m, JointState)]
    assert steps == list(range(steps[0], steps[0] + 20))


@pytest.mark.parametrize("argv, words", [
    (["replay", "nope.mcap"], "no such file"),
    (["replay", "junk.mcap"], "not a readable MCAP file"),
    (["record", "x.mcap", "--key", "robot/nope"], "--key 'robot/nope'"),
])
def test_bad_input_is_one_line_and_exit_2(argv, words, tmp_path: Path, monkeypatch, capsys):
    """A missing or broken file and an unknown key: one line naming it, exit code 2."""
    monkeypatch.chdir(tmp_path)
    (tmp_path / "junk.mcap").write_bytes(b"not an mcap file at all")
    rc = main(argv)
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2 and len(err) == 1 and words in err[0], err


def test_a_recording_that_lost_joint_states_says_so(recorded: Path):
    """Two joint states missing in flight: counted as lost, and the estimates differ."""
    from ballcatch.mcap_log import build_replay_handlers, compare, episodes, replay_episode

    records = [(k, m) for k, m, _ in read_messages(recorded)]
    ests = [m for k, m in records if k.endswith("estimator/estimate")]
    t_mid = ests[len(ests) // 2].stamp  # [s] in flight, while the estimator updates
    js = [(abs(m.stamp - t_mid), i) for i, (k, m) in enumerate(records)
          if k.endswith("robot/joint_state")]
    drop = {i for _, i in sorted(js)[:3:2]}  # two joint states near it, not neighbours
    [ep] = episodes([r for i, r in enumerate(records) if i not in drop])
    est, ctl = build_replay_handlers("best", controller=False)
    r = compare(ep, replay_episode(ep, est, ctl, 1))
    assert r["joint_states_lost"] == 2 and r["vision_lost"] == 0
    assert r["estimates_equal"] < r["estimates_recorded"]


def test_throws_split_where_simulated_time_restarts(recorded: Path):
    """In process the steps run on across throws; the stamps restart: two throws, each exact."""
    from ballcatch.mcap_log import build_replay_handlers, compare, episodes, replay_episode

    one = [(k, m) for k, m, _ in read_messages(recorded)]
    later = [(k, m.model_copy(update={"step": m.step + 10_000}) if isinstance(m, JointState)
              else m) for k, m in one]
    eps = episodes(one + later)
    assert len(eps) == 2 and len(eps[0].joints) == len(eps[1].joints)
    for i, ep in enumerate(eps):
        est, _ = build_replay_handlers("best", controller=False)
        r = compare(ep, replay_episode(ep, est, None, i + 1))
        assert r["estimates_equal"] == r["estimates_recorded"] > 0
