"""Faults in lockstep over real Zenoh: services killed mid-throw, frozen, cut off.

A system (router, simulator, bridge, vision, estimator, controller as processes) serves the
scenarios. A fault throw is released, then a service is killed (SIGKILL) or stopped
(SIGSTOP, later SIGCONT: a frozen service, or its link cut); the throw must end with a judged
result naming the fault, no joint limit crossed, and the robot at rest, every joint's
acceleration within its limit all along (from the simulator's joint sensor, one sample per
control period). The service is then restarted (or continued) and the next throw of a seed
that is normally caught must be caught again, with the rest never restarted.

Each test is independent: before it, the system it is handed is verified clean (every
service's process running and not stopped, every liveliness token seen, the last throw
without a fault); a system that is not (a test that failed half-way and left a service
killed, say) is stopped and a fresh one started, so no test's outcome depends on which ran
before it. The simulator's acknowledgement timeout (2 s) is the only wall-clock deadline
involved, and every fault is on the right side of it by a wide margin (a kill or a 3 s
freeze: lost whatever the load; a 0.5 s cut: only a pause, however slow the machine, because a
SIGCONTed service answers its pending round at once); these tests are ``realtime`` for it.
"""

from __future__ import annotations

import os
import signal
import subprocess
import threading
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pytest
import zenoh

from ballcatch.launcher import ENV, Launch, ServiceSpec, start_system
from ballcatch.throw_client import request_throw, wait_alive
from schemas.health import ControllerStatus, ServiceHealth
from schemas.keys import Keys
from schemas.robot import JointState
from schemas.throw import ThrowResult
from schemas.truth import GroundTruth
from services.codec import decode
from services.log import read_events
from services.netutil import free_port
from services.robot.kinematics import RobotKinematics
from services.world import WorldConfig
from services.zenoh_config import ZenohArgs, build_config

ROBOT = "faults"
SERVICES = ("sim", "bridge", "vision", "estimator", "controller")
ACK_TIMEOUT_S = 2.0  # [s] the simulator declares a silent participant lost after this
FREEZE_S = 3.0  # [s] a frozen service (longer than the timeout)
CUT_S = 0.5  # [s] a link cut shorter than the timeout (1.5 s of margin for the late answer)
FAULT_SEED = 3  # thrown while a service fails
CATCH_SEED = 4  # caught when everything runs (in process and over Zenoh)
DT = 0.002  # [s] control period
KIN = RobotKinematics()
# when each service fails: truth samples (one every 10 ms) after the release. The estimator
# fails once its estimate is stable (the controller finishes the catch on its last plan); the
# others fail during the interception.
FAULT_AFTER = {"vision": 20, "estimator": 40, "controller": 20, "bridge": 20}
# restarted at once (it then joins at the next throw, not during this one) or once the throw
# is over
RESTART_AT_ONCE = {"vision": True, "estimator": False, "controller": True, "bridge": False}


def spec(endpoint: str) -> ServiceSpec:
    """The fault tests' services: lockstep, profile best, a short acknowledgement timeout."""
    return ServiceSpec(endpoint, robot=ROBOT, profile="best",
                       extra={"sim": ["--ack-timeout", str(ACK_TIMEOUT_S)]})


@dataclass
class System:
    """The running processes, a client session and what it has seen of the current throw."""

    launch: Launch
    endpoint: str
    session: zenoh.Session
    keys: Keys
    run_dir: Path
    sensor: list[JointState] = field(default_factory=list)
    flight: threading.Event = field(default_factory=threading.Event)
    phases: set[str] = field(default_factory=set)  # the controller's, during the throw
    degraded: list[str] = field(default_factory=list)  # the simulator's degraded reports
    _flight_n: int = 0
    fault_after: int = 20  # truth samples (every 10 ms) after the release before the fault
    _lock: threading.Lock = field(default_factory=threading.Lock)
    _lives: dict[str, int] = field(default_factory=dict)
    subs: list[object] = field(default_factory=list)  # the session's subscribers
    last_fault: str | None = None  # of the last throw (None: none, or no throw yet)

    def on_sensor(self, sample: zenoh.Sample) -> None:
        msg = decode(JointState, sample.payload.to_bytes())
        with self._lock:
            self.sensor.append(msg)

    def on_status(self, sample: zenoh.Sample) -> None:
        self.phases.add(decode(ControllerStatus, sample.payload.to_bytes()).phase)

    def on_health(self, sample: zenoh.Sample) -> None:
        h = decode(ServiceHealth, sample.payload.to_bytes())
        if h.state == "degraded":
            self.degraded.append(h.detail)

    def on_truth(self, sample: zenoh.Sample) -> None:
        msg = decode(GroundTruth, sample.payload.to_bytes())
        if msg.phase == "flight":
            self._flight_n += 1
            if self._flight_n >= self.fault_after:
                self.flight.set()

    def wait_degraded(self, name: str, timeout_s: float = 30.0) -> bool:
        """Whether a "degraded" health report of the simulator names ``name`` as lost."""
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            if any(f"lost {name}" in d for d in list(self.degraded)):
                return True
            time.sleep(0.05)  # bounded polling of the reports received
        return False

    def argv(self, name: str) -> list[str]:
        return spec(self.endpoint).argv(name, SERVICES)

    def proc(self, name: str) -> subprocess.Popen[bytes]:
        """The service's current process (its latest restart)."""
        life = self._lives.get(name, 0)
        return self.launch.procs[name if life == 0 else f"{name}-{life}"]

    def pid(self, name: str) -> int:
        return self.proc(name).pid

    def restart(self, name: str) -> None:
        """Start the service again (no waiting)."""
        life = self._lives.get(name, 0) + 1
        self._lives[name] = life
        self.launch.start(f"{name}-{life}", self.argv(name), env=ENV)

    def wait_gone(self, name: str, timeout_s: float = 20.0) -> None:
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            seen = {str(r.ok.key_expr).rsplit("/", 1)[-1]
                    for r in self.session.liveliness().get(self.keys.alive_all, timeout=1.0)
                    if r.ok is not None}
            if name not in seen:
                return
            time.sleep(0.1)  # bounded polling of the liveliness tokens
        raise AssertionError(f"{name}'s liveliness token outlived its process")

    def throw(self, seed: int, fault: Callable[[], None] | None = None, fault_after: int = 20
              ) -> tuple[ThrowResult, list[JointState], float]:
        """One throw; ``fault`` runs in a thread ``fault_after`` truth samples after release.

        Returns the result, the joint sensor samples of the throw and the wall time [s].
        """
        with self._lock:
            self.sensor = []
        self.phases = set()
        self.degraded = []
        self._flight_n = 0
        self.fault_after = fault_after
        self.flight.clear()
        worker = None
        if fault is not None:
            def run() -> None:
                if self.flight.wait(60.0):
                    fault()

            worker = threading.Thread(target=run, daemon=True)
            worker.start()
        t0 = time.monotonic()
        self.last_fault = "(the throw did not end)"
        result = request_throw(self.session, self.keys, seed=seed, timeout_s=120.0)
        self.last_fault = result.fault
        wall = time.monotonic() - t0
        if worker is not None:
            worker.join(timeout=30.0)
            assert not worker.is_alive(), "the fault never ran"
        with self._lock:
            samples = sorted(self.sensor, key=lambda m: m.step)
        return result, samples, wall

    def log_events(self, name: str) -> list[dict[str, object]]:
        return read_events(self.run_dir / f"{name}.log")


def _stopped(pid: int) -> bool:
    """Whether the process is stopped (SIGSTOP: state T in /proc)."""
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return False
    return stat.rsplit(")", 1)[1].split()[0] in ("T", "t")


def problems(sys_: System) -> list[str]:
    """What is not clean about a running fault system (empty: clean)."""
    out = []
    for name in SERVICES:
        proc = sys_.proc(name)
        if proc.poll() is not None:
            out.append(f"{name} exited ({proc.returncode})")
        elif _stopped(proc.pid):
            out.append(f"{name} is stopped")
    if sys_.launch.procs["router"].poll() is not None:
        out.append("the router exited")
    if not out:
        try:
            wait_alive(sys_.session, sys_.keys, list(SERVICES), timeout_s=60.0)
        except Exception as exc:  # any failure means: not clean
            out.append(f"not every service alive: {exc}")
    if sys_.last_fault is not None:
        out.append(f"the last throw had a fault: {sys_.last_fault}")
    return out


def start(tmp_path_factory: pytest.TempPathFactory) -> System:
    """Router and the five services in lockstep, plus a client session, all alive."""
    run_dir = tmp_path_factory.mktemp("faults")
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    launch = start_system(run_dir, spec(endpoint), SERVICES)
    keys = Keys(ROBOT)
    try:
        session = zenoh.open(build_config(ZenohArgs(mode="client", connect=(endpoint,))))
        sys_ = System(launch, endpoint, session, keys, run_dir)
        sys_.subs = [session.declare_subscriber(keys.sim_joint_sensor, sys_.on_sensor),
                     session.declare_subscriber(keys.truth, sys_.on_truth),
                     session.declare_subscriber(keys.controller_status, sys_.on_status),
                     session.declare_subscriber(keys.health("sim"), sys_.on_health)]
        wait_alive(session, keys, list(SERVICES), timeout_s=120.0)
    except BaseException:
        launch.stop()
        raise
    return sys_


def stop(sys_: System) -> None:
    """The client session and every process."""
    try:
        for s in sys_.subs:
            s.undeclare()
        sys_.session.close()
    finally:
        sys_.launch.stop()


@pytest.fixture(scope="module")
def systems(tmp_path_factory: pytest.TempPathFactory) -> Iterator[list[System]]:
    """The module's current system (a list of at most one), stopped at the end."""
    held: list[System] = []
    yield held
    for s in held:
        stop(s)


@pytest.fixture()
def system(systems: list[System], tmp_path_factory: pytest.TempPathFactory) -> System:
    """A clean system: the module's, verified, or a fresh one in its place."""
    if systems:
        wrong = problems(systems[0])
        if not wrong:
            return systems[0]
        print(f"fault system not clean ({'; '.join(wrong)}): starting a fresh one")
        stop(systems.pop())
    systems.append(start(tmp_path_factory))
    return systems[0]


def check_defined_stop(result: ThrowResult, samples: list[JointState]) -> None:
    """No limit crossed, every acceleration within its limit, at rest at the end."""
    assert result.joint_limit_violations == 0
    assert len(samples) > 100
    steps = np.array([m.step for m in samples])
    q = np.array([m.q for m in samples])
    qd = np.array([m.qd for m in samples])
    assert np.all(q >= KIN.q_min - 1e-9) and np.all(q <= KIN.q_max + 1e-9)
    consecutive = np.diff(steps) == 1
    qdd = np.abs(np.diff(qd, axis=0))[consecutive] / DT
    worst = np.max(qdd / KIN.qdd_max)
    assert worst <= 1.0 + 1e-6, f"acceleration {worst:.3f} x the limit"
    # the last sample is the state one period before the simulator saw the robot at rest
    assert np.all(np.abs(qd[-1]) <= KIN.qdd_max * DT + 1e-3), f"still moving: {qd[-1]}"


def check_caught(system: System) -> None:
    """The next throw, with every service back, is caught as usual."""
    result, samples, wall = system.throw(CATCH_SEED)
    print(f"recovery throw: {result.outcome} in {wall:.1f} s")
    assert result.outcome in ("caught", "intercepted"), result
    assert result.fault is None
    check_defined_stop(result, samples)


def lost_logged(system: System, name: str) -> dict[str, object]:
    events = [e for e in system.log_events("sim")
              if e.get("msg") == "lockstep participant lost" and e.get("participant") == name]
    assert events, f"the simulator's log does not name {name} as lost"
    return events[-1]


@pytest.mark.slow
@pytest.mark.realtime
@pytest.mark.parametrize("name", ["vision", "estimator", "controller", "bridge"])
def test_service_killed_mid_throw(system: System, name: str) -> None:
    """A service killed mid-throw is lost; the robot stops; restarted, it catches again.

    Killed after the release, the service is declared lost, the throw ends judged with the
    fault named, the robot stops within its acceleration limits; restarted (at once, or once
    the throw is over), it rejoins at the next throw, which is caught.
    """
    n_lost = len([e for e in system.log_events("sim")
                  if e.get("msg") == "lockstep participant lost"])

    def kill() -> None:
        os.kill(system.pid(name), signal.SIGKILL)
        if RESTART_AT_ONCE[name]:
            system.restart(name)

    result, samples, wall = system.throw(FAULT_SEED, kill, FAULT_AFTER[name])
    print(f"{name} killed: {result.outcome} in {wall:.1f} s, controller phases "
          f"{sorted(system.phases)}, fault: {result.fault}")
    assert result.fault is not None and repr(name) in result.fault
    # the simulator reports its health once a second while the participant stays lost (until
    # the next throw): wait for that report, it may come after the result
    assert system.wait_degraded(name), system.degraded
    check_defined_stop(result, samples)
    event = lost_logged(system, name)
    assert "no acknowledgement" in str(event["cause"])
    if not RESTART_AT_ONCE[name]:
        assert "gone" in str(event["state"])
    assert len([e for e in system.log_events("sim")
                if e.get("msg") == "lockstep participant lost"]) == n_lost + 1
    if name == "bridge":  # nothing commands the simulated servos: their watchdog stops them
        assert "servo watchdog" in result.fault
    if not RESTART_AT_ONCE[name]:
        system.wait_gone(name)
        system.restart(name)
    wait_alive(system.session, system.keys, [name], timeout_s=60.0)
    check_caught(system)


@pytest.mark.slow
@pytest.mark.realtime
def test_frozen_publisher_then_short_cut(system: System) -> None:
    """A frozen publisher is lost and the robot stops; a short link cut changes nothing.

    Vision frozen (SIGSTOP: alive, silent, like a link cut) longer than the simulator's
    timeout is lost (its liveliness token still present) and the controller stops on stale
    measurements; continued (SIGCONT), it rejoins at the next throw, which is caught although the
    estimator's link is cut (SIGSTOP) for 0.5 s meanwhile: shorter than the timeout, a cut
    only pauses lockstep.
    """

    def stopped(name: str, stop_s: float) -> Callable[[], None]:
        def run() -> None:
            pid = system.pid(name)
            os.kill(pid, signal.SIGSTOP)
            time.sleep(stop_s)  # the fault itself lasts this long (not a synchronisation)
            os.kill(pid, signal.SIGCONT)

        return run

    result, samples, wall = system.throw(FAULT_SEED, stopped("vision", FREEZE_S))
    print(f"vision frozen {FREEZE_S} s: {result.outcome} in {wall:.1f} s, controller phases "
          f"{sorted(system.phases)}, fault: {result.fault}")
    assert result.fault is not None and "'vision'" in result.fault
    assert "stopped" in system.phases  # the controller's own stop on stale measurements
    check_defined_stop(result, samples)
    assert "present" in str(lost_logged(system, "vision")["state"])
    result, samples, wall = system.throw(CATCH_SEED, stopped("estimator", CUT_S))
    print(f"estimator cut {CUT_S} s: {result.outcome} in {wall:.1f} s")
    assert result.outcome in ("caught", "intercepted"), result
    assert result.fault is None
    check_defined_stop(result, samples)


def test_servo_watchdog_stops_at_the_acceleration_limits() -> None:
    """Without fresh references the simulated servos decelerate every joint at its limit.

    (In process, no Zenoh.) After ``servo_watchdog_periods`` control periods without a
    reference the joints slow down at exactly their acceleration limits and come to rest;
    a fresh reference hands control back to the servo.
    """
    from schemas.robot import JointCommand
    from sim_service.config import SimConfig
    from sim_service.driver import SimDriver
    from sim_service.throws import ThrowGenerator

    d = SimDriver(SimConfig(), Keys(ROBOT), WorldConfig())
    d.core.render_enabled = False
    try:
        d.begin(ThrowGenerator(world=WorldConfig()).sample(CATCH_SEED))
        q = KIN.home_q.copy()
        qd = 0.5 * KIN.qd_max * np.array([1, -1, 1, -1, 1, -1, 1])
        for k in range(100):  # a steady motion, fresh references every period
            d.on_message(d.keys.sim_joint_ref, JointCommand(
                seq=k, source="bridge", stamp=d.core.time, step=k, q_ref=tuple(q + qd * k * DT),
                qd_ref=tuple(qd)), None)
            d.advance()
        speeds = [d.core.joint_state()[1]]
        for _ in range(200):  # the bridge falls silent
            d.advance()
            speeds.append(d.core.joint_state()[1])
        v = np.array(speeds)
        qdd = np.abs(np.diff(v, axis=0)) / DT
        assert d.servo_braking and d.servo_watchdog_stops == 1
        assert np.all(qdd <= KIN.qdd_max * (1 + 1e-9))
        braking = qdd[d.servo_watchdog_periods + 1:]
        moving = np.abs(v[d.servo_watchdog_periods + 2:]) > 0
        assert np.allclose(braking[moving], np.broadcast_to(KIN.qdd_max, braking.shape)[moving])
        assert np.all(v[-1] == 0.0) and d.at_rest()
        assert d.core.limit_violation() is False
        d.on_message(d.keys.sim_joint_ref, JointCommand(
            seq=1000, source="bridge", stamp=d.core.time, step=1000,
            q_ref=tuple(d.core.joint_state()[0]), qd_ref=(0.0,) * 7), None)
        d.advance()
        assert not d.servo_braking
    finally:
        d.core.close()  # the renderer's GL context, not left to the garbage collector
