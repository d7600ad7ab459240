"""Sequence numbers belong to one publisher session (issue 30), from the threat model.

docs/two_pcs.md, "Threat model": a participant's own identity (its password) may put
messages on its own keys with any number. Numbers count per (stream, session): a message
names its publisher session (a random id its emitter draws when it starts), receivers keep
the last number per session, ticks name the session each watermark counts in. Over real
Zenoh on loopback, without access control (what it would stop is sent anyway):

- a forged number in another session, one ahead of the real one at every step (within
  every bound: what cost the real stream a message each time when numbers were per stream)
  costs the real stream nothing, in lockstep and on the wall clock;
- in the real session (an attacker reads it from a tick, as every participant can) a number
  beyond the watermark's slack is rejected on arrival (``tests/services/test_forged_numbers.py``
  sends 2^53 and one within the jump bound);
- a restarted publisher (a new session, its numbers from 0 again) is accepted in lockstep,
  by a subscriber that goes on and by the master, and on the wall clock, even with the
  stamps of its previous life;
- a flood of fresh session ids cannot grow an inbox's table, its queue or the master's
  table without bound, nor evict the session lockstep waits on.
"""

from __future__ import annotations

import threading
import time

import zenoh

from schemas.base import Message
from schemas.clock import ClockTick
from schemas.robot import HandCommand, JointState
from services.handler import Sub, new_session
from services.lockstep import LockstepMaster, deliver, run_participant
from services.node import (
    MAX_SEQ_JUMP,
    MAX_SESSIONS,
    MAX_UNNAMED_ITEMS,
    UNANNOUNCED_SLACK,
    ZenohNode,
)
from tests.services.test_lockstep import Q7, Doubler, Summer
from tests.services.test_rejected_input import _mark

N = 12  # steps of an episode


class _SimSide:
    def __init__(self) -> None:
        self.seen: list[bool] = []

    def on_message(self, key: str, msg: Message, payload: bytes | None) -> None:
        self.seen.append(msg.close)  # type: ignore[attr-defined]


def _start(node: ZenohNode, handler: Doubler | Summer) -> tuple[threading.Event, threading.Thread]:
    stop = threading.Event()
    th = threading.Thread(target=run_participant, args=(node, handler, stop, 10.0), daemon=True)
    th.start()
    return stop, th


def _stop(node: ZenohNode, run: tuple[threading.Event, threading.Thread]) -> None:
    run[0].set()
    run[1].join(timeout=5)
    node.close()


def _episode(sim: ZenohNode, master: LockstepMaster, side: _SimSide, episode: int,
             forge: ZenohNode | None = None) -> None:
    """One episode of N steps; ``forge``: one ahead of the real numbers in session 0."""
    master.begin_episode(episode)
    for k in range(N):
        t = k * 0.002
        if forge is not None:
            for key, cls in ((sim.keys.joint_state, JointState), (sim.keys.hand_cmd, HandCommand)):
                ahead = master.watermarks.get(key, -1) + 1  # the real one's number to come
                fields = {"step": 999, "q": Q7, "qd": Q7} if cls is JointState else {"close": True}
                forge.session.put(key, cls(source="doubler" if cls is JointState else "summer",
                                           seq=ahead, stamp=t, session=0,
                                           **fields).model_dump_json().encode())
        sim.emitter.emit(sim.keys.sim_joint_sensor, JointState, stamp=t, step=k, q=Q7, qd=Q7)
        master.run_step(k, t, episode=episode)
        deliver(sim, side, master.watermarks, sessions=master.sessions)  # type: ignore[arg-type]


def _sums(n: int, before: int = 0) -> list[tuple[int, int]]:
    return [(k, before + sum(2 * j for j in range(k + 1))) for k in range(n)]


def _lockstep(make_node, forge: bool):  # type: ignore[no-untyped-def]
    robot = "forged" if forge else "clean"
    sim = make_node("sim", robot)
    nodes = [make_node("doubler", robot), make_node("summer", robot)]
    handlers = [Doubler(sim.keys), Summer(sim.keys)]
    runs = [_start(n, h) for n, h in zip(nodes, handlers, strict=True)]
    side = _SimSide()
    sim.subscribe(Sub(sim.keys.hand_cmd, HandCommand))
    master = LockstepMaster(sim, (("doubler",), ("summer",)), dt=0.002, timeout_s=10.0)
    master.wait_participants(threading.Event(), timeout_s=10.0)
    _episode(sim, master, side, 1, make_node("mallory", robot) if forge else None)
    for n, r in zip(nodes, runs, strict=True):
        _stop(n, r)
    return sim, nodes, handlers, master, side


def test_a_forged_number_in_another_session_costs_the_real_stream_nothing(make_node):
    """One ahead of the real number at every step, on both streams: the clean run exactly.

    With numbers per stream, each such message made the real one after it stale (a step's
    data lost each time, until the next tick's reset); in its own session it is never
    named by a tick, never delivered, and dropped as unannounced.
    """
    _, _, clean, _, clean_side = _lockstep(make_node, forge=False)
    sim, nodes, handlers, master, side = _lockstep(make_node, forge=True)
    assert handlers[1].log == clean[1].log == _sums(N)  # type: ignore[attr-defined]
    assert side.seen == clean_side.seen and len(side.seen) == N
    assert not master.lost and not master.faults
    assert sum(n.counters.get("lockstep_data_timeouts", 0) for n in nodes) == 0
    for node, key in ((nodes[1], sim.keys.joint_state), (sim, sim.keys.hand_cmd)):
        box = node._inboxes[key]
        tail = key.split("/", 2)[-1]
        c = node.inbox_counters()
        assert c[f"{tail}:stale"] + c[f"{tail}:jumped"] == 0, c  # the real ones: all taken
        assert N < c[f"{tail}:received"] <= 2 * N, c  # and the forged session's
        assert c[f"{tail}:unannounced"] >= N - 2, c  # dropped at the tick but one
        assert box.seq_of(master.sessions[key]) == N - 1  # the real session's: untouched
    assert master.sessions[sim.keys.joint_state] == nodes[0].emitter.session


def test_a_forged_number_in_another_session_costs_nothing_on_the_wall_clock(make_node):
    """Real time: forged numbers far ahead in session 0, each real message still taken."""
    alpha, beta, mallory = make_node("alpha"), make_node("beta"), make_node("mallory")
    key = alpha.keys.hand_cmd
    inbox = beta.subscribe(Sub(key, HandCommand, sources=("alpha",)))
    _mark(beta, mallory)
    for i in range(400):  # discovery, bounded: alpha's first messages until one is in
        alpha.emitter.emit(key, HandCommand, stamp=1.0 + 0.001 * i, close=False)
        if beta.wait_any(0.05):
            break
    beta.drain()
    first = alpha.emitter.last_seq[key] + 1
    for i in range(20):
        for seq in (first + i, first + i + 100, 10**6):  # the next, ahead, far ahead
            forged = HandCommand(source="alpha", seq=seq, stamp=9.0, close=True, session=0)
            mallory.session.put(key, forged.model_dump_json().encode())
        alpha.emitter.emit(key, HandCommand, stamp=2.0 + 0.001 * i, close=False)
    real = {key: alpha.emitter.session}
    beta.wait_for({key: first + 19}, timeout_s=10.0, sessions=real)
    _mark(beta, mallory)
    got = [m for _, m, _ in beta.drain()]
    mine = [m.seq for m in got if m.session == alpha.emitter.session]
    assert mine == list(range(first, first + 20))  # every real one, in order
    assert inbox.seq_of(alpha.emitter.session) == first + 19
    # what was taken of session 0 (in real time a forger's own session is delivered like
    # any publisher's: its content is not what sessions defend) is kept apart
    assert {m.session for m in got} <= {0, alpha.emitter.session}


def test_a_restarted_publisher_is_accepted_in_lockstep(make_node):
    """A new session counting from 0: by a subscriber that goes on, and by the master.

    Episode 1 as usual; before episode 2 the doubler restarts (its joint states, read by
    the summer, who goes on, start again at 0 in a new session); before episode 3 the
    summer restarts (its hand commands, read by the master). Every episode's outputs are a
    fresh run's; nobody is lost, no data is waited for in vain, nothing is taken as stale.
    """
    sim = make_node("sim", "restart")
    doubler, summer = make_node("doubler", "restart"), make_node("summer", "restart")
    d, s = Doubler(sim.keys), Summer(sim.keys)
    d_run, s_run = _start(doubler, d), _start(summer, s)
    side = _SimSide()
    hand = sim.subscribe(Sub(sim.keys.hand_cmd, HandCommand))
    master = LockstepMaster(sim, (("doubler",), ("summer",)), dt=0.002, timeout_s=10.0)
    master.wait_participants(threading.Event(), timeout_s=10.0)
    _episode(sim, master, side, 1)
    old_doubler = doubler.emitter.session
    assert master.sessions[sim.keys.joint_state] == old_doubler
    _stop(doubler, d_run)  # the doubler restarts: a new process, a new session
    doubler = make_node("doubler", "restart")
    d = Doubler(sim.keys)
    d_run = _start(doubler, d)
    master.wait_participants(threading.Event(), timeout_s=10.0)
    _episode(sim, master, side, 2)
    assert doubler.emitter.session != old_doubler
    assert doubler.emitter.last_seq[sim.keys.joint_state] == N - 1  # from 0 again
    assert master.sessions[sim.keys.joint_state] == doubler.emitter.session
    assert master.watermarks[sim.keys.joint_state] == N - 1
    assert s.log == _sums(N) + _sums(N, before=_sums(N)[-1][1])  # the summer went on
    states = summer.inbox_counters()
    assert states["robot/joint_state:stale"] == 0 and states["robot/joint_state:jumped"] == 0
    old_summer = summer.emitter.session
    _stop(summer, s_run)  # the summer restarts: the master takes its new session
    summer = make_node("summer", "restart")
    s = Summer(sim.keys)
    s_run = _start(summer, s)
    master.wait_participants(threading.Event(), timeout_s=10.0)
    _episode(sim, master, side, 3)
    assert s.log == _sums(N)
    assert master.sessions[sim.keys.hand_cmd] == summer.emitter.session != old_summer
    assert hand.seq_of(summer.emitter.session) == N - 1
    assert hand.stale == 0 and hand.jumped == 0
    assert len(side.seen) == 3 * N
    assert not master.lost and not master.faults
    assert sum(n.counters.get("lockstep_data_timeouts", 0) for n in (doubler, summer)) == 0
    _stop(doubler, d_run)
    _stop(summer, s_run)


def test_a_restarted_publisher_is_accepted_on_the_wall_clock(make_node):
    """Real time: the new session's numbers from 0 are taken, even with the same stamps.

    (With numbers per stream only a newer stamp got an older number through.) The old
    session's numbers still reject its replays.
    """
    alpha, beta, mallory = make_node("alpha"), make_node("beta"), make_node("mallory")
    key = alpha.keys.hand_cmd
    inbox = beta.subscribe(Sub(key, HandCommand, sources=("alpha",)))
    for _ in range(400):  # discovery, bounded
        alpha.emitter.emit(key, HandCommand, stamp=1.0, close=False)
        if beta.wait_any(0.05):
            break
    beta.drain()
    old, last = alpha.emitter.session, alpha.emitter.last_seq[key]
    replay = HandCommand(source="alpha", seq=last, stamp=1.0, close=False, session=old)
    alpha.close()  # a restart: the same name, a new process
    alpha = make_node("alpha")
    for _ in range(400):  # discovery of the new session's publisher, bounded
        alpha.emitter.emit(key, HandCommand, stamp=1.0, close=True)
        if beta.wait_any(0.05):
            break
    new = alpha.emitter.session
    for _ in range(5):
        alpha.emitter.emit(key, HandCommand, stamp=1.0, close=True)
    beta.wait_for({key: alpha.emitter.last_seq[key]}, timeout_s=10.0, sessions={key: new})
    mallory.session.put(key, replay.model_dump_json().encode())  # the old session's replay
    _mark(beta, mallory)
    got = [m for _, m, _ in beta.drain()]
    assert [m.seq for m in got] == list(range(alpha.emitter.last_seq[key] + 1))  # from 0
    assert {m.session for m in got} == {new} and new != old
    assert inbox.stale == 1  # the replay, in its own session's numbers
    assert inbox.seq_of(old) == last


def test_a_flood_of_fresh_sessions_is_bounded(make_node):
    """2,000 fresh session ids: bounded tables and queue; the named session stays.

    On the wall clock the table of sessions stays at :data:`MAX_SESSIONS` (the oldest
    evicted, counted) and every real message is taken; in lockstep the session the tick
    names is never evicted, at most :data:`MAX_UNNAMED_ITEMS` messages of unnamed sessions
    wait (between throws no tick comes), the real next number is waited for and delivered
    alone, and the flood is gone two ticks later. The master's table of a stream's
    sessions stays bounded too.
    """
    alpha, beta, mallory = make_node("alpha"), make_node("beta"), make_node("mallory")
    key = alpha.keys.hand_cmd
    inbox = beta.subscribe(Sub(key, HandCommand, sources=("alpha",)))
    for i in range(400):  # discovery, bounded
        alpha.emitter.emit(key, HandCommand, stamp=1.0 + 0.001 * i, close=False)
        if beta.wait_any(0.05):
            break
    real = {key: alpha.emitter.session}

    def flood(n: int, stamp: float) -> None:
        before = inbox.received + inbox.rejected
        for _ in range(n):
            m = HandCommand(source="alpha", seq=0, stamp=stamp, close=True, session=new_session())
            mallory.session.put(key, m.model_dump_json().encode(),  # none dropped
                                congestion_control=zenoh.CongestionControl.BLOCK)
        deadline = time.monotonic() + 20.0  # every one taken or rejected (counted)
        while inbox.received + inbox.rejected < before + n and time.monotonic() < deadline:
            time.sleep(0.01)
        assert inbox.received + inbox.rejected == before + n

    flood(2000, 3.0)  # the wall clock
    assert len(inbox.sessions) <= MAX_SESSIONS and inbox.evicted >= 2000 - MAX_SESSIONS
    alpha.emitter.emit(key, HandCommand, stamp=4.0, close=False)
    beta.wait_for({key: alpha.emitter.last_seq[key]}, timeout_s=10.0, sessions=real)
    assert inbox.stale == 0 and inbox.jumped == 0
    beta.drain()
    beta.lockstep = True  # lockstep: a tick names alpha's session at its number
    mark = alpha.emitter.last_seq[key]
    beta.drop_unannounced({key: mark}, real)
    flood(2000, 5.0)
    assert len(inbox.sessions) <= MAX_SESSIONS
    assert alpha.emitter.session in inbox.sessions and inbox.seq_of(alpha.emitter.session) == mark
    assert len(inbox.items) <= MAX_UNNAMED_ITEMS
    alpha.emitter.emit(key, HandCommand, stamp=6.0, close=True)
    beta.wait_for({key: mark + 1}, timeout_s=10.0, sessions=real)
    got = beta.drain({key: mark + 1}, real)
    assert [(m.session, m.seq) for _, m, _ in got] == [(alpha.emitter.session, mark + 1)]
    beta.drop_unannounced({key: mark + 1}, real)
    beta.drop_unannounced({key: mark + 1}, real)
    assert not inbox.items and inbox.unannounced >= 2000
    # a number of the named session beyond its slack is not taken at all
    ahead = HandCommand(source="alpha", seq=mark + 2 + UNANNOUNCED_SLACK, stamp=6.0, close=True,
                        session=alpha.emitter.session)
    before = inbox.rejected
    mallory.session.put(key, ahead.model_dump_json().encode())
    deadline = time.monotonic() + 10.0
    while inbox.rejected == before and time.monotonic() < deadline:
        time.sleep(0.01)
    assert inbox.seq_of(alpha.emitter.session) == mark + 1 and not inbox.items
    # the master: MAX_SESSIONS of a stream's sessions; a long-lived one (its numbers far
    # beyond the jump bound, adopted at every round) outlasts a flood of forged sessions
    # (each adopted once: an acknowledgement that matched its round), so its next claim is
    # still checked against its own number, not taken for a new session's
    sim = make_node("sim")
    master = LockstepMaster(sim, (("alpha",),), dt=0.002, timeout_s=1.0)
    long_lived = new_session()
    for i in range(50):
        master._adopt(key, long_lived, 3 * MAX_SEQ_JUMP + i)
    for _ in range(1000):
        master._adopt(key, new_session(), 0)
    assert len(master._known[key]) == MAX_SESSIONS and long_lived in master._known[key]
    assert master._bad_claim("alpha", key, long_lived, 3 * MAX_SEQ_JUMP + 50) is None
    assert "a new session counts from 0" in str(
        master._bad_claim("alpha", key, new_session(), 3 * MAX_SEQ_JUMP))
    master._adopt(key, alpha.emitter.session, mark + 1)
    assert len(master._known[key]) == MAX_SESSIONS
    assert master.sessions[key] == alpha.emitter.session and master.watermarks[key] == mark + 1
    tick = ClockTick(stamp=0.0, seq=0, source="sim", step=0, dt=0.002,
                     watermarks=dict(master.watermarks), sessions=dict(master.sessions))
    assert tick.sessions[key] == alpha.emitter.session
