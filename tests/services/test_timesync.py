"""The NTP-style offset estimate recovers an injected clock offset."""

from __future__ import annotations

import time

import pytest

from services.timesync import TimeSyncError, estimate_offset, serve_time


def test_injected_offset_is_recovered(make_node):
    """A server whose clock runs 1.234 s ahead is measured within the round trip / 2."""
    server, client = make_node("bridge"), make_node("vision")
    key = server.keys.time_sync("bridge")
    offset = 1.234
    q = serve_time(server.session, key, now=lambda: time.time() + offset)
    try:
        est = None
        for _ in range(100):  # until discovery completes
            try:
                est = estimate_offset(client.session, key, n=8, timeout_s=0.5)
                break
            except TimeSyncError:
                continue
        assert est is not None
        assert abs(est.offset_s - offset) <= est.round_trip_s / 2 + 1e-3
        assert est.samples >= 1
    finally:
        q.undeclare()  # type: ignore[attr-defined]


def test_no_server_is_a_clear_error(make_node):
    """Without a server the estimate fails with an error naming the key."""
    client = make_node("vision")
    with pytest.raises(TimeSyncError, match="time/sync/nobody"):
        estimate_offset(client.session, client.keys.time_sync("nobody"), n=2, timeout_s=0.2)
