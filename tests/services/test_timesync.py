"""The NTP-style offset estimate recovers an injected clock offset."""

from __future__ import annotations

import math
import time

import pytest

from services.timesync import TimeSyncError, estimate_offset, serve_time


@pytest.mark.realtime  # two clocks read over a real round trip (bound: half the round trip)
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


@pytest.mark.parametrize(("t0", "t1", "t2", "t3"), [
    (10.0, 1010.0, 1009.0, 10.001),  # the server answers before it received
    (10.0, 1010.0, 1010.5, 10.001),  # negative round trip: -0.499 s
    (10.0, 1010.0, 1010.0, 9.0),  # the client receives before it sent
    (10.0, 1010.0, 1010.0, 12.0),  # a 2 s round trip says nothing about the offset
    (10.0, float("nan"), 1010.0, 10.001),
])
def test_impossible_exchanges_are_rejected(t0, t1, t2, t3):
    """An exchange that no real server and network can produce gives no offset."""
    from services.timesync import exchange

    assert exchange(t0, t1, t2, t3) is None


def test_a_real_exchange_gives_offset_and_round_trip():
    """1000 s ahead, 2 ms each way, 1 ms in the server: offset 1000, round trip 4 ms."""
    from services.timesync import exchange

    ex = exchange(10.0, 1010.002, 1010.003, 10.005)
    assert ex is not None
    assert ex[0] == pytest.approx(1000.0) and ex[1] == pytest.approx(0.004)


def test_forged_answers_never_win(make_node):
    """A server forging a negative round trip, or another source's name, is never kept.

    Without access control here, the forger answers on the bridge's own key; the estimate
    keeps only the honest server's exchanges and counts the rest as rejected.
    """
    from schemas.clock import TimeSyncReply
    from services.codec import encode

    honest, forger, client = make_node("bridge"), make_node("mallory"), make_node("vision")
    key = honest.keys.time_sync("bridge")

    def forge(q) -> None:  # type: ignore[no-untyped-def]
        t = time.time()  # +1000 s, and "sent" 1 s before it "received": delta < 0
        q.reply(key, encode(TimeSyncReply(stamp=t + 999.0, seq=1, source="bridge",
                                          receive_time=t + 1000.0)))
        q.reply(key, encode(TimeSyncReply(stamp=t, seq=2, source="mallory", receive_time=t)))

    qs = [serve_time(honest.session, key, source="bridge"),
          forger.session.declare_queryable(key, forge)]
    try:
        est = None
        for _ in range(100):  # until discovery of both queryables completes
            try:
                est = estimate_offset(client.session, key, n=4, timeout_s=0.5)
            except TimeSyncError:
                continue
            if est.rejected >= 2:  # both forgeries seen (discovery may show one first)
                break
        assert est is not None and est.rejected >= 2
        assert abs(est.offset_s) < 0.1  # the same host's clock: not +1000 s
    finally:
        for q in qs:
            q.undeclare()  # type: ignore[attr-defined]


def test_a_plausible_forged_server_makes_the_estimate_refuse(make_node):
    """Issue 30 item 3: four queryables in one session, on the server's key, with its name.

    Each answers a possible exchange 1000 s ahead. Zenoh's default consolidation delivered one
    reply per exchange, so a forged one could hide the real one and move the offset by
    1000 s; every reply is now collected, and answers from two sessions are refused.
    """
    from schemas.clock import TimeSyncReply
    from services.codec import encode

    honest, forger, client = make_node("bridge"), make_node("mallory"), make_node("vision")
    key = honest.keys.time_sync("bridge")

    def forge(q) -> None:  # type: ignore[no-untyped-def]
        t = time.time() + 1000.0  # a possible exchange: received, then answered 0.1 ms later
        q.reply(key, encode(TimeSyncReply(stamp=t + 1e-4, seq=1, source="bridge",
                                          receive_time=t)))

    qs = [serve_time(honest.session, key, source="bridge"),
          *(forger.session.declare_queryable(key, forge) for _ in range(4))]
    try:
        said = ""
        for _ in range(100):  # until discovery of both sessions' queryables completes
            try:
                estimate_offset(client.session, key, n=8, timeout_s=0.5)
            except TimeSyncError as exc:
                said = str(exc)
                if "2 sessions answer" in said:
                    break
        assert "2 sessions answer" in said and "refusing to pick" in said, said
    finally:
        for q in qs:
            q.undeclare()  # type: ignore[attr-defined]


def _est(offset_s: float) -> object:
    from services.timesync import OffsetEstimate

    return OffsetEstimate(offset_s, 0.002, 8)


def test_clock_offset_adopts_small_steps_and_refuses_jumps():
    """Drift is adopted; a step beyond the bound (a forged server, a hand-set clock) is not."""
    from services.timesync import MAX_OFFSET_STEP_S, ClockOffset

    c = ClockOffset(base_s=0.5, local=lambda: 100.0)
    assert c.update(_est(0.010))  # the first estimate has nothing to be compared with
    assert c.offset_s == pytest.approx(0.510) and c.now() == pytest.approx(100.510)
    assert c.update(_est(0.010 + 0.9 * MAX_OFFSET_STEP_S))  # within the bound: drift
    in_use = c.offset_s
    assert not c.update(_est(1000.0))  # the attack of issue 30 item 3
    assert not c.update(_est(c.measured_s - 1.1 * MAX_OFFSET_STEP_S))  # a step back, too
    assert not c.update(_est(float("nan")))
    assert c.offset_s == in_use and c.refused == 3 and c.adopted == 2
    assert math.isnan(c.last_refused_s)  # the last one refused


def test_resync_refuses_a_server_that_jumps(make_node):
    """The vision PC's re-sync loop keeps its offset when the server's clock jumps 1000 s."""
    import threading

    from services.timesync import ClockOffset
    from vision_service.__main__ import resync

    server, client = make_node("bridge"), make_node("vision")
    key = server.keys.time_sync("bridge")
    jump = [0.0]
    q = serve_time(server.session, key, now=lambda: time.time() + jump[0])
    stop = threading.Event()
    try:
        clock = ClockOffset()
        for _ in range(100):  # until discovery completes
            try:
                clock.update(estimate_offset(client.session, key, n=4, timeout_s=0.5))
                break
            except TimeSyncError:
                continue
        assert clock.adopted == 1
        in_use = clock.offset_s
        jump[0] = 1000.0
        t = threading.Thread(target=resync, args=(client, clock, key, stop, 0.05), daemon=True)
        t.start()
        deadline = time.monotonic() + 30.0
        while clock.refused < 2 and time.monotonic() < deadline:
            time.sleep(0.05)
        assert clock.refused >= 2
        assert clock.offset_s == in_use
        assert client.counters["clock:offset_refused"] >= 2
    finally:
        stop.set()
        q.undeclare()  # type: ignore[attr-defined]
