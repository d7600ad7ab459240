"""The controller's sending thread over real Zenoh on loopback: order, numbers, failures."""

from __future__ import annotations

import threading
import time

from schemas.robot import JointCommand
from services.codec import decode
from services.node import SenderEmitter

Q7 = (0.0, 0.1, -0.2, 0.3, -0.4, 0.5, -0.6)


def test_messages_arrive_in_order_numbered_in_the_nodes_session(make_node):
    """Commands emitted through the thread arrive in order, numbered in the node's session.

    200 of them, numbered 0..199, with the node's own emitter used on another key between.
    """
    ctrl, bridge = make_node("controller"), make_node("bridge")
    key = ctrl.keys.joint_cmd
    got: list[JointCommand] = []
    done = threading.Event()

    def on_sample(sample: object) -> None:
        got.append(decode(JointCommand, sample.payload.to_bytes()))  # type: ignore[attr-defined]
        if len(got) == 200:
            done.set()

    sub = bridge.session.declare_subscriber(key, on_sample)
    time.sleep(0.3)
    sender = SenderEmitter(ctrl)
    for i in range(200):
        m = sender.emit(key, JointCommand, stamp=i * 0.002, step=i, q_ref=Q7, qd_ref=Q7)
        assert m.seq == i and m.session == ctrl.emitter.session  # built in the caller
        if i % 50 == 0:
            ctrl.emitter.emit(ctrl.keys.health("controller"), JointCommand, stamp=0.0, step=0,
                              q_ref=Q7, qd_ref=Q7)
    sender.close()
    assert done.wait(5.0), f"{len(got)} of 200 arrived"
    assert [m.step for m in got] == list(range(200))
    assert [m.seq for m in got] == list(range(200))
    assert {m.session for m in got} == {ctrl.emitter.session}
    assert sender.failed == 0
    sub.undeclare()


def test_a_put_that_fails_is_counted_and_the_caller_goes_on(make_node):
    """A closed session: the thread counts what it could not send; the caller goes on.

    Emitting still returns the built message, and the thread runs until closed.
    """
    ctrl = make_node("controller")
    sender = SenderEmitter(ctrl)
    ctrl.close()
    for i in range(3):
        sender.emit(ctrl.keys.joint_cmd, JointCommand, stamp=0.0, step=i, q_ref=Q7, qd_ref=Q7)
    sender.close()
    assert sender.failed == 3
    sender.close()  # idempotent
