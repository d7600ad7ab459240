"""Zenoh session configuration: a JSON5 file plus the usual flags.

The flags are the ones every zenoh-python example takes: ``--mode``, ``--connect``,
``--listen``, ``--config``. Multicast scouting is off unless a config file turns it on:
endpoints are explicit, as in ``deploy/*.json5``.
"""

from __future__ import annotations

import argparse
import json
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

import zenoh

from schemas.errors import ConfigError

MODES = ("peer", "client", "router")

DEFAULT_PORT = 7447
"""The port of the router ``ballcatch up`` starts (and every tool connects to by default)."""
DEFAULT_HOST = "127.0.0.1"
"""Where that router listens by default: this machine's loopback."""
DEFAULT_ROUTER = f"tcp/{DEFAULT_HOST}:{DEFAULT_PORT}"
"""The endpoint of the local router (:data:`DEFAULT_HOST`, :data:`DEFAULT_PORT`)."""


@dataclass(frozen=True)
class ZenohArgs:
    """What the command line said about the Zenoh session."""

    mode: str = "client"
    connect: tuple[str, ...] = ()
    listen: tuple[str, ...] = ()
    config: Path | None = None
    extra: dict[str, object] = field(default_factory=dict)

    def to_argv(self) -> list[str]:
        """The same settings as command-line flags (for spawning child processes)."""
        argv = ["--mode", self.mode]
        for e in self.connect:
            argv += ["--connect", e]
        for e in self.listen:
            argv += ["--listen", e]
        if self.config is not None:
            argv += ["--config", str(self.config)]
        return argv


def add_zenoh_flags(parser: argparse.ArgumentParser) -> None:
    """Add ``--mode``, ``--connect``, ``--listen`` and ``--config`` to a parser."""
    g = parser.add_argument_group("zenoh")
    g.add_argument("--mode", choices=MODES, default="client", help="zenoh session mode")
    g.add_argument("--connect", action="append", default=[], help="endpoint to connect to")
    g.add_argument("--listen", action="append", default=[], help="endpoint to listen on")
    g.add_argument("--config", type=Path, default=None, help="zenoh JSON5 config file")


def zenoh_args_from(ns: argparse.Namespace) -> ZenohArgs:
    """Collect the Zenoh flags from parsed arguments."""
    return ZenohArgs(
        mode=ns.mode, connect=tuple(ns.connect), listen=tuple(ns.listen), config=ns.config
    )


def _check_endpoints(endpoints: Sequence[str], flag: str) -> None:
    for e in endpoints:
        if "/" not in e:
            raise ConfigError(f"{flag} {e!r}: an endpoint looks like {DEFAULT_ROUTER}")
        addr = e.split("/", 1)[1].split("#", 1)[0]
        host, sep, port = addr.rpartition(":")
        if e.split("/", 1)[0] in ("tcp", "udp", "tls", "quic") and (
                not sep or not host or not port.isdigit() or not 1 <= int(port) <= 65535):
            raise ConfigError(f"{flag} {e!r}: expected PROTOCOL/HOST:PORT with a port in "
                              f"1..65535, e.g. {DEFAULT_ROUTER}")


def build_config(args: ZenohArgs) -> zenoh.Config:
    """Build a ``zenoh.Config`` from a JSON5 file (if any) and the flags, flags winning.

    Raises:
        ConfigError: the file is missing or unreadable, or a flag is malformed.
    """
    if args.mode not in MODES:
        raise ConfigError(f"--mode {args.mode!r}: expected one of {MODES}")
    _check_endpoints(args.connect, "--connect")
    _check_endpoints(args.listen, "--listen")
    if args.config is not None:
        if not args.config.is_file():
            raise ConfigError(f"--config {args.config}: no such file")
        try:
            conf = zenoh.Config.from_file(str(args.config))
        except Exception as exc:  # zenoh raises its own ZError on bad JSON5
            raise ConfigError(f"--config {args.config}: {exc}") from exc
    else:
        conf = zenoh.Config()
        conf.insert_json5("scouting/multicast/enabled", "false")
    conf.insert_json5("mode", json.dumps(args.mode))
    if args.connect:
        conf.insert_json5("connect/endpoints", json.dumps(list(args.connect)))
    if args.listen:
        conf.insert_json5("listen/endpoints", json.dumps(list(args.listen)))
    for path, value in args.extra.items():
        conf.insert_json5(path, json.dumps(value))
    return conf
