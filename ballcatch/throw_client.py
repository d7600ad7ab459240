"""Inject a throw into a running system (a Zenoh query to the simulator) and get its result."""

from __future__ import annotations

import time
from collections.abc import Callable

import zenoh

from schemas.errors import BallCatchError
from schemas.keys import Keys
from schemas.throw import ExplicitThrow, ThrowRequest, ThrowResult
from services.codec import decode, encode


class ThrowFailed(BallCatchError):
    """The simulator refused the throw or did not answer."""


def request_throw(
    session: zenoh.Session, keys: Keys, seed: int | None = None,
    explicit: ExplicitThrow | None = None, timeout_s: float = 300.0,
) -> ThrowResult:
    """Ask the simulator for one throw and wait for its judged result.

    Raises:
        ThrowFailed: the simulator answered with an error or not at all.
    """
    req = ThrowRequest(stamp=time.time(), seq=0, source="throw-cli", seed=seed, explicit=explicit)
    t0 = time.monotonic()
    replies = session.get(keys.throw, payload=encode(req), timeout=timeout_s)
    for reply in replies:
        if reply.ok is not None:
            return decode(ThrowResult, reply.ok.payload.to_bytes())
        why = reply.err.payload.to_bytes().decode() if reply.err is not None else "unknown"
        if why.strip().lower() == "timeout":  # zenoh's own: the query outlived its timeout
            raise ThrowFailed(f"no result within --timeout {timeout_s:g} s: the simulator may "
                              "still be running the throw (its result goes to its log)")
        raise ThrowFailed(f"simulator refused the throw: {why}")
    waited = time.monotonic() - t0
    if waited < 0.9 * timeout_s:  # the query ended at once: nobody serves the key (yet)
        raise ThrowFailed(f"no simulator serves {keys.throw} (is it up? a system just "
                          "started takes a few seconds: `ballcatch up` prints \"running\" "
                          "once every service is alive)")
    raise ThrowFailed(f"no answer on {keys.throw} within --timeout {timeout_s:g} s (is the "
                      "simulator up?)")


def wait_alive(session: zenoh.Session, keys: Keys, names: list[str], timeout_s: float,
               check: Callable[[], None] | None = None) -> None:
    """Block until every named service's liveliness token is seen.

    ``check`` runs between the looks (e.g. the launcher's test for a child that died during
    start-up, which raises).

    Raises:
        ThrowFailed: listing the services still missing after ``timeout_s``.
    """
    deadline = time.monotonic() + timeout_s
    missing = set(names)
    while time.monotonic() < deadline:
        if check is not None:
            check()
        seen = set()
        for reply in session.liveliness().get(keys.alive_all, timeout=1.0):
            if reply.ok is not None:
                seen.add(str(reply.ok.key_expr).rsplit("/", 1)[-1])
        missing = set(names) - seen
        if not missing:
            return
        time.sleep(0.2)
    raise ThrowFailed(f"services not alive after {timeout_s}s: {sorted(missing)}")


def result_line(r: ThrowResult) -> str:
    """One human-readable line per throw."""
    cte = "n/a" if r.catch_time_error is None else f"{r.catch_time_error * 1e3:+.1f} ms"
    cpe = "n/a" if r.catch_point_error is None else f"{r.catch_point_error * 1000:.1f} mm"
    return (
        f"throw {r.throw_id:3d} seed={r.seed} {r.outcome:<11s} miss={r.miss_distance * 100:5.1f} cm"
        f" flight={r.flight_time:.3f} s arrival=({r.arrival_point[1]:+.2f}, "
        f"{r.arrival_point[2]:.2f}) m estimates={r.n_estimates} catch-point err={cpe}"
        f" catch-time err={cte}" + (f" FAULT: {r.fault}" if r.fault else "")
    )
