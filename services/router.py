"""A Zenoh router in a Python process (one per host, started by the deploy scripts)."""

from __future__ import annotations

import logging
import sys

from schemas.errors import BallCatchError
from services.log import log_event, setup_logging
from services.process import install_stop
from services.zenoh_config import ZenohArgs, add_zenoh_flags, build_config


def main(argv: list[str] | None = None) -> int:
    """``python -m services.router --listen tcp/0.0.0.0:7447 [--connect ...]``."""
    import argparse

    import zenoh

    p = argparse.ArgumentParser(prog="ballcatch-router")
    add_zenoh_flags(p)
    ns = p.parse_args(argv)
    log = setup_logging("router")
    stop = install_stop()
    args = ZenohArgs(mode="router", connect=tuple(ns.connect), listen=tuple(ns.listen),
                     config=ns.config)
    try:
        session = zenoh.open(build_config(args))
    except BallCatchError as exc:
        log_event(log, logging.ERROR, "cannot start", error=str(exc))
        return 2
    log_event(log, logging.INFO, "router up", zid=str(session.zid()), listen=list(ns.listen))
    stop.wait()
    session.close()
    log_event(log, logging.INFO, "router stopped")
    return 0


if __name__ == "__main__":
    sys.exit(main())
