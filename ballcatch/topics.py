"""``ballcatch topics list | echo KEY | hz KEY``: look inside a running system, like ``ros2 topic``.

The tool connects to a router (default: the local one ``ballcatch up`` starts) and
subscribes to the streams of :data:`schemas.streams.STREAMS`, decoding every message with
its schema (:data:`MESSAGE_TYPES`; a camera frame: its header only).

**Who it is on a secured router.** ``ballcatch up`` runs with credentials and a default-deny
access control (:mod:`ballcatch.security`): a session reads only what its identity reads in
the stream table. No identity reads everything, so by default (``--identity auto``) the tool
logs in with the local credentials (``runs/secrets/all/``) as

- ``dashboard`` for the streams the dashboard reads (camera frames, vision, estimates,
  joint states, controller status, truth, throw results): a read-only observer, whose
  router face drops what it cannot take at once (a slow terminal never stalls the robot);
  its Zenoh id is fixed, so only one session at a time can use it: while a dashboard runs,
  those streams are not available to this tool (it says so);
- ``operator`` for the rest it reads (health, lockstep acknowledgements, the simulator's
  joint sensors, truth, throw results, controller status).

Streams only the services read (clock ticks, ROI requests, joint and hand commands, servo
references, hand state) are refused by the access control to both; the tool names them
and their readers. On a router without access control (``ballcatch up --insecure``) it
reads every key. ``--config FILE`` uses that session config (and its identity) instead.
"""

from __future__ import annotations

import argparse
import itertools
import json
import math
import queue
import statistics
import time
from collections import deque
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import zenoh

from ballcatch.argtypes import non_negative_seconds, positive_int
from ballcatch.topology import DEFAULT_ROUTER, LOCAL_SECRETS
from schemas.base import Message
from schemas.camera import CameraFrameHeader
from schemas.errors import ConfigError, MessageError
from schemas.keys import Keys
from schemas.streams import DASHBOARD, OPERATOR, PUBSUB, STREAMS
from services.codec import decode
from services.zenoh_config import ZenohArgs, build_config, zenoh_args_from

MESSAGE_TYPES: dict[str, type[Message]] = {
    s.pattern: s.message for s in STREAMS if s.message is not None}
"""Message type of every published key tail under ``bc/<robot>/`` (``*``: one chunk), from
the stream table (a family, such as ``health/*``, once)."""

FRAME_TAIL = "camera/frame"  # header in the attachment, pixels in the payload
INSPECTORS = (DASHBOARD, OPERATOR)
"""Identities this tool may log in as, in order of preference."""


def _chunks_match(pattern: str, tail: str) -> bool:
    p, t = pattern.split("/"), tail.split("/")
    return len(p) == len(t) and all(a == "*" or a == b for a, b in zip(p, t, strict=True))


def type_pattern(tail: str) -> str | None:
    """The :data:`MESSAGE_TYPES` entry whose pattern covers ``tail``, or None."""
    for pattern in MESSAGE_TYPES:
        if _chunks_match(pattern, tail) or pattern == tail:
            return pattern
    return None


def message_type(key: str) -> type[Message] | None:
    """The message type of a concrete or family key (``bc/r/health/sim``), or None."""
    pattern = type_pattern(tail_of(key))
    return None if pattern is None else MESSAGE_TYPES[pattern]


def tail_of(key: str) -> str:
    """``bc/<robot>/<tail>`` -> ``<tail>``; a tail stays as it is."""
    parts = key.split("/", 2)
    return parts[2] if len(parts) == 3 and parts[0] == "bc" else key


def expand_key(key: str, robot: str) -> str:
    """A full key from a short one (``robot/joint_state`` -> ``bc/<robot>/robot/joint_state``).

    Raises:
        ConfigError: the key names no published stream (the known ones listed).
    """
    Keys(robot)  # validates the robot name
    full = key if key.startswith("bc/") else f"bc/{robot}/{key.strip('/')}"
    if type_pattern(tail_of(full)) is None:
        raise ConfigError(f"KEY {key!r}: not a published stream; expected one of "
                          f"{', '.join(MESSAGE_TYPES)} (short, or as bc/<robot>/...)")
    return full


def readers(tail: str) -> tuple[str, ...]:
    """Identities the access control lets read ``tail`` (a pattern: any matching stream)."""
    out: list[str] = []
    for s in STREAMS:
        if s.kind == PUBSUB and (_chunks_match(tail, s.tail) or _chunks_match(s.tail, tail)):
            out += [r for r in s.readers if r not in out]
    return tuple(out)


def identity_of(config: Path) -> str | None:
    """The user name a Zenoh session config logs in with, or None (no credentials)."""
    import json5

    try:
        conf = json5.loads(config.read_text())
    except (OSError, ValueError) as exc:
        raise ConfigError(f"--config {config}: {exc}") from exc
    user = conf.get("transport", {}).get("auth", {}).get("usrpwd", {}).get("user")
    return str(user) if user else None


@dataclass(frozen=True)
class Session:
    """One session to open: its flags, the identity it logs in as, the keys it declares."""

    zargs: ZenohArgs
    identity: str | None  # None: no credentials (a router without access control)
    keys: tuple[str, ...]


@dataclass
class Plan:
    """The sessions that read the wanted keys, and the keys none of them may read (why)."""

    sessions: list[Session] = field(default_factory=list)
    refused: dict[str, str] = field(default_factory=dict)


def plan(zargs: ZenohArgs, tails: list[str], robot: str, identity: str = "auto",
         secrets: Path | None = LOCAL_SECRETS) -> Plan:
    """Which identity reads which of ``tails`` (patterns allowed), under the stream table.

    ``zargs.config`` given: that session, filtered by its own identity. Otherwise the local
    credentials in ``secrets`` (``identity``: ``auto``, ``dashboard`` or ``operator``);
    none there: one session without credentials reading everything.

    Raises:
        ConfigError: ``identity`` is not one of auto, dashboard, operator, or its file is
            missing.
    """
    if identity not in ("auto", *INSPECTORS):
        raise ConfigError(f"--identity {identity!r}: expected auto, {', '.join(INSPECTORS)}")
    full = {t: f"bc/{robot}/{t}" for t in tails}
    out = Plan()
    if zargs.config is not None:
        who = identity_of(zargs.config)
        mine = [t for t in tails if who is None or who in readers(t)]
        out.sessions.append(Session(zargs, who, tuple(full[t] for t in mine)))
        for t in tails:
            if t not in mine:
                out.refused[full[t]] = _why(t, (who,) if who else ())
        return out
    if secrets is None or not (secrets / f"{OPERATOR}.json5").is_file():
        out.sessions.append(Session(zargs, None, tuple(full.values())))
        return out
    names = INSPECTORS if identity == "auto" else (identity,)
    left = list(tails)
    for name in names:
        mine = [t for t in left if name in readers(t)]
        if mine:
            z = ZenohArgs(zargs.mode, zargs.connect, zargs.listen, secrets / f"{name}.json5")
            out.sessions.append(Session(z, name, tuple(full[t] for t in mine)))
            left = [t for t in left if t not in mine]
    for t in left:
        out.refused[full[t]] = _why(t, names)
    return out


def _why(tail: str, tried: tuple[str, ...]) -> str:
    who = ", ".join(readers(tail))
    allowed = f"lets only {who} read it" if who else "lets no identity read it"
    return (f"the router's access control {allowed}, not "
            f"{' or '.join(tried) or 'this session'} (`ballcatch up --insecure` runs "
            "without access control)")


@dataclass(frozen=True)
class Seen:
    """One received sample: its key, its decoded message (None: undecodable), its size."""

    key: str
    msg: Message | None
    size: int  # [bytes] payload (pixels for a frame) plus attachment
    t_rx: float  # [s] monotonic receive time
    error: str = ""
    pixels: bytes | None = None  # a camera frame's payload (RGB, the header's window)


def decode_sample(key: str, payload: bytes, attachment: bytes | None) -> Message:
    """Decode one sample of ``key`` with its schema (a frame: the header in the attachment).

    Raises:
        MessageError: unknown key, or the data does not validate.
    """
    cls = message_type(key)
    if cls is None:
        raise MessageError(f"{key}: no message type known for this key")
    if tail_of(key) == FRAME_TAIL:
        if attachment is None:
            raise MessageError(f"{key}: frame without header attachment")
        return decode(CameraFrameHeader, attachment)
    return decode(cls, payload)


class Tap:
    """Open the planned sessions and subscribe; every sample goes to a queue as :class:`Seen`.

    Decoding runs in Zenoh's thread; the caller takes from :attr:`inbox` in its own.
    """

    def __init__(self, p: Plan, wildcard: str | None = None) -> None:
        """Open every session of ``p`` (``wildcard``: one subscription instead, no ACL).

        Raises:
            ConfigError: a router cannot be reached (or refuses the identity), named.
        """
        self.inbox: queue.Queue[Seen] = queue.Queue()
        self.sessions: list[Any] = []
        self.unavailable: dict[str, str] = dict(p.refused)
        self._decls: list[Any] = []
        for s in p.sessions:
            try:
                session = zenoh.open(build_config(s.zargs))
            except zenoh.ZError as exc:
                if s.identity == DASHBOARD and _reachable_as_operator(s.zargs):
                    why = ("only the dashboard identity may read it here, and its one "
                           "session is in use (a dashboard, or another `ballcatch topics` "
                           "or `record`, is connected)")
                    if len(p.sessions) > 1:
                        self.unavailable |= dict.fromkeys(s.keys, why)
                        continue
                    self.close()
                    raise ConfigError(f"KEY {', '.join(s.keys)}: {why}") from None
                self.close()
                raise ConfigError(_unreachable(s, exc)) from None
            self.sessions.append(session)
            keys = (wildcard,) if wildcard is not None and s.identity is None else s.keys
            for k in keys:
                self._decls.append(session.declare_subscriber(k, self._on_sample))

    def _on_sample(self, sample: zenoh.Sample) -> None:
        key = str(sample.key_expr)
        payload = sample.payload.to_bytes()
        att = sample.attachment.to_bytes() if sample.attachment is not None else None
        size = len(payload) + (len(att) if att is not None else 0)
        try:
            msg: Message | None = decode_sample(key, payload, att)
            err = ""
        except MessageError as exc:
            msg, err = None, str(exc)
        pixels = payload if att is not None and tail_of(key) == FRAME_TAIL else None
        self.inbox.put(Seen(key, msg, size, time.monotonic(), err, pixels))

    def take(self, until: float) -> Iterator[Seen]:
        """Samples as they come, until the monotonic time ``until``."""
        while True:
            left = until - time.monotonic()
            if left <= 0:
                return
            try:
                yield self.inbox.get(timeout=min(left, 0.2))
            except queue.Empty:
                continue

    def close(self) -> None:
        """Undeclare and close every session."""
        for d in self._decls:
            d.undeclare()
        for s in self.sessions:
            s.close()
        self._decls, self.sessions = [], []

    def __enter__(self) -> Tap:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def _reachable_as_operator(dashboard: ZenohArgs) -> bool:
    """Whether the operator (no fixed Zenoh id) can log in where the dashboard could not."""
    if dashboard.config is None:
        return False
    conf = dashboard.config.with_name(f"{OPERATOR}.json5")
    if not conf.is_file():
        return False
    try:
        zenoh.open(build_config(ZenohArgs(dashboard.mode, dashboard.connect,
                                          dashboard.listen, conf))).close()
    except zenoh.ZError:
        return False
    return True


def _unreachable(s: Session, exc: Exception) -> str:
    where = ", ".join(s.zargs.connect) or f"the endpoints of {s.zargs.config}"
    who = f" as {s.identity}" if s.identity else ""
    why = str(exc).split(" at ")[0]
    return (f"cannot reach a Zenoh router at {where}{who} (--connect): is `ballcatch up` "
            f"(or deploy/local.sh) running? ({why})")


def open_tap(ns: argparse.Namespace, tails: list[str]) -> Tap:
    """The tap for ``tails`` from the command line's Zenoh flags and ``--identity``."""
    zargs = zenoh_args_from(ns)
    if not zargs.connect and zargs.config is None and zargs.mode == "client":
        zargs = ZenohArgs(zargs.mode, (DEFAULT_ROUTER,), zargs.listen, None)
    p = plan(zargs, tails, ns.robot, ns.identity)
    everything = f"bc/{ns.robot}/**"
    local = zargs.config is None and any(s.identity is not None for s in p.sessions)
    try:
        return Tap(p, None if local or zargs.config is not None else everything)
    except ConfigError:
        if not local:
            raise
        # the local credentials exist, but the router may run without them (`up --insecure`
        # after a secured run): it refuses a session that logs in; try one that does not
        try:
            return Tap(plan(zargs, tails, ns.robot, ns.identity, None), everything)
        except ConfigError:
            pass
        raise


# --------------------------------------------------------------------------- rates
@dataclass
class RateStats:
    """Rate of a stream over a sliding window of receive times and message stamps."""

    window: int = 1000  # samples kept
    t_rx: deque[float] = field(default_factory=deque)  # [s] monotonic
    stamps: deque[float] = field(default_factory=deque)  # [s] message stamps
    count: int = 0
    bytes: int = 0

    def add(self, t_rx: float, stamp: float | None, size: int = 0) -> None:
        """Count one sample received at ``t_rx`` with message time ``stamp``."""
        self.count += 1
        self.bytes += size
        self.t_rx.append(t_rx)
        if stamp is not None:
            self.stamps.append(stamp)
        while len(self.t_rx) > self.window:
            self.t_rx.popleft()
        while len(self.stamps) > self.window:
            self.stamps.popleft()

    def summary(self) -> dict[str, float | int]:
        """Rates [Hz] by receive time and by stamp, and the receive gaps [s] of the window."""
        gaps = [b - a for a, b in itertools.pairwise(self.t_rx)]
        sgaps = [b - a for a, b in itertools.pairwise(self.stamps) if b > a]  # a throw restarts
        out: dict[str, float | int] = {"count": self.count, "window": len(self.t_rx)}
        if gaps:
            span = self.t_rx[-1] - self.t_rx[0]
            out |= {"rate_hz": (len(gaps) / span) if span > 0 else math.inf,
                    "min_gap_s": min(gaps), "max_gap_s": max(gaps),
                    "std_gap_s": statistics.pstdev(gaps)}
        if sgaps:
            out["stamp_rate_hz"] = len(sgaps) / sum(sgaps)
        return out


def hz_line(key: str, s: dict[str, float | int]) -> str:
    """One line of ``hz`` output."""
    if "rate_hz" not in s:
        return f"{key}: {s['count']} messages (need 2 for a rate)"
    line = (f"{key}: {s['rate_hz']:.1f} Hz  gaps min {s['min_gap_s'] * 1e3:.2f} ms "
            f"max {s['max_gap_s'] * 1e3:.2f} ms std {s['std_gap_s'] * 1e3:.2f} ms  "
            f"window {s['window']}")
    if "stamp_rate_hz" in s:
        line += f"  (by stamp {s['stamp_rate_hz']:.1f} Hz)"
    return line


# ------------------------------------------------------------------------ commands
def _readable_tails() -> list[str]:
    return list(MESSAGE_TYPES)


def topics_list(ns: argparse.Namespace, write: Callable[[str], None] = print) -> int:
    """Listen ``--duration`` seconds; print every key seen with its type, count and rate."""
    tails = _readable_tails()
    stats: dict[str, RateStats] = {}
    types: dict[str, str] = {}
    with open_tap(ns, tails) as tap:
        for seen in tap.take(time.monotonic() + ns.duration):
            st = stats.setdefault(seen.key, RateStats())
            st.add(seen.t_rx, seen.msg.stamp if seen.msg is not None else None, seen.size)
            cls = message_type(seen.key)
            types[seen.key] = cls.__name__ if cls is not None else "?"
        unavailable = dict(tap.unavailable)
    rows: list[dict[str, Any]] = []
    for key in sorted(stats):
        s = stats[key].summary()
        rows.append({"key": key, "type": types[key], "count": s["count"],
                     "rate_hz": round(float(s.get("rate_hz", 0.0)), 1)})
    if ns.json:
        for r in rows:
            write(json.dumps(r))
        for key, why in unavailable.items():
            write(json.dumps({"key": key, "unavailable": why}))
        return 0
    width = max([len(r["key"]) for r in rows] + [10])
    for r in rows:
        write(f"{r['key']:<{width}}  {r['type']:<20} {r['count']:>7}  {r['rate_hz']:>8.1f} Hz")
    if not rows:
        write(f"no messages in {ns.duration:g} s")
    for key, why in unavailable.items():
        write(f"{key:<{width}}  (not readable: {why})")
    return 0


def _one_key(ns: argparse.Namespace) -> str:
    full = expand_key(ns.key, ns.robot)
    if not full.startswith(f"bc/{ns.robot}/"):
        raise ConfigError(f"KEY {ns.key!r}: not under bc/{ns.robot}/ (--robot {ns.robot})")
    return tail_of(full)


def _refused_or_none(tap: Tap, key: str) -> None:
    if key in tap.unavailable:
        raise ConfigError(f"KEY {key}: {tap.unavailable[key]}")


def topics_echo(ns: argparse.Namespace, write: Callable[[str], None] = print) -> int:
    """Print each message of KEY as one JSON line (a frame: its header), up to ``--count``."""
    tail = _one_key(ns)
    key = f"bc/{ns.robot}/{tail}"
    n = 0
    with open_tap(ns, [tail]) as tap:
        _refused_or_none(tap, key)
        until = time.monotonic() + (ns.duration if ns.duration is not None else math.inf)
        for seen in tap.take(until):
            if not _chunks_match(tail, tail_of(seen.key)):
                continue  # the wildcard subscription of a router without access control
            if seen.msg is None:
                write(json.dumps({"key": seen.key, "error": seen.error}))
            else:
                write(json.dumps({"key": seen.key, **seen.msg.model_dump(mode="json")})
                      if "*" in tail else seen.msg.model_dump_json())
            n += 1
            if ns.count is not None and n >= ns.count:
                break
    return 0


def topics_hz(ns: argparse.Namespace, write: Callable[[str], None] = print) -> int:
    """Print the rate of KEY every ``--every`` seconds (and at the end)."""
    tail = _one_key(ns)
    key = f"bc/{ns.robot}/{tail}"
    st = RateStats(window=ns.window)
    n = 0
    with open_tap(ns, [tail]) as tap:
        _refused_or_none(tap, key)
        start = time.monotonic()
        until = start + (ns.duration if ns.duration is not None else math.inf)
        next_print = start + ns.every
        for seen in tap.take(until):
            if not _chunks_match(tail, tail_of(seen.key)):
                continue
            st.add(seen.t_rx, seen.msg.stamp if seen.msg is not None else None, seen.size)
            n += 1
            if seen.t_rx >= next_print:
                write(_hz_out(ns, key, st))
                next_print = seen.t_rx + ns.every
            if ns.count is not None and n >= ns.count:
                break
    write(_hz_out(ns, key, st))
    return 0


def _hz_out(ns: argparse.Namespace, key: str, st: RateStats) -> str:
    s = st.summary()
    return json.dumps({"key": key, **s}) if ns.json else hz_line(key, s)


def add_arguments(p: argparse.ArgumentParser) -> None:
    """The ``topics`` subcommands and their flags (Zenoh flags on each)."""
    sub = p.add_subparsers(dest="topics_cmd", required=True)
    li = sub.add_parser("list", help="keys seen, with message type, count and rate")
    ec = sub.add_parser("echo", help="print KEY's messages as JSON lines (frames: header)")
    hz = sub.add_parser("hz", help="rate statistics of KEY")
    for q in (li, ec, hz):
        add_common_flags(q)
    li.add_argument("--duration", type=non_negative_seconds, default=2.0,
                    help="[s] how long to listen (default 2)")
    li.add_argument("--json", action="store_true", help="one JSON object per key")
    for q in (ec, hz):
        q.add_argument("key", metavar="KEY", help="key, short (robot/joint_state, health/*) "
                       "or full (bc/<robot>/...)")
        q.add_argument("--count", type=positive_int, default=None,
                       help="stop after N messages (default: run until Ctrl-C)")
        q.add_argument("--duration", type=non_negative_seconds, default=None,
                       help="[s] stop after this long (default: run until Ctrl-C)")
    hz.add_argument("--every", type=non_negative_seconds, default=1.0,
                    help="[s] print the statistics this often (default 1)")
    hz.add_argument("--window", type=positive_int, default=1000,
                    help="samples in the sliding window (default 1000)")
    hz.add_argument("--json", action="store_true", help="JSON lines")
    li.set_defaults(topics_func=topics_list)
    ec.set_defaults(topics_func=topics_echo)
    hz.set_defaults(topics_func=topics_hz)


def add_common_flags(p: argparse.ArgumentParser) -> None:
    """Zenoh flags (default: the local router), ``--robot`` and ``--identity``."""
    from services.zenoh_config import add_zenoh_flags

    add_zenoh_flags(p)
    describe_zenoh_flags(p, local_default=True)
    p.add_argument("--robot", default="smartsix", help="robot name of the keys "
                   "(bc/<robot>/...; default smartsix)")
    p.add_argument("--identity", choices=("auto", *INSPECTORS), default="auto",
                   help=f"log in with the local credentials ({LOCAL_SECRETS}/) as this "
                   "identity; auto (default): dashboard for what it reads, operator for "
                   "the rest (ignored with --config)")


def describe_zenoh_flags(p: argparse.ArgumentParser, local_default: bool) -> None:
    """Help with the defaults for the Zenoh flags.

    ``local_default``: a client that connects to the local router when neither
    ``--connect`` nor ``--config`` is given; False: ``ballcatch router``.
    """
    where = (f"default: the local router {DEFAULT_ROUTER}, with the local credentials "
             f"{LOCAL_SECRETS}/ when they exist" if local_default else "default: none")
    helps = {
        "--mode": ("zenoh session mode: client (default), peer or router" if local_default
                   else "not used: a router runs in router mode (default client)"),
        "--connect": f"endpoint of a router to connect to, e.g. {DEFAULT_ROUTER} "
                     f"(repeatable; {where})",
        "--listen": "endpoint to listen on (repeatable; default none)",
        "--config": f"zenoh JSON5 session config, e.g. {LOCAL_SECRETS}/operator.json5 "
                    "(credentials; default none)",
    }
    for a in p._actions:
        for flag in a.option_strings:
            if flag in helps:
                a.help = helps[flag]


def main_topics(ns: argparse.Namespace) -> int:
    """Entry point of ``ballcatch topics``."""
    try:
        return int(ns.topics_func(ns))
    except KeyboardInterrupt:
        return 0
