"""The C4G emulator: its servo model, its faults over UDP, and its lockstep handler."""

from __future__ import annotations

from collections.abc import Iterator

import numpy as np
import pytest

from robot_bridge.c4g.config import C4gConfig, EmulatorConfig
from robot_bridge.c4g.emulator import C4gEmulator, EmulatorHandler, Fault, ServoAxes
from robot_bridge.c4g.packets import C4gError, C4gTimeoutError
from robot_bridge.c4g.server import C4gServer, LinkPhase
from schemas.keys import Keys
from schemas.robot import JointCommand, JointState
from services.handler import M, SeqEmitterBase

Q0 = np.array([0.1, 0.2, 0.3, -1.0, 0.0, -0.5, 0.1])
ECFG = EmulatorConfig(late_delay_s=0.1, reply_timeout_s=0.3)


class ListEmitter(SeqEmitterBase):
    def __init__(self) -> None:
        super().__init__("c4g_emulator")
        self.sent: list[tuple[str, object]] = []

    def emit(self, key, cls: type[M], payload=None, **fields) -> M:
        msg = self.build(key, cls, fields)
        self.sent.append((key, msg))
        return msg


def _server(**kw) -> C4gServer:
    server = C4gServer(C4gConfig(host="127.0.0.1", port=0, **kw))
    server.start()
    return server


@pytest.fixture()
def running() -> Iterator[tuple[C4gServer, C4gEmulator]]:
    server = _server(late_cycle_ms=None)
    emu = C4gEmulator(ECFG, server.address, ServoAxes(Q0))
    emu.handshake()
    for _ in range(3):
        emu.step()
    yield server, emu
    emu.close()
    server.stop()


def test_servo_step_response_respects_limits():
    """The servo settles on a step target without exceeding its velocity limit."""
    axes = ServoAxes(np.zeros(7), wn=80.0, qd_max=np.full(7, 1.0), qdd_max=np.full(7, 50.0))
    axes.command(np.full(7, 0.3), np.zeros(7))
    peak = 0.0
    for _ in range(1000):
        axes.advance(0.002)
        peak = max(peak, float(np.max(np.abs(axes.qd))))
    np.testing.assert_allclose(axes.q, 0.3, atol=1e-4)
    assert peak <= 1.0 + 1e-12


def _modes(emu: C4gEmulator) -> set[int]:
    assert emu.last_reply is not None
    return {a.mode for a in emu.last_reply.axes}


def test_corrupt_packet_gets_no_answer(running):
    """A packet one byte short gets no reply (counted); the emulator drives off on silence."""
    server, emu = running
    emu.inject(Fault.CORRUPT)
    with pytest.raises(C4gTimeoutError):
        emu.step()
    assert server.counters()["dropped_datagrams"] == 1
    assert not server.session.faulted


def test_missing_cycle_is_counted_not_a_fault(running):
    """A dropped cycle (a sequence gap) is counted; nothing public says seq counts by one."""
    server, emu = running
    emu.inject(Fault.MISSING)
    assert emu.step() is None
    emu.step()
    assert _modes(emu) == {4}
    assert server.counters()["seq_gaps"] == 1 and server.counters()["missed_cycle"] == 0


def test_following_error_gets_508(running):
    """A reported position far from the PC's target is answered with 508."""
    server, emu = running
    emu.inject(Fault.FOLLOWING_ERROR, joint=3)
    emu.step()
    assert _modes(emu) == {508} and not emu.drive_on
    assert server.counters()["following_error"] == 1


def test_late_cycle_is_a_fault():
    """A packet held back beyond the late-cycle bound is answered with 505."""
    server = _server(late_cycle_ms=50.0)
    emu = C4gEmulator(ECFG, server.address, ServoAxes(Q0))
    try:
        emu.handshake()
        emu.step()
        emu.inject(Fault.LATE)
        emu.step()
        assert _modes(emu) == {505}
        assert server.counters()["late_cycle"] == 1
    finally:
        emu.close()
        server.stop()


def test_client_restart_path_over_udp(running):
    """After a 506 packet the init comes directly and the link runs again, fault cleared."""
    server, emu = running
    emu.inject(Fault.FOLLOWING_ERROR, joint=3)
    emu.step()
    assert _modes(emu) == {508}
    emu.clear_following_error()
    emu.handshake(client_restart=True)
    assert server.session.phase is LinkPhase.RUNNING
    emu.step()
    assert _modes(emu) == {4} and emu.drive_on


def test_step_before_handshake_is_error():
    """Stepping an unconnected emulator raises."""
    emu = C4gEmulator(ECFG, ("127.0.0.1", 9), ServoAxes(Q0))
    try:
        with pytest.raises(C4gError):
            emu.step()
    finally:
        emu.close()


def test_handler_publishes_answered_targets():
    """The lockstep handler sends the sim's joints and publishes the PC's targets."""
    server = _server(late_cycle_ms=None)
    keys = Keys("test")
    h = EmulatorHandler(ECFG, keys, server.address)
    out = ListEmitter()
    try:
        assert [s.key for s in h.subscriptions()] == [keys.sim_joint_sensor]
        h.on_tick(0, 0.0, 0, out)  # no sample yet: nothing
        assert out.sent == []
        ref = Q0 + 0.002
        for k in range(60):
            h.on_message(keys.sim_joint_sensor, JointState(
                stamp=k * 0.002, seq=k, source="sim", step=k, q=tuple(Q0), qd=(0.0,) * 7), None)
            h.on_tick(k, k * 0.002, 0, out)
            server.set_reference(ref, np.zeros(7))
        assert server.session.phase is LinkPhase.RUNNING
        cmds = [m for key, m in out.sent
                if key == keys.sim_joint_ref and isinstance(m, JointCommand)]
        assert len(cmds) == len(out.sent) == 60
        np.testing.assert_allclose(np.array(cmds[0].q_ref), Q0, atol=1e-5)  # held: no ref yet
        np.testing.assert_allclose(np.array(cmds[-1].q_ref), ref, atol=1e-5)  # ramped there
    finally:
        h.emulator.close()
        server.stop()
