"""Lockstep over real Zenoh: rounds, watermarks, determinism; and the in-process twin."""

from __future__ import annotations

import threading

from schemas.base import Message
from schemas.robot import HandCommand, JointState
from services.handler import Emitter, ServiceHandler, Sub
from services.lockstep import LockstepMaster, deliver, run_participant

Q7 = (0.0,) * 7


class Doubler(ServiceHandler):
    """Round 0: answers each sensor value with twice its step (on hand/cmd as a carrier)."""

    name = "doubler"
    rounds = (0,)

    def __init__(self, keys):
        self.keys = keys
        self.seen: list[int] = []

    def subscriptions(self):
        return [Sub(self.keys.sim_joint_sensor, JointState)]

    def on_message(self, key, msg, payload):
        self.seen.append(msg.step)

    def on_tick(self, step, t, rnd, out: Emitter):
        out.emit(self.keys.joint_state, JointState, stamp=t, step=2 * self.seen[-1], q=Q7, qd=Q7)


class Summer(ServiceHandler):
    """Round 1: sums what the doubler said during the same step and reports it."""

    name = "summer"
    rounds = (1,)

    def __init__(self, keys):
        self.keys = keys
        self.total = 0
        self.log: list[tuple[int, int]] = []

    def subscriptions(self):
        return [Sub(self.keys.joint_state, JointState)]

    def on_message(self, key, msg: Message, payload):
        self.total += msg.step  # type: ignore[attr-defined]

    def on_tick(self, step, t, rnd, out):
        self.log.append((step, self.total))
        out.emit(self.keys.hand_cmd, HandCommand, stamp=t, close=self.total % 2 == 0)


def start_participants(nodes, handlers, stop: threading.Event) -> list[threading.Thread]:  # type: ignore[no-untyped-def]
    """Each node's lockstep participant loop in a thread of its own, until ``stop``."""
    threads = [threading.Thread(target=run_participant, args=(n, h, stop, 10.0), daemon=True)
               for n, h in zip(nodes, handlers, strict=True)]
    for th in threads:
        th.start()
    return threads


def _run(make_node, n_steps: int, robot: str = "test") -> tuple[list[tuple[int, int]], list[bool]]:
    sim = make_node("sim", robot)
    nodes = [make_node("doubler", robot), make_node("summer", robot)]
    handlers = [Doubler(sim.keys), Summer(sim.keys)]
    stop = threading.Event()
    threads = start_participants(nodes, handlers, stop)
    seen: list[bool] = []

    class SimSide:
        def subscriptions(self):
            return [Sub(sim.keys.hand_cmd, HandCommand)]

        def on_message(self, key, msg, payload):
            seen.append(msg.close)

    side = SimSide()
    for s in side.subscriptions():
        sim.subscribe(s)
    master = LockstepMaster(sim, (("doubler",), ("summer",)), dt=0.002, timeout_s=10.0)
    master.wait_participants(stop, timeout_s=10.0)
    for k in range(n_steps):
        sim.emitter.emit(sim.keys.sim_joint_sensor, JointState, stamp=k * 0.002, step=k, q=Q7,
                         qd=Q7)
        master.run_step(k, k * 0.002, episode=1)
        deliver(sim, side, master.watermarks, sessions=master.sessions)  # type: ignore[arg-type]
    stop.set()
    for th in threads:
        th.join(timeout=5)
    return handlers[1].log, seen  # type: ignore[attr-defined]


def test_rounds_see_exactly_the_previous_rounds(make_node):
    """In round 1 of step k the summer has received the doubler's answer of step k, no more."""
    log, seen = _run(make_node, 40)
    assert log == [(k, sum(2 * j for j in range(k + 1))) for k in range(40)]
    assert len(seen) == 40  # the master got every output before advancing


def test_two_runs_are_identical(make_node):
    """The same inputs give the same outputs in every run, whatever the network timing."""
    assert _run(make_node, 25, "run-a") == _run(make_node, 25, "run-b")
