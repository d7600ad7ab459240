"""The whole system through the C4G backend, in one process (lockstep).

The emulator (backed by the simulator), the bridge's C4G Open server, and the catching chain.
"""

from __future__ import annotations

import itertools
import logging
from collections.abc import Iterator

import numpy as np
import pytest

from ballcatch.inprocess import InProcessBus
from ballcatch.launcher import backend_args, rounds_arg, with_backend
from ballcatch.topology import ROLES
from ballcatch.workers import build_handlers, close_handlers
from robot_bridge.c4g.backend import C4gBackend
from robot_bridge.c4g.config import C4gConfig, EmulatorConfig
from robot_bridge.c4g.emulator import C4gEmulator, EmulatorHandler, Fault, ServoAxes
from robot_bridge.c4g.server import C4gServer, LinkPhase
from robot_bridge.config import BridgeConfig
from robot_bridge.handler import BridgeHandler
from schemas.keys import Keys
from schemas.robot import JointState
from services.handler import M, SeqEmitterBase
from services.robot.kinematics import RobotKinematics
from services.world import WorldConfig
from sim_service.config import SimConfig
from sim_service.driver import SimDriver
from sim_service.throws import ThrowGenerator

CAUGHT_SEED = 3  # caught through both backends (seeds 0 and 3 checked: both caught)
DT = 0.002
Q0 = np.array([0.1, 0.2, 0.3, -1.0, 0.0, -0.5, 0.1])


class _Sink(SeqEmitterBase):
    def emit(self, key, cls: type[M], payload=None, **fields) -> M:
        return self.build(key, cls, fields)


@pytest.fixture()
def system() -> Iterator[tuple[InProcessBus, EmulatorHandler, BridgeHandler]]:
    keys = Keys("smartsix")
    handlers = build_handlers(keys, "best", backend="c4g",
                              bridge_cfg=BridgeConfig(cycle_timeout_s=0.05))
    bus = InProcessBus(SimDriver(SimConfig(), keys, WorldConfig()), handlers)
    emu, bridge = handlers[0], handlers[1]
    assert isinstance(emu, EmulatorHandler) and isinstance(bridge, BridgeHandler)
    yield bus, emu, bridge
    close_handlers(handlers)


@pytest.mark.slow
def test_throw_caught_through_c4g(system):
    """A throw the MuJoCo backend catches is caught through C4G Open, within joint limits."""
    bus, emu, bridge = system
    r = bus.run_episode(ThrowGenerator(world=WorldConfig()).sample(CAUGHT_SEED))
    assert r.outcome in ("caught", "intercepted")
    assert r.joint_limit_violations == 0
    assert isinstance(bridge.backend, C4gBackend)
    c = bridge.backend.counters()
    assert c["cycles"] > 300 and c["faults"] == 0 and c["missed_cycles"] == 0
    assert emu.emulator.drive_on and bridge.link_faults == 0


@pytest.mark.slow
def test_missing_cycle_drives_off_then_next_throw_works(system, caplog):
    """A C4G cycle missing during a throw drives off, stops the robot, and recovers.

    The bridge's bounded wait runs out (counted, logged with its cause), the link drives
    off (505), the bridge's reference and the robot's joints stop within the acceleration
    limits; the next throw opens the link again (client-restart handshake) and is caught.
    """
    bus, emu, bridge = system
    backend = bridge.backend
    assert isinstance(backend, C4gBackend)
    keys = bus.driver.keys
    spec = ThrowGenerator(world=WorldConfig()).sample(CAUGHT_SEED)
    fault_step = bus.driver.step + int((spec.windup_s + 0.3) / DT)  # mid-flight
    sensor: dict[int, np.ndarray] = {}
    modes: dict[int, str] = {}

    def tap(key, msg, payload):
        if key == keys.sim_joint_sensor and isinstance(msg, JointState):
            sensor[msg.step] = np.array(msg.qd)
            if msg.step == fault_step:
                emu.emulator.inject(Fault.MISSING)
        elif key == keys.joint_state and isinstance(msg, JointState):
            modes[msg.step] = msg.mode

    bus.taps.append(tap)
    with caplog.at_level(logging.WARNING, logger="bridge"):
        first = bus.run_episode(spec)
    assert first.joint_limit_violations == 0
    # counted, latched as drive-off, logged with its cause
    assert backend.missed_cycles == 1
    assert backend.fault() == "late_cycle"
    c = backend.counters()
    assert c["late_cycle"] == 1 and c["seq_gaps"] == 1  # the deadline; the gap is counted
    assert emu.emulator.last_reply is not None
    assert {a.mode for a in emu.emulator.last_reply.axes} == {505}
    assert not emu.emulator.drive_on
    assert [e["cause"] for e in bridge.events] == ["late_cycle"]
    assert bridge.events[0]["step"] == fault_step
    assert any("robot link fault" in r.getMessage() and getattr(r, "fields", {}).get("cause")
               == "late_cycle" for r in caplog.records)
    # no joint state for the missing cycle; running before, stopping then stopped after
    assert fault_step not in modes and modes[fault_step - 1] == "running"
    after = [modes[k] for k in sorted(modes) if k > fault_step]
    assert after[0] == "stopping" and after[-1] == "stopped"
    assert set(after) <= {"stopping", "stopped"}
    assert bridge.core.counters.link_stops == 1
    # the robot was moving and decelerated to rest within its acceleration limits
    kin = RobotKinematics()
    steps = sorted(k for k in sensor if k >= fault_step)
    assert np.max(np.abs(sensor[fault_step])) > 0.05
    for a, b in itertools.pairwise(steps):
        assert np.all(np.abs(sensor[b] - sensor[a]) <= kin.qdd_max * DT * (1 + 1e-6) + 1e-9)
    np.testing.assert_allclose(sensor[steps[-1]], 0.0, atol=1e-3)

    # the next throw: new handshake (client restart), link running, caught again
    bus.taps.remove(tap)
    second = bus.run_episode(spec)
    assert emu.handshakes == 2 and emu.emulator.drive_on
    assert backend.fault() is None and backend.server.session.phase is LinkPhase.RUNNING
    assert second.outcome in ("caught", "intercepted")
    assert second.joint_limit_violations == 0
    assert backend.missed_cycles == 1 and len(bridge.events) == 1


def test_late_cycle_resynchronises_the_steps():
    """A cycle that comes after the bridge's deadline is counted as its own step's.

    The next step waits for, and stamps, its own packet; a new handshake clears the fault.
    """
    server = C4gServer(C4gConfig(host="127.0.0.1", port=0, late_cycle_ms=None))
    server.start()
    emu = C4gEmulator(EmulatorConfig(), server.address, ServoAxes(Q0))
    backend = C4gBackend(server, cycle_timeout_s=0.02)
    out = _Sink("bridge")
    try:
        emu.handshake()
        emu.step()
        assert backend.begin_cycle(0, 0.0, lockstep=True)
        backend.send(out, 0, 0.0, Q0, np.zeros(7), None)
        assert not backend.begin_cycle(1, DT, lockstep=True)  # not sent yet: deadline
        assert backend.fault() == "late_cycle" and backend.missed_cycles == 1
        emu.step()  # the late packet of step 1: answered with drive-off
        assert {a.mode for a in emu.last_reply.axes} == {505} and not emu.drive_on
        backend.send(out, 1, DT, Q0, np.zeros(7), None)
        emu.step()  # step 2
        assert backend.begin_cycle(2, 2 * DT, lockstep=True)
        sample = backend.latest_sample()
        cycle, _ = server.latest()
        assert sample is not None and cycle is not None
        assert cycle.index == 2 and sample.t == 2 * DT
        np.testing.assert_allclose(sample.q, cycle.q)
        emu.handshake(client_restart=True)
        assert backend.fault() is None
        emu.step()
        assert backend.begin_cycle(3, 3 * DT, lockstep=True)
        assert {a.mode for a in emu.last_reply.axes} == {4} and emu.drive_on
    finally:
        emu.close()
        server.stop()


def test_launcher_wiring_for_c4g():
    """--backend c4g adds the emulator to round 0 before the bridge, with one UDP port."""
    services = with_backend(list(ROLES["all"]), "c4g")
    assert services.index("c4g_emulator") == services.index("sim") + 1
    assert rounds_arg(services).split("|")[0] == "c4g_emulator,bridge,vision,estimator"
    assert rounds_arg(with_backend(list(ROLES["all"]), "mujoco")).split("|")[0] == \
        "bridge,vision,estimator"
    assert "--set" in backend_args("bridge", "c4g", 5555)
    assert "c4g.port=5555" in backend_args("bridge", "c4g", 5555)
    assert "server_port=5555" in backend_args("c4g_emulator", "c4g", 5555)
    assert backend_args("vision", "c4g", 5555) == []
    assert backend_args("bridge", "mujoco", None) == []


def test_service_factories_build_the_c4g_pair():
    """The service factories build the C4G pair.

    ``python -m robot_bridge`` with backend=c4g starts the server (lockstep: no wall-clock
    late check); ``python -m robot_bridge.c4g`` builds the emulator on its port.
    """
    from robot_bridge import service as bridge_service
    from robot_bridge.__main__ import make as make_bridge
    from robot_bridge.c4g import service as emulator_service
    from robot_bridge.c4g.__main__ import make as make_emulator
    from services.process import base_parser

    keys = Keys("test")
    # the flags as each `python -m` parses them (services.process.service_main)
    ns = base_parser(bridge_service.NAME).parse_args(
        ["--set", "backend=c4g", "--set", "c4g.host=127.0.0.1", "--set", "c4g.port=0"])
    bridge = make_bridge(ns, keys)
    assert isinstance(bridge, BridgeHandler) and isinstance(bridge.backend, C4gBackend)
    try:
        server = bridge.backend.server
        assert server.cfg.late_cycle_ms is None
        port = server.address[1]
        ens = base_parser(emulator_service.NAME).parse_args(["--set", f"server_port={port}"])
        emu = make_emulator(ens, keys)
        assert isinstance(emu, EmulatorHandler) and emu.rounds == (0,)
        emu.close()
    finally:
        bridge.close()
