"""The bridge on a C4G in real time: processes, real UDP and Zenoh, the wall clock.

The bridge runs as ``ballcatch up --backend c4g-robot`` starts it (``--clock wall``,
backend c4g), the C4G is the stand-alone emulator (``robot_bridge.c4g.standalone``: its own
servo model, one packet every 2 ms). A client plays the controller. Checked: joint states
flow at the C4G's pace and start at the robot's pose; a smooth command moves the axes; a
C4G frozen past the late-cycle bound is driven off (the bridge logs the defined stop with
its cause) and picks the link up again with a new handshake; a C4G that goes silent is
logged, the bridge keeps running, and a restarted C4G is served again.

The timing bounds are loosened (late cycle 150 ms, no fresh reference required each cycle,
a command watchdog of 100 cycles instead of 3: this test's Python "controller" is not
real-time) so that a slow, shared test machine does not fault the link by itself: the test
checks what the bridge does on a fault, not how fast this machine is.
"""

from __future__ import annotations

import os
import signal
import threading
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pytest
import zenoh

from ballcatch.launcher import Launch, ServiceSpec, free_udp_port, start_system
from ballcatch.throw_client import wait_alive
from schemas.keys import Keys
from schemas.robot import JointCommand, JointState
from services.codec import decode, encode
from services.log import read_events
from services.netutil import free_port
from services.robot.kinematics import RobotKinematics
from services.zenoh_config import ZenohArgs, build_config

# realtime: the C4G's 2 ms cycles on the wall clock, the late-cycle bound (loosened to 150 ms)
pytestmark = pytest.mark.realtime

ROBOT = "c4grt"
HOME = RobotKinematics().home_q
LATE_MS = 150.0  # [ms] the bridge's late-cycle bound in this test


@dataclass
class Rig:
    launch: Launch
    session: zenoh.Session
    keys: Keys
    port: int
    run_dir: Path
    states: list[JointState] = field(default_factory=list)
    lock: threading.Lock = field(default_factory=threading.Lock)
    lives: int = 0

    def on_state(self, sample: zenoh.Sample) -> None:
        msg = decode(JointState, sample.payload.to_bytes())
        with self.lock:
            self.states.append(msg)

    def since(self, t0: float) -> list[JointState]:
        with self.lock:
            return [s for s in self.states if s.stamp >= t0]

    def start_c4g(self) -> str:
        self.lives += 1
        name = f"c4g-{self.lives}"
        self.launch.start(name, ["robot_bridge.c4g.standalone", "--set", "server_host=127.0.0.1",
                                 "--set", f"server_port={self.port}", "--retry-s", "0.2"])
        return name

    def events(self, name: str) -> list[dict[str, object]]:
        return read_events(self.run_dir / f"{name}.log")


def wait_until(cond: Callable[[], bool], timeout_s: float, what: str) -> None:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if cond():
            return
        time.sleep(0.05)  # bounded polling
    raise AssertionError(f"timed out after {timeout_s} s waiting for {what}")


@pytest.fixture(scope="module")
def rig(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Rig]:
    run_dir = tmp_path_factory.mktemp("c4grt")
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    port = free_udp_port()
    spec = ServiceSpec(endpoint, clock="wall", robot=ROBOT, backend="c4g-robot", c4g_port=port,
                       extra={"bridge": ["--set", "c4g.host=127.0.0.1",
                                         "--set", f"c4g.late_cycle_ms={LATE_MS}",
                                         "--set", "c4g.require_fresh_reference=false",
                                         "--set", "watchdog_cycles=100"]})
    launch = start_system(run_dir, spec, ["bridge"])
    keys = Keys(ROBOT)
    try:
        session = zenoh.open(build_config(ZenohArgs(mode="client", connect=(endpoint,))))
        r = Rig(launch, session, keys, port, run_dir)
        sub = session.declare_subscriber(keys.joint_state, r.on_state)
        wait_alive(session, keys, ["bridge"], timeout_s=60.0)
        r.start_c4g()
        yield r
        sub.undeclare()
        session.close()
    finally:
        launch.stop()


def test_joint_states_at_the_c4g_pace_from_the_robot_pose(rig: Rig) -> None:
    """Joint states one per C4G cycle, in order, from the C4G's pose; uncommanded, held.

    The first state is the emulator's start (home); the bridge holds the pose it has. Written
    for any order of this module's tests: the hold is checked on the pose the C4G reports now
    (another test may have moved the track), the start on the first state ever.
    """
    wait_until(lambda: len(rig.since(0.0)) >= 200, 30.0, "200 joint states")
    t0 = time.time()
    wait_until(lambda: len(rig.since(t0)) >= 200, 30.0, "200 joint states from now")
    states = rig.since(0.0)
    stamps = np.array([s.stamp for s in states])
    assert np.all(np.diff(stamps) > 0.0), "one joint state per C4G cycle, in order"
    np.testing.assert_allclose(np.array(states[0].q), HOME, atol=1e-5)
    held = rig.since(t0)
    q_held = np.array([s.q for s in held])
    np.testing.assert_allclose(q_held, np.broadcast_to(q_held[-1], q_held.shape), atol=1e-5)
    assert held[-1].mode == "stopped"


def test_smooth_command_moves_the_axes(rig: Rig) -> None:
    """The controller's role: a 10 cm cosine move of the track in 1 s, every 2 ms."""
    wait_until(lambda: len(rig.since(0.0)) > 0, 30.0, "a joint state")
    q0 = np.array(rig.since(0.0)[-1].q)
    pub = rig.session.declare_publisher(rig.keys.joint_cmd)
    amp, dur = 0.10, 1.0
    t_start = time.time()
    i = 0
    while True:
        tau = min(time.time() - t_start, dur)
        q = q0.copy()
        qd = np.zeros(7)
        q[0] += amp * 0.5 * (1.0 - np.cos(np.pi * tau / dur))
        qd[0] = amp * 0.5 * np.pi / dur * np.sin(np.pi * tau / dur)
        pub.put(encode(JointCommand(stamp=time.time(), seq=i, source="controller", step=i,
                                    q_ref=tuple(q), qd_ref=tuple(qd))))
        i += 1
        if time.time() - t_start > dur + 0.3:
            break
        time.sleep(0.002)  # the controller's period: the command stream's pace
    t_last = time.time()
    # the bridge's joint states of 10 C4G cycles after the last command are in
    wait_until(lambda: len(rig.since(t_last)) >= 10, 30.0, "joint states after the last command")
    pub.undeclare()
    moved = rig.since(t_start)
    assert moved, "joint states during the move"
    track = np.array([s.q[0] for s in moved])
    # this Python "controller" sends a command every 2-4 ms, not every cycle, and the
    # bridge moves the reference at most by the commanded speed per cycle: the track lags
    # its command, it does not overshoot it and does not move back
    assert q0[0] + 0.5 * amp < track[-1] <= q0[0] + amp + 1e-3
    assert np.all(np.diff(track) > -1e-3), "the track moved one way"
    np.testing.assert_allclose(np.array(moved[-1].q)[1:], q0[1:], atol=1e-4)


def test_frozen_c4g_is_driven_off_then_the_link_reopens(rig: Rig) -> None:
    """A C4G frozen 0.6 s (> the 150 ms bound): drive off, logged; a new handshake serves."""
    name = f"c4g-{rig.lives}"
    proc = rig.launch.procs[name]
    wait_until(lambda: len(rig.since(time.time() - 0.5)) > 10, 30.0, "running cycles")
    os.kill(proc.pid, signal.SIGSTOP)
    time.sleep(0.6)  # the fault itself: frozen this long (not a synchronisation)
    os.kill(proc.pid, signal.SIGCONT)
    t_back = time.time()

    def faulted() -> bool:
        return any(e.get("msg") == "robot link fault: defined stop"
                   and e.get("cause") == "late_cycle" for e in rig.events("bridge"))

    wait_until(faulted, 20.0, "the bridge's late-cycle fault in its log")
    wait_until(lambda: any(e.get("msg") == "drive off by the PC" for e in rig.events(name)),
               20.0, "the C4G's drive off")
    wait_until(lambda: any(e.get("msg") == "robot link back: holding position"
                           for e in rig.events("bridge")), 20.0, "the link back")
    wait_until(lambda: len(rig.since(t_back + 0.5)) > 50, 20.0, "cycles after the handshake")
    assert proc.poll() is None and rig.launch.procs["bridge"].poll() is None


def test_silent_c4g_is_logged_and_a_restarted_one_is_served(rig: Rig) -> None:
    old = rig.launch.procs[f"c4g-{rig.lives}"]
    old.kill()
    old.wait()
    t_dead = time.time()
    wait_until(lambda: any(e.get("msg") == "C4G silent: no cycle" for e in rig.events("bridge")),
               20.0, "the bridge logging the silence")
    assert rig.launch.procs["bridge"].poll() is None, "the bridge outlives its robot"
    assert not rig.since(t_dead + 0.3), "no joint state is made up while the C4G is silent"
    rig.start_c4g()
    t_new = time.time()
    wait_until(lambda: len(rig.since(t_new)) > 50, 30.0, "joint states from the new C4G")
    # the new C4G starts at home (its own joint model): the bridge holds it there
    np.testing.assert_allclose(np.array(rig.since(t_new)[-1].q), HOME, atol=1e-4)


