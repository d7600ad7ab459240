"""Rejected input never stalls lockstep nor counts for a watermark (issue 14).

Over real Zenoh on loopback, without access control (what the routers' ACL would stop is
sent anyway): a wildcard put, a foreign source, a malformed payload, an exact replay and a
forged older sequence number with a newer stamp (in a session of its own: 0, and in the
real one). Each is rejected and counted, or kept apart in its session; the real session's
number never goes back; the authorised publisher's next message is waited for and taken
as usual.
"""

from __future__ import annotations

import threading

import pytest

from schemas.base import Message
from schemas.errors import LockstepError
from schemas.robot import HandCommand, JointState
from services.handler import Emitter, ServiceHandler, Sub
from services.lockstep import LockstepMaster, deliver
from services.node import ZenohNode
from tests.services.test_lockstep import start_participants

Q7 = (0.0,) * 7


def _mark(beta: ZenohNode, mallory: ZenohNode) -> None:
    """Mallory's marker after its junk (same session, same priority): then all of it is in."""
    key = f"bc/{beta.keys.robot}/test/mark"
    box = beta._internal.get(key) or beta.subscribe_internal(Sub(key, HandCommand,
                                                                 sources=("mallory",)))
    for i in range(400):  # also covers discovery of the subscription: bounded
        mark = HandCommand(source="mallory", seq=i, stamp=0.0, close=True)
        mallory.session.put(key, mark.model_dump_json().encode())
        if beta.take(box, 0.05) is not None:
            return
    raise AssertionError("mallory's marker never arrived")


def _msg(key: str, source: str, seq: int, stamp: float, session: int = 0) -> bytes:
    """A well-formed message of the key's type."""
    if key.endswith("joint_state"):
        m: Message = JointState(source=source, seq=seq, stamp=stamp, step=99, q=Q7, qd=Q7,
                                session=session)
    else:
        m = HandCommand(source=source, seq=seq, stamp=stamp, close=True, session=session)
    return m.model_dump_json().encode()


def _junk(mallory: ZenohNode, key: str, owner: str, seq: int, stamp: float,
          session: int = 0) -> None:
    """Everything that must be rejected, on ``key`` whose only publisher is ``owner``."""
    prefix = key.rsplit("/", 1)[0]
    put = mallory.session.put  # (no publisher: nothing waits for matching subscribers)
    put(f"{prefix}/*", _msg(key, owner, 10**6, stamp))  # a wildcard put
    put(key, _msg(key, "mallory", 10**6, stamp))  # a foreign source
    put(key, b"\x00not json")  # malformed
    put(key, _msg(key, owner, seq, stamp, session))  # an older seq, a newer stamp


def test_rejected_messages_never_count_and_never_make_anyone_wait(make_node):
    """After the junk, the owner's session's number is still its own; its next is taken.

    The forged older number in a session of its own (0) changes nothing of the owner's
    session. In the owner's session, in real time a message with an older sequence number
    but a newer stamp is taken but does not move the number back; in lockstep it is a replay.
    """
    alpha, beta, mallory = make_node("alpha"), make_node("beta"), make_node("mallory")
    key = alpha.keys.hand_cmd
    inbox = beta.subscribe(Sub(key, HandCommand, sources=("alpha",)))
    _mark(beta, mallory)
    for i in range(400):  # discovery, bounded: alpha's first messages until one is in
        alpha.emitter.emit(key, HandCommand, stamp=0.001 * i, close=False)
        if beta.wait_any(0.05):
            break
    seq = alpha.emitter.last_seq[key]
    real = {key: alpha.emitter.session}
    beta.wait_for({key: seq}, timeout_s=10.0, sessions=real)
    for session in (0, alpha.emitter.session):
        _junk(mallory, key, "alpha", seq=0, stamp=5.0, session=session)
    _mark(beta, mallory)
    assert inbox.seq_of(alpha.emitter.session) == seq
    assert inbox.seq_of(0) == 0  # the forged session's own number
    assert inbox.foreign == 4  # the wildcard puts and the foreign sources
    with pytest.raises(LockstepError):  # nothing stands in for alpha's next
        beta.wait_for({key: seq + 1}, timeout_s=0.2, sessions=real)
    alpha.emitter.emit(key, HandCommand, stamp=6.0, close=True)
    beta.wait_for({key: seq + 1}, timeout_s=10.0, sessions=real)
    beta.lockstep = True  # lockstep: the forged older seq is a replay
    before = inbox.stale
    for session in (0, alpha.emitter.session):
        _junk(mallory, key, "alpha", seq=0, stamp=7.0, session=session)
    _mark(beta, mallory)
    assert inbox.stale == before + 2 and inbox.seq_of(alpha.emitter.session) == seq + 1


class Doubler(ServiceHandler):
    """Round 0: answers each sensor value with twice its step."""

    name = "doubler"
    rounds = (0,)

    def __init__(self, keys) -> None:  # type: ignore[no-untyped-def]
        self.keys = keys
        self.seen: list[int] = []

    def subscriptions(self) -> list[Sub]:
        return [Sub(self.keys.sim_joint_sensor, JointState, sources=("sim",))]

    def on_message(self, key: str, msg: Message, payload: bytes | None) -> None:
        self.seen.append(msg.step)  # type: ignore[attr-defined]

    def on_tick(self, step: int, t: float, rnd: int, out: Emitter) -> None:
        out.emit(self.keys.joint_state, JointState, stamp=t, step=2 * self.seen[-1], q=Q7,
                 qd=Q7)


class Summer(ServiceHandler):
    """Round 1: sums what the doubler said and reports it on ``hand/cmd``."""

    name = "summer"
    rounds = (1,)

    def __init__(self, keys) -> None:  # type: ignore[no-untyped-def]
        self.keys = keys
        self.total = 0
        self.log: list[tuple[int, int]] = []

    def subscriptions(self) -> list[Sub]:
        return [Sub(self.keys.joint_state, JointState, sources=("doubler",))]

    def on_message(self, key: str, msg: Message, payload: bytes | None) -> None:
        self.total += msg.step  # type: ignore[attr-defined]

    def on_tick(self, step: int, t: float, rnd: int, out: Emitter) -> None:
        self.log.append((step, self.total))
        out.emit(self.keys.hand_cmd, HandCommand, stamp=t, close=self.total % 2 == 0)


def _run(make_node, n_steps: int, robot: str, attack: bool):  # type: ignore[no-untyped-def]
    sim = make_node("sim", robot)
    nodes = [make_node("doubler", robot), make_node("summer", robot)]
    mallory = make_node("mallory", robot)
    handlers = [Doubler(sim.keys), Summer(sim.keys)]
    stop = threading.Event()
    threads = start_participants(nodes, handlers, stop)
    seen: list[bool] = []

    class SimSide:
        def on_message(self, key: str, msg: Message, payload: bytes | None) -> None:
            seen.append(msg.close)  # type: ignore[attr-defined]

    sim.subscribe(Sub(sim.keys.hand_cmd, HandCommand, sources=("summer",)))
    master = LockstepMaster(sim, (("doubler",), ("summer",)), dt=0.002, timeout_s=10.0)
    master.wait_participants(stop, timeout_s=10.0)
    for k in range(n_steps):
        t = k * 0.002
        if attack and k >= 2:  # junk on both streams between every two steps
            _junk(mallory, sim.keys.joint_state, "doubler", seq=0, stamp=t + 1.0)
            _junk(mallory, sim.keys.hand_cmd, "summer", seq=0, stamp=t + 1.0)
        sim.emitter.emit(sim.keys.sim_joint_sensor, JointState, stamp=t, step=k, q=Q7, qd=Q7)
        master.run_step(k, t, episode=1)
        deliver(sim, SimSide(), master.watermarks,  # type: ignore[arg-type]
                sessions=master.sessions)
    stop.set()
    for th in threads:
        th.join(timeout=5)
    timeouts = sum(n.counters.get("lockstep_data_timeouts", 0) for n in nodes)
    # a forged session's first message is not rejected: kept apart, never named by a tick,
    # and dropped as unannounced
    rejected = sum(n.total_rejected() + sum(v for k, v in n.inbox_counters().items()
                                            if k.endswith(":unannounced"))
                   for n in [*nodes, sim])
    return handlers[1].log, seen, master.lost, timeouts, rejected  # type: ignore[attr-defined]


def test_junk_between_steps_changes_nothing_in_lockstep(make_node):
    """Junk on the streams a participant and the master wait for: same results, no wait.

    A forged older sequence number with a newer stamp once moved a watermark back and
    wedged the bridge on ``hand/cmd`` for good (issue 14); now nobody loses a round, no
    data timeout is counted, and every output is what the clean run gave.
    """
    clean = _run(make_node, 12, "clean", attack=False)
    attacked = _run(make_node, 12, "attacked", attack=True)
    assert attacked[:4] == clean[:4]
    assert attacked[2] == {} and attacked[3] == 0
    assert attacked[4] >= 10 * 4 * 2  # every piece of junk was rejected and counted
