"""End to end over real UDP on loopback: emulator (own joint model) + server + backend."""

from __future__ import annotations

from collections.abc import Iterator

import numpy as np
import pytest

from robot_bridge.backend import JointSample
from robot_bridge.c4g.backend import C4gBackend
from robot_bridge.c4g.config import C4gConfig, EmulatorConfig
from robot_bridge.c4g.emulator import C4gEmulator, ServoAxes
from robot_bridge.c4g.packets import C4gTimeoutError
from robot_bridge.c4g.server import C4gServer, LinkPhase
from schemas.keys import Keys
from schemas.robot import HandCommand
from services.handler import M, SeqEmitterBase

Q0 = np.array([0.1, 0.2, 0.3, -1.0, 0.0, -0.5, 0.1])
DT = 0.002
ECFG = EmulatorConfig()


class ListEmitter(SeqEmitterBase):
    def __init__(self) -> None:
        super().__init__("bridge")
        self.sent: list[tuple[str, object]] = []

    def emit(self, key, cls: type[M], payload=None, **fields) -> M:
        msg = self.build(key, cls, fields)
        self.sent.append((key, msg))
        return msg


@pytest.fixture()
def link() -> Iterator[tuple[C4gServer, C4gEmulator, ServoAxes]]:
    server = C4gServer(C4gConfig(host="127.0.0.1", port=0, late_cycle_ms=None))
    server.start()
    axes = ServoAxes(Q0, wn=ECFG.servo_wn, zeta=ECFG.servo_zeta)
    emu = C4gEmulator(ECFG, server.address, axes)
    yield server, emu, axes
    emu.close()
    server.stop()


def test_ramp_reaches_axes_within_servo_lag(link):
    """A reference ramp sent through the backend is followed with the servo's lag."""
    server, emu, axes = link
    backend = C4gBackend(server)
    emu.handshake()
    assert server.session.phase is LinkPhase.RUNNING
    v = np.array([0.2, 0.5, -0.4, 0.6, 0.8, -0.7, 1.0])  # [m/s, rad/s]
    out = ListEmitter()
    errs = []
    for k in range(600):
        emu.step()
        sample = backend.wait_for_cycle(k, timeout_s=2.0)
        if k == 0:
            np.testing.assert_allclose(sample.q, Q0, atol=1e-5)
        ramp = Q0 + v * DT * k
        backend.send(out, k, k * DT, ramp, v, None)
        errs.append(np.abs(axes.q - ramp))
    lag = np.abs(v) * (2.0 * ECFG.servo_zeta / ECFG.servo_wn + 2 * DT)  # servo + transport
    assert np.all(np.max(errs[-100:], axis=0) <= lag + 1e-4)
    assert np.all(np.max(errs[-100:], axis=0) >= 0.5 * lag)  # it does lag: targets applied
    latest = backend.latest_sample()
    assert isinstance(latest, JointSample)
    np.testing.assert_allclose(latest.q, axes.q - axes.qd * DT, atol=1e-3)
    c = server.counters()
    assert c["cycles"] == 600 and c["faults"] == 0


def test_before_cycles_and_timeout(link):
    """No sample before the first cycle; waiting for a cycle that never comes times out."""
    server, _emu, _axes = link
    backend = C4gBackend(server)
    assert backend.latest_sample() is None
    assert backend.subscriptions() == []
    with pytest.raises(C4gTimeoutError, match="emulator"):
        backend.wait_for_cycle(5, timeout_s=0.05)


def test_hand_forwarded_with_keys(link):
    """With keys the hand command goes to sim_hand_ref; the reference goes to the server."""
    server, emu, _axes = link
    backend = C4gBackend(server, keys=Keys("test"), first_step=100)
    emu.handshake()
    emu.step()
    backend.wait_for_cycle(100, 2.0)
    out = ListEmitter()
    backend.send(out, 100, 0.2, Q0, np.zeros(7), True)
    assert [(k, type(m)) for k, m in out.sent] == [(Keys("test").sim_hand_ref, HandCommand)]
    reply = emu.step()
    assert reply is not None and {a.mode for a in reply.axes} == {4}
