"""One forged number wedges nothing in lockstep (issue 30, items 1 and 2).

What got through before, with a participant's own credentials (so the routers' access
control lets it): one acknowledgement or one measurement with sequence number 2^53 made
every real one after it look like a replay (vision lost, 137 real measurements rejected);
an acknowledgement claiming other services' streams at 2^53 made the bridge wait for a
command that never came. Numbers belong to a publisher session now, so the forged joint
states are sent twice: in another session (an attacker who does not know the real one: it
costs the real stream nothing) and in the real session, read from a tick (every
participant reads them: the jump bound and the next tick's reset defend it). Here the
forgeries hit a lockstep run over real Zenoh whose
two participants carry the names and streams of the real bridge (joint states, round 0)
and controller (hand commands, round 1); the simulator's node checks sources against the
stream table as the services' does. The run must give exactly the results of a run without
them, and the forgeries must be counted and named.
"""

from __future__ import annotations

import logging
import threading
import time

import zenoh

from schemas.clock import ClockTick, LockstepAck
from schemas.keys import Keys
from schemas.robot import HandCommand, JointState
from services.codec import decode, encode
from services.handler import Sub
from services.lockstep import LockstepMaster, deliver
from services.node import MAX_SEQ_JUMP, ZenohNode
from services.zenoh_config import ZenohArgs, build_config
from tests.services.test_lockstep import Q7, Doubler, Summer, start_participants

FORGE_AT = 10  # the step before which the forgeries are sent
LATE_AT = 20  # the step before which an acknowledgement of step 0 arrives
BIG = 2**53


class Bridge(Doubler):
    name = "bridge"


class Controller(Summer):
    name = "controller"


def test_forged_acks_claims_and_numbers_change_nothing(router: str) -> None:
    keys = Keys("forged")
    args = ZenohArgs(mode="client", connect=(router,))
    sim = ZenohNode("sim", args, keys, logging.getLogger("sim"), table_sources=True)
    nodes = [ZenohNode(n, args, keys, logging.getLogger(n)) for n in ("bridge", "controller")]
    handlers = [Bridge(keys), Controller(keys)]
    stop = threading.Event()
    threads = start_participants(nodes, handlers, stop)
    seen: list[bool] = []

    class SimSide:
        def on_message(self, key, msg, payload):  # type: ignore[no-untyped-def]
            seen.append(msg.close)

    side = SimSide()
    sim.subscribe(Sub(keys.hand_cmd, HandCommand))
    master = LockstepMaster(sim, (("bridge",), ("controller",)), dt=0.002, timeout_s=10.0)
    last_state = [-1]
    real = [0]  # the joint states' session, as the ticks name it
    with zenoh.open(build_config(args)) as attacker:
        def on_state(sample: zenoh.Sample) -> None:
            last_state[0] = max(last_state[0], decode(JointState, sample.payload.to_bytes()).seq)

        def on_tick(sample: zenoh.Sample) -> None:
            tick = decode(ClockTick, sample.payload.to_bytes())
            real[0] = tick.sessions.get(keys.joint_state, real[0])

        def forge(t: float) -> None:
            # the controller's acknowledgement of round 1 of the coming step, claiming the
            # bridge's joint states and another robot's key far ahead; and forged joint
            # states: at 2^53, and within the jump bound (no watermark ever announces it),
            # in a session of its own (0: no session field) and in the real one
            attacker.put(keys.clock_ack("controller"), encode(LockstepAck(
                stamp=t, seq=BIG, source="controller", step=FORGE_AT, rnd=1,
                published={keys.joint_state: BIG, "bc/other/robot/joint_cmd": BIG})))
            assert real[0] != 0
            near = last_state[0] + MAX_SEQ_JUMP // 2  # (its own puts reach on_state too)
            for session in (0, real[0]):
                for seq in (BIG, near):
                    attacker.put(keys.joint_state, encode(JointState(
                        stamp=t, seq=seq, source="bridge", step=999, q=Q7, qd=Q7,
                        session=session)))

        sub = attacker.declare_subscriber(keys.joint_state, on_state)
        ticks = attacker.declare_subscriber(keys.clock_tick, on_tick)
        master.wait_participants(stop, timeout_s=10.0)
        time.sleep(0.3)  # the attacker's subscription reaches the router
        for k in range(40):
            if k == FORGE_AT:  # sent before the step, so the forged ack waits for its round
                forge(k * 0.002)
                time.sleep(0.3)  # ... and has reached everyone (another session: no order)
            if k == LATE_AT:  # an ack of a round long past, claiming the controller's stream:
                # never adopted, but its claim is checked all the same (not only in its round)
                attacker.put(keys.clock_ack("bridge"), encode(LockstepAck(
                    stamp=0.0, seq=BIG, source="bridge", step=0, rnd=0,
                    published={keys.hand_cmd: 5})))
                time.sleep(0.3)
            sim.emitter.emit(keys.sim_joint_sensor, JointState, stamp=k * 0.002, step=k,
                             q=Q7, qd=Q7)
            master.run_step(k, k * 0.002, episode=1)
            deliver(sim, side, master.watermarks, sessions=master.sessions)  # type: ignore[arg-type]
        sub.undeclare()
        ticks.undeclare()
    stop.set()
    for th in threads:
        th.join(timeout=5)
    try:
        # exactly the sums of a run without the forgeries: nothing forged was delivered
        assert handlers[1].log == [(k, sum(2 * j for j in range(k + 1))) for k in range(40)]
        assert len(seen) >= 39  # (the forged ack stood in for one real one: a round early)
        assert not master.lost  # nobody was wedged
        claims = [f for f in master.faults if "claimed" in f]
        assert len(claims) == 2, master.faults  # one fault per participant and episode
        assert (f"controller's acknowledgement claimed {keys.joint_state} at {BIG}: a stream "
                "controller does not publish (its writers: bridge)") in claims[0]
        assert (f"bridge's acknowledgement claimed {keys.hand_cmd} at 5: a stream bridge "
                "does not publish (its writers: controller)") in claims[1]  # the late one
        assert sim.counters["ack_claims_rejected"] == 3
        assert master.watermarks[keys.joint_state] < MAX_SEQ_JUMP  # never adopted
        assert master.sessions[keys.joint_state] == nodes[0].emitter.session
        c = nodes[1].inbox_counters()  # the controller's: it reads the joint states
        assert c["robot/joint_state:jumped"] == 1, str(c)  # 2^53 in the real session
        # the one within the bound in the real session (its number reset), and the forged
        # session's first (taken at 2^53, its next one then stale), never named
        assert c["robot/joint_state:unannounced"] >= 2
        assert c["robot/joint_state:stale"] == 1
    finally:
        for n in (sim, *nodes):
            n.close()
