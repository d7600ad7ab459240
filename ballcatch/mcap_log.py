"""``ballcatch record FILE.mcap`` / ``ballcatch replay FILE.mcap``: the bus in MCAP.

**Recording.** One MCAP channel per key (the Zenoh key is the topic), JSON messages whose
schema (``jsonschema``, named ``ballcatch.<Type>``) is generated from the pydantic model,
so Foxglove and the ``mcap`` CLI open the file without this project. ``log_time`` is the
recorder's clock (wall time, nanoseconds), ``publish_time`` the message's own ``stamp``
(simulated time in lockstep, which restarts every throw). Camera frames: the header
(``CameraFrameHeader``), and with ``--frames`` the pixels as a ``foxglove.RawImage`` on
``<key>/image``. :class:`McapRecorder` takes ``(key, message)`` pairs:
the live recorder feeds it from Zenoh (:func:`record_live`, with the identities of
:mod:`ballcatch.topics`), an in-process run from ``bus.taps``.

**Replay.** :func:`replay` reads a recording back, decoded with the same schemas, and feeds
its joint states and vision messages (ball, pitcher) to a *fresh* estimator and controller
(built by their builders from the profile's config, in the run's world: ``--world``) in
process, step by step in the lockstep order (at step k the estimator sees the joint
states of steps before k and the vision of exposures up to t_{k-1}; the controller then
sees the joint state of step k, the vision up to t_k and the replayed estimator's
estimates), and compares their outputs with the recorded ones: estimates in order, joint
commands and controller phases by step. With the same code and configuration a lockstep
recording replays exactly; a difference points at a change in the estimator (or
controller), or at a recording that lost messages (live recording drops to an observer).
"""

from __future__ import annotations

import argparse
import base64
import itertools
import json
import math
import signal
import time
from collections.abc import Iterable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO, Any

from ballcatch.topics import MESSAGE_TYPES, open_tap, tail_of
from schemas.base import Message
from schemas.camera import CameraFrameHeader
from schemas.errors import ConfigError
from schemas.estimate import TrajectoryEstimate
from schemas.health import ControllerStatus
from schemas.keys import Keys
from schemas.robot import JointCommand, JointState
from schemas.vision import BallMeasurement, PitcherHandState
from services.builder import PROFILES
from services.codec import encode
from services.handler import SeqEmitterBase
from services.world import WorldConfig, add_world_flags, load_world

SCHEMA_PREFIX = "ballcatch."
RAW_IMAGE_SCHEMA: dict[str, Any] = {
    "title": "foxglove.RawImage", "type": "object",
    "properties": {
        "timestamp": {"type": "object", "properties": {
            "sec": {"type": "integer", "minimum": 0},
            "nsec": {"type": "integer", "minimum": 0, "maximum": 999999999}}},
        "frame_id": {"type": "string"},
        "width": {"type": "integer", "minimum": 0},
        "height": {"type": "integer", "minimum": 0},
        "encoding": {"type": "string"},
        "step": {"type": "integer", "minimum": 0},
        "data": {"type": "string", "contentEncoding": "base64"},
    },
}
"""Foxglove's RawImage in JSON (its Image and 3D panels show it; bytes as base64)."""
TYPES_BY_NAME: dict[str, type[Message]] = {c.__name__: c for c in MESSAGE_TYPES.values()}


class McapRecorder:
    """Writes ``(key, message)`` pairs to an MCAP file (JSON, JSON-schema channels)."""

    def __init__(self, path: Path, robot: str = "smartsix", frames: bool = False) -> None:
        """Open ``path`` for writing (``frames``: camera pixels too, as images).

        Raises:
            ConfigError: the file cannot be created (its folder is named).
        """
        from mcap.writer import Writer

        try:
            self._file: IO[bytes] = open(path, "wb")  # noqa: SIM115 - closed in close()
        except OSError as exc:
            raise ConfigError(f"FILE {path}: cannot write ({exc.strerror})") from None
        self.path = path
        self._writer = Writer(self._file)
        self._writer.start(profile="", library="ballcatch")
        self._writer.add_metadata("ballcatch", {"robot": robot, "schema_version": "1"})
        self._schemas: dict[type[Message], int] = {}
        self._channels: dict[str, int] = {}
        self.count = 0
        self.frames = frames
        self._image_schema: int | None = None
        self._closed = False

    def _channel(self, key: str, cls: type[Message]) -> int:
        cid = self._channels.get(key)
        if cid is None:
            sid = self._schemas.get(cls)
            if sid is None:
                schema = json.dumps(cls.model_json_schema()).encode()
                sid = self._writer.register_schema(f"{SCHEMA_PREFIX}{cls.__name__}",
                                                   "jsonschema", schema)
                self._schemas[cls] = sid
            cid = self._writer.register_channel(key, "json", sid)
            self._channels[key] = cid
        return cid

    def write(self, key: str, msg: Message, log_time_ns: int | None = None) -> None:
        """Append one message of ``key`` (``log_time_ns``: default the wall clock now)."""
        cid = self._channel(key, type(msg))
        now = time.time_ns() if log_time_ns is None else log_time_ns
        self._writer.add_message(cid, log_time=now, data=encode(msg),
                                 publish_time=round(msg.stamp * 1e9),
                                 sequence=msg.seq & 0xFFFFFFFF)
        self.count += 1

    def write_image(self, key: str, header: CameraFrameHeader, pixels: bytes,
                    log_time_ns: int | None = None) -> None:
        """A frame's pixels as a ``foxglove.RawImage`` (rgb8, its window) on ``KEY/image``."""
        if self._image_schema is None:
            self._image_schema = self._writer.register_schema(
                "foxglove.RawImage", "jsonschema", json.dumps(RAW_IMAGE_SCHEMA).encode())
        topic = f"{key}/image"
        cid = self._channels.get(topic)
        if cid is None:
            cid = self._writer.register_channel(topic, "json", self._image_schema)
            self._channels[topic] = cid
        ns = round(header.stamp * 1e9)
        r = header.roi
        data = json.dumps({"timestamp": {"sec": ns // 10**9, "nsec": ns % 10**9},
                           "frame_id": "camera", "width": r.w, "height": r.h,
                           "encoding": "rgb8", "step": r.w * 3,
                           "data": base64.b64encode(pixels).decode()}).encode()
        now = time.time_ns() if log_time_ns is None else log_time_ns
        self._writer.add_message(cid, log_time=now, data=data, publish_time=ns,
                                 sequence=header.seq & 0xFFFFFFFF)

    def tap(self, key: str, msg: Message, payload: bytes | None) -> None:
        """The in-process bus's tap signature (``bus.taps.append(recorder.tap)``)."""
        self.write(key, msg)
        if self.frames and payload is not None and isinstance(msg, CameraFrameHeader):
            self.write_image(key, msg, payload)

    def close(self) -> None:
        """Write the summary and close the file (idempotent)."""
        if not self._closed:
            self._closed = True
            self._writer.finish()
            self._file.close()

    def __enter__(self) -> McapRecorder:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def read_messages(path: Path) -> Iterator[tuple[str, Message, int]]:
    """``(key, message, log_time_ns)`` of a recording, in log-time order.

    Raises:
        ConfigError: not an MCAP file, or a message that does not validate (named).
    """
    from mcap.exceptions import McapError
    from mcap.reader import make_reader

    if not path.is_file():
        raise ConfigError(f"FILE {path}: no such file")
    with open(path, "rb") as f:
        try:
            for schema, channel, m in make_reader(f).iter_messages():
                name = schema.name if schema is not None else ""
                cls = TYPES_BY_NAME.get(name.removeprefix(SCHEMA_PREFIX))
                if cls is None:
                    continue  # a channel of another tool
                try:
                    msg = cls.model_validate_json(m.data)
                except ValueError as exc:
                    raise ConfigError(f"FILE {path}: {channel.topic} at {m.log_time}: "
                                      f"{str(exc).splitlines()[0]}") from None
                yield channel.topic, msg, m.log_time
        except McapError as exc:
            raise ConfigError(f"FILE {path}: not a readable MCAP file ({exc})") from None


def record_in_process(path: Path, seeds: list[int], profile: str = "best",
                      frames: bool = False) -> list[Any]:
    """Run the throws of ``seeds`` in this process and record the bus into ``path``.

    As ``campaign --in-process`` runs them; every message of the bus is recorded (commands
    and servo references included; no clock ticks: the in-process bus has none). Returns
    the throws' results.
    """
    from ballcatch.workers import close_handlers, make_bus, run_throw

    bus = make_bus(profile)
    results = []
    try:
        with McapRecorder(path, "smartsix", frames) as rec:
            bus.taps.append(rec.tap)
            for i, seed in enumerate(seeds):
                results.append(run_throw(bus, i, seed))
    finally:
        close_handlers(bus.handlers)
    return results


def record_main(ns: argparse.Namespace) -> int:
    """``ballcatch record``: from the router (:func:`record_live`) or ``--in-process``."""
    if not ns.in_process:
        return record_live(ns)
    from ballcatch.throw_client import result_line

    seeds = list(range(ns.seed, ns.seed + ns.throws))
    for r in record_in_process(ns.file, seeds, ns.profile, ns.frames):
        print(result_line(r), flush=True)
    print(f"{len(seeds)} throws recorded in {ns.file}")
    return 0


def record_live(ns: argparse.Namespace) -> int:
    """``ballcatch record``: every readable key from the router into ``ns.file``."""
    bad = [k for k in ns.key if k not in MESSAGE_TYPES]
    if bad:
        raise ConfigError(f"--key {bad[0]!r}: expected one of {', '.join(MESSAGE_TYPES)}")
    tails = [t for t in MESSAGE_TYPES if not ns.key or t in ns.key]
    signal.signal(signal.SIGTERM, _interrupt)  # kill / systemd stop: the file is finished
    until = time.monotonic() + (ns.duration if ns.duration is not None else math.inf)
    with open_tap(ns, tails) as tap, McapRecorder(ns.file, ns.robot, ns.frames) as rec:
        for key, why in tap.unavailable.items():
            print(f"not recorded: {key}: {why}", flush=True)
        print(f"recording to {ns.file} (Ctrl-C stops)", flush=True)
        try:
            for seen in tap.take(until):
                if seen.msg is not None:
                    rec.write(seen.key, seen.msg)
                    if ns.frames and seen.pixels is not None \
                            and isinstance(seen.msg, CameraFrameHeader):
                        rec.write_image(seen.key, seen.msg, seen.pixels)
                if ns.count is not None and rec.count >= ns.count:
                    break
        except KeyboardInterrupt:
            pass
        n = rec.count
    print(f"{n} messages in {ns.file}")
    return 0


def _interrupt(signum: int, frame: object) -> None:
    raise KeyboardInterrupt


# --------------------------------------------------------------------------- replay
class _Outputs(SeqEmitterBase):
    """An emitter that keeps what a replayed handler emits."""

    def __init__(self, source: str) -> None:
        super().__init__(source)
        self.out: list[tuple[str, Message]] = []

    def emit(self, key: str, cls: type[Any], payload: bytes | None = None,
             **fields: Any) -> Any:
        msg = self.build(key, cls, fields)
        self.out.append((key, msg))
        return msg


@dataclass
class Episode:
    """One throw of a recording: its inputs and the outputs recorded."""

    joints: list[JointState] = field(default_factory=list)
    vision: list[BallMeasurement | PitcherHandState] = field(default_factory=list)
    estimates: list[TrajectoryEstimate] = field(default_factory=list)
    commands: dict[int, JointCommand] = field(default_factory=dict)
    phases: dict[int, str] = field(default_factory=dict)


def episodes(records: Iterable[tuple[str, Message]]) -> list[Episode]:
    """Split a recording into throws.

    A new throw starts where the joint states' step or stamp goes back (in lockstep every
    throw's simulated time starts again at 0).
    """
    out: list[Episode] = []
    cur: Episode | None = None
    for key, msg in records:
        tail = tail_of(key)
        if isinstance(msg, JointState) and tail == "robot/joint_state":
            last = cur.joints[-1] if cur is not None and cur.joints else None
            if cur is None or (last is not None and (msg.step <= last.step
                                                     or msg.stamp < last.stamp)):
                cur = Episode()
                out.append(cur)
            cur.joints.append(msg)
        elif cur is None:
            continue  # before the first joint state: no step to place it in
        elif isinstance(msg, BallMeasurement | PitcherHandState):
            cur.vision.append(msg)
        elif isinstance(msg, TrajectoryEstimate):
            cur.estimates.append(msg)
        elif isinstance(msg, JointCommand) and tail == "robot/joint_cmd":
            cur.commands[msg.step] = msg
        elif isinstance(msg, ControllerStatus):
            cur.phases[msg.step] = msg.phase
    return out


@dataclass
class Replayed:
    """What the fresh estimator and controller gave for one throw."""

    estimates: list[TrajectoryEstimate]
    commands: dict[int, JointCommand]
    phases: dict[int, str]


def replay_episode(ep: Episode, estimator: Any, controller: Any | None,
                   index: int) -> Replayed:
    """Feed one throw's joint states and vision to the handlers in the lockstep order."""
    est_out, ctl_out = _Outputs("estimator"), _Outputs("controller")
    estimator.reset(index)
    if controller is not None:
        controller.reset(index)
    vis = sorted(ep.vision, key=lambda m: (0 if isinstance(m, BallMeasurement) else 1, m.seq))
    balls = [m for m in vis if isinstance(m, BallMeasurement)]
    pitchers = [m for m in vis if isinstance(m, PitcherHandState)]
    keys = estimator.keys
    e_vis = [0, 0]  # next ball / pitcher index each handler has not seen yet
    c_vis = [0, 0]
    given = 0  # estimates handed to the controller
    prev_t = -math.inf
    for i, js in enumerate(ep.joints):
        if i > 0:
            estimator.on_message(keys.joint_state, ep.joints[i - 1], None)
        _deliver(estimator, keys, balls, pitchers, e_vis, prev_t)
        estimator.on_tick(js.step, js.stamp, 0, est_out)
        if controller is not None:
            controller.on_message(keys.joint_state, js, None)
            _deliver(controller, keys, balls, pitchers, c_vis, js.stamp)
            for _, m in est_out.out[given:]:
                controller.on_message(keys.estimate, m, None)
            given = len(est_out.out)
            controller.on_tick(js.step, js.stamp, 1, ctl_out)
        prev_t = js.stamp
    ests = [m for k, m in est_out.out if isinstance(m, TrajectoryEstimate)]
    cmds = {m.step: m for _, m in ctl_out.out if isinstance(m, JointCommand)}
    phases: dict[int, str] = {m.step: m.phase for _, m in ctl_out.out
                              if isinstance(m, ControllerStatus)}
    return Replayed(ests, cmds, phases)


def _deliver(h: Any, keys: Keys, balls: list[BallMeasurement],
             pitchers: list[PitcherHandState], at: list[int], until: float) -> None:
    """Hand ``h`` the ball, then pitcher, messages exposed up to ``until`` not yet given."""
    streams: list[tuple[str, list[Any]]] = [(keys.ball, balls), (keys.pitcher, pitchers)]
    for j, (key, msgs) in enumerate(streams):
        while at[j] < len(msgs) and msgs[at[j]].stamp <= until + 1e-12:
            h.on_message(key, msgs[at[j]], None)
            at[j] += 1


# compute time differs run to run; so do the publisher sessions and their numbers
_IGNORED = {"source", "seq", "session", "update_s", "version"}


def _same(a: Message, b: Message) -> bool:
    return a.model_dump(exclude=_IGNORED) == b.model_dump(exclude=_IGNORED)


def _lost(msgs: list[Any]) -> int:
    """Messages missing between the first and the last of each publisher session's (seq gaps)."""
    by_session: dict[int, list[int]] = {}
    for m in msgs:
        by_session.setdefault(m.session, []).append(m.seq)
    return sum(b - a - 1 for seqs in by_session.values()
               for a, b in itertools.pairwise(sorted(seqs)) if b > a + 1)


def compare(ep: Episode, got: Replayed) -> dict[str, Any]:
    """Recorded against replayed outputs of one throw: counts, equal ones, largest gaps."""
    pairs = list(zip(ep.estimates, got.estimates, strict=False))
    both_valid = [(a, b) for a, b in pairs if a.valid and b.valid]
    cp = [max(abs(x - y) for x, y in zip(a.catch_point, b.catch_point, strict=True))
          for a, b in both_valid]
    ct = [abs(a.catch_time - b.catch_time) for a, b in both_valid]
    out: dict[str, Any] = {
        "joint_states": len(ep.joints), "vision": len(ep.vision),
        "joint_states_lost": _lost(ep.joints),
        "vision_lost": _lost([m for m in ep.vision if isinstance(m, BallMeasurement)])
        + _lost([m for m in ep.vision if isinstance(m, PitcherHandState)]),
        "estimates_recorded": len(ep.estimates), "estimates_replayed": len(got.estimates),
        "estimates_equal": sum(_same(a, b) for a, b in pairs),
        "max_catch_point_diff_m": max(cp, default=0.0),
        "max_catch_time_diff_s": max(ct, default=0.0),
    }
    if ep.estimates and got.estimates:
        a, b = ep.estimates[-1], got.estimates[-1]
        out["last_catch_point_recorded"] = list(a.catch_point)
        out["last_catch_point_replayed"] = list(b.catch_point)
    common = sorted(set(ep.commands) & set(got.commands))
    if ep.commands:
        dq = [max(abs(x - y) for x, y in zip(ep.commands[s].q_ref, got.commands[s].q_ref,
                                             strict=True)) for s in common]
        out |= {"commands_recorded": len(ep.commands), "commands_replayed": len(got.commands),
                "commands_equal": sum(_same(ep.commands[s], got.commands[s]) for s in common),
                "max_q_ref_diff": max(dq, default=0.0)}
    phases = sorted(set(ep.phases) & set(got.phases))
    if ep.phases:
        out |= {"phases_compared": len(phases),
                "phases_equal": sum(ep.phases[s] == got.phases[s] for s in phases)}
    return out


def build_replay_handlers(profile: str, controller: bool = True,
                          world: WorldConfig | None = None) -> tuple[Any, Any | None]:
    """A fresh estimator (and controller) of ``profile`` in ``world`` (None: the standard one).

    Built by the services' builders from the profile's base config, as a campaign builds
    them (:mod:`ballcatch.builders`).
    """
    from ballcatch.builders import builder

    w = world if world is not None else WorldConfig()
    keys = Keys("smartsix")

    def build(name: str) -> Any:
        b = builder(name)
        return b.build(w, b.base_config(profile), keys)

    return build("estimator"), build("controller") if controller else None


def replay(path: Path, profile: str = "best", controller: bool = True,
           robot: str | None = None, world: WorldConfig | None = None) -> list[dict[str, Any]]:
    """Replay every throw of a recording through fresh handlers: one comparison per throw.

    Raises:
        ConfigError: an unreadable file, or one without joint states.
    """
    records = [(k, m) for k, m, _ in read_messages(path)
               if robot is None or k.startswith(f"bc/{robot}/")]
    eps = episodes(records)
    if not eps:
        raise ConfigError(f"FILE {path}: no robot/joint_state messages to replay")
    out = []
    for i, ep in enumerate(eps):
        est, ctl = build_replay_handlers(profile, controller, world)
        out.append(compare(ep, replay_episode(ep, est, ctl, i + 1)))
    return out


def summary_lines(results: list[dict[str, Any]]) -> list[str]:
    """A human summary: one line per throw, then the totals."""
    lines = []
    for i, r in enumerate(results):
        line = (f"throw {i + 1}: {r['joint_states']} joint states, {r['vision']} vision; "
                f"estimates {r['estimates_equal']}/{r['estimates_recorded']} equal "
                f"(replayed {r['estimates_replayed']}), catch point max diff "
                f"{r['max_catch_point_diff_m'] * 1e3:.3f} mm, catch time "
                f"{r['max_catch_time_diff_s'] * 1e3:.3f} ms")
        if "commands_recorded" in r:
            line += (f"; commands {r['commands_equal']}/{r['commands_recorded']} equal "
                     f"(max q_ref diff {r['max_q_ref_diff']:.2e})")
        if "phases_compared" in r:
            line += f"; phases {r['phases_equal']}/{r['phases_compared']} equal"
        if r["joint_states_lost"] or r["vision_lost"]:
            line += (f"; the recording lost {r['joint_states_lost']} joint states and "
                     f"{r['vision_lost']} vision messages (sequence gaps): the replay "
                     "cannot be exact")
        lines.append(line)
    n_rec = sum(r["estimates_recorded"] for r in results)
    n_eq = sum(r["estimates_equal"] for r in results)
    lines.append(f"{len(results)} throws: {n_eq} of {n_rec} recorded estimates reproduced "
                 "exactly" + ("" if n_eq == n_rec else " (differences above)"))
    return lines


def main_replay(ns: argparse.Namespace) -> int:
    """``ballcatch replay FILE.mcap``: the comparison summary (``--json``: one line a throw)."""
    world = load_world(getattr(ns, "world", None), list(getattr(ns, "world_set", None) or []))
    results = replay(ns.file, ns.profile, not ns.no_controller, ns.robot, world)
    if ns.json:
        for r in results:
            print(json.dumps(r))
    else:
        for line in summary_lines(results):
            print(line)
    return 0


def add_record_arguments(p: argparse.ArgumentParser) -> None:
    """Flags of ``ballcatch record``."""
    from ballcatch.argtypes import non_negative_seconds, positive_int
    from ballcatch.topics import add_common_flags

    p.add_argument("file", type=Path, metavar="FILE.mcap", help="the MCAP file to write")
    add_common_flags(p)
    p.add_argument("--key", action="append", default=[], metavar="TAIL",
                   help="record only this key tail (repeatable; default: every readable key)")
    p.add_argument("--duration", type=non_negative_seconds, default=None,
                   help="[s] stop after this long (default: until Ctrl-C)")
    p.add_argument("--count", type=positive_int, default=None,
                   help="stop after N messages (default: until Ctrl-C)")
    p.add_argument("--in-process", action="store_true",
                   help="record seeded throws run in this process instead of a router "
                   "(every key, commands included; Zenoh flags unused)")
    p.add_argument("--throws", type=positive_int, default=1,
                   help="with --in-process: throws (default 1)")
    p.add_argument("--seed", type=int, default=0,
                   help="with --in-process: seed of the first throw (default 0)")
    p.add_argument("--profile", choices=PROFILES, default="best",
                   help="with --in-process: estimator and controller profile (default best)")
    p.add_argument("--frames", action="store_true",
                   help="also the camera's pixels, as foxglove.RawImage on "
                   "bc/<robot>/camera/frame/image (about 10 MB/s; default: headers only)")


def add_replay_arguments(p: argparse.ArgumentParser) -> None:
    """Flags of ``ballcatch replay``."""
    p.add_argument("file", type=Path, metavar="FILE.mcap", help="a recording")
    p.add_argument("--profile", choices=PROFILES, default="best",
                   help="estimator and controller of this profile (default best; use the "
                   "recorded run's)")
    p.add_argument("--no-controller", action="store_true",
                   help="replay the estimator only")
    add_world_flags(p)  # the recorded run's world (default: the standard one)
    p.add_argument("--robot", default=None,
                   help="only this robot's keys (default: the keys of any robot)")
    p.add_argument("--json", action="store_true", help="one JSON object per throw")
