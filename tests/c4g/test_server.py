"""The pure C4G session: handshake paths, sequence echo, targets, drive-off and 508."""

from __future__ import annotations

import struct
from dataclasses import replace

import numpy as np
import pytest

from robot_bridge.c4g.config import C4gConfig
from robot_bridge.c4g.packets import (
    EXIT_FROM_OPEN,
    HandshakeError,
    InitPacketError,
    Mode,
    PacketLengthError,
    PcPacket,
)
from robot_bridge.c4g.server import C4gSession, Phase
from tests.c4g.fakes import DT, INIT, Q0, cycle_bytes, modes, running_session, sync_bytes, targets


def _seq(reply: bytes) -> int:
    return int(struct.unpack_from("<i", reply)[0])


def test_restart_handshake():
    """9 syncs echoed at 732 bytes (seq + 1), init seq 10 echoed at 1200, 2 syncs, running."""
    s = C4gSession()
    for seq in range(1, 10):
        assert s.phase is Phase.SYNC
        r = s.handle(sync_bytes(seq), 0.0)
        assert len(r) == 732 and _seq(r) == seq + 1
        assert r[4:264] == sync_bytes(seq)[4:]
    assert s.phase is Phase.INIT
    r = s.handle(INIT.pack(), 0.0)
    assert len(r) == 1200 and _seq(r) == 11 and r[4:] == INIT.pack()[4:]
    assert s.phase is Phase.POST_SYNC
    for seq in (11, 12):
        assert len(s.handle(sync_bytes(seq), 0.0)) == 732
    assert s.phase is Phase.RUNNING
    assert s.setup is not None and s.setup.index == (6, 0, 1, 2, 3, 4, 5)
    r = s.handle(cycle_bytes(13), 0.0)
    assert len(r) == 264 and _seq(r) == 14


def test_client_restart_init_directly():
    """After a client restart the init packet comes first and is accepted."""
    s = C4gSession()
    assert len(s.handle(INIT.pack(), 0.0)) == 1200
    for seq in (11, 12):
        s.handle(sync_bytes(seq), 0.0)
    assert s.phase is Phase.RUNNING


def test_mode_506_while_running_restarts_at_init():
    """A 506 packet is echoed in mode 506; the init then comes directly; faults clear."""
    s = running_session()
    s.handle(cycle_bytes(13)[:-36], 0.0)  # wrong length: fault
    assert s.faulted
    r = s.handle(cycle_bytes(14, mode=Mode.CLIENT_RESTART), 0.0)
    assert set(modes(r)) == {506} and _seq(r) == 15
    assert s.phase is Phase.INIT
    s.handle(INIT.pack(), 0.0)
    s.handle(sync_bytes(11), 0.0)
    s.handle(sync_bytes(12), 0.0)
    assert s.phase is Phase.RUNNING and not s.faulted


@pytest.mark.parametrize("seq", [9, 11, 0])
def test_init_seq_not_10_is_error(seq):
    """An init packet whose sequence number is not 10 raises; the handshake restarts."""
    s = C4gSession()
    for k in range(1, 10):
        s.handle(sync_bytes(k), 0.0)
    with pytest.raises(HandshakeError):
        s.handle(INIT.with_seq(seq).pack(), 0.0)
    assert s.phase is Phase.SYNC and s.counters["handshake_errors"] == 1


def test_init_too_early_is_error():
    """An init packet after only some of the 9 sync packets is a handshake error."""
    s = C4gSession()
    s.handle(sync_bytes(1), 0.0)
    with pytest.raises(HandshakeError):
        s.handle(INIT.pack(), 0.0)


def test_init_wrong_length_and_wrong_sample_time():
    """In the init phase a short packet and a sampleTime other than configured raise."""
    s = C4gSession()
    for k in range(1, 10):
        s.handle(sync_bytes(k), 0.0)
    with pytest.raises(PacketLengthError):
        s.handle(INIT.pack()[:-4], 0.0)
    s = C4gSession(C4gConfig(sample_time_ms=4))
    with pytest.raises(InitPacketError):
        s.handle(INIT.pack(), 0.0)


def test_init_missing_joint_is_error():
    """An axis map without the track (logical axis 7) is refused."""
    amap = list(INIT.axis_map)
    row = list(amap[0])
    row[6] = 0xFF
    amap[0] = tuple(row)
    bad = replace(INIT, axis_map=tuple(amap), n_axes_open=6)
    with pytest.raises(InitPacketError):
        C4gSession().handle(bad.pack(), 0.0)


def test_sequence_echo_wraps():
    """The answer to seq 0x7FFF carries 1, and the C4G's wrap to 1 is no missed cycle."""
    s = running_session()
    assert _seq(s.handle(cycle_bytes(0x7FFE), 0.0)) == 0x7FFF
    assert _seq(s.handle(cycle_bytes(0x7FFF), DT)) == 1
    assert _seq(s.handle(cycle_bytes(1), 2 * DT)) == 2
    assert s.counters["faults"] == 0


def test_holds_then_tracks_reference_in_received_mode():
    """Before a reference the joints hold; after, mode-4 targets are the reference."""
    s = running_session()
    r = s.handle(cycle_bytes(13), 0.0)
    assert set(modes(r)) == {4}
    np.testing.assert_allclose(targets(r), Q0, atol=1e-5)
    ref = Q0 + 0.01
    s.set_reference(ref, np.zeros(7))
    r = s.handle(cycle_bytes(14), DT)
    np.testing.assert_allclose(targets(r), ref, atol=1e-5)
    assert s.last_cycle is not None
    np.testing.assert_allclose(s.last_cycle.q, Q0, atol=1e-5)


def test_mode_echo_monitor_and_debug():
    """Monitor mode is answered in mode 0 without targets; mode 10 echoes the axis floats."""
    s = running_session()
    r = s.handle(cycle_bytes(13, mode=Mode.MONITOR), 0.0)
    assert set(modes(r)) == {0}
    assert all(a.targetPosition == 0.0 for a in PcPacket.unpack(r, 7).axes)
    raw = cycle_bytes(14, mode=Mode.MONITOR_DEBUG)
    r = s.handle(raw, DT)
    assert set(modes(r)) == {10} and r[16:48] == raw[16:48]


def test_pc_requested_mode_and_exit():
    """A mode requested by the PC overrides the received one; exit sets status byte 1."""
    s = running_session()
    s.request_mode(Mode.ACTIVE_FREEZING)
    s.request_exit()
    r = s.handle(cycle_bytes(13), 0.0)
    assert set(modes(r)) == {500}
    assert PcPacket.unpack(r, 7).header.status == (EXIT_FROM_OPEN, 0, 0, 0)


def test_wrong_length_cycle_drives_off():
    """A cycle packet of the wrong length is answered 505 on every axis, and it latches."""
    s = running_session()
    s.handle(cycle_bytes(13), 0.0)
    r = s.handle(cycle_bytes(14)[:-1], DT)
    assert len(r) == 264 and set(modes(r)) == {505} and _seq(r) == 15
    assert s.counters["wrong_length"] == 1 and s.fault == "wrong_length"
    s.set_reference(Q0, np.zeros(7))
    assert set(modes(s.handle(cycle_bytes(15), 2 * DT))) == {505}
    s.clear_fault()
    assert set(modes(s.handle(cycle_bytes(16), 3 * DT))) == {4}


def test_missing_reference_drives_off():
    """Once references flow, a cycle with no new reference is a fault: 505."""
    s = running_session()
    s.set_reference(Q0, np.zeros(7))
    assert set(modes(s.handle(cycle_bytes(13), 0.0))) == {4}
    r = s.handle(cycle_bytes(14), DT)
    assert set(modes(r)) == {505} and s.counters["no_reference"] == 1


def test_missed_and_late_cycles_drive_off():
    """A gap in the C4G's sequence numbers, or a late packet, is counted and drives off."""
    s = running_session()
    s.handle(cycle_bytes(13), 0.0)
    assert set(modes(s.handle(cycle_bytes(15), DT))) == {505}
    assert s.counters["missed_cycle"] == 1
    s = running_session(C4gSession(C4gConfig(late_cycle_ms=4.0)))
    s.handle(cycle_bytes(13), 0.0)
    s.handle(cycle_bytes(14), 0.003)
    assert not s.faulted
    assert set(modes(s.handle(cycle_bytes(15), 0.008))) == {505}
    assert s.counters["late_cycle"] == 1 and s.last_cycle is not None
    assert s.last_cycle.fault == "late_cycle"


@pytest.mark.parametrize("bad", [np.full(7, np.nan), np.zeros(6)])
def test_bad_reference_drives_off(bad):
    """A reference that is not 7 finite values latches a drive-off."""
    s = running_session()
    s.set_reference(bad, np.zeros(len(bad)))
    assert set(modes(s.handle(cycle_bytes(13), 0.0))) == {505}
    assert s.fault == "bad_reference"


def test_following_error_sends_508():
    """|actual - last target| above the init packet's bound gives 508 on every axis."""
    s = running_session()
    s.set_reference(Q0, np.zeros(7))
    s.handle(cycle_bytes(13), 0.0)
    s.set_reference(Q0, np.zeros(7))
    off = Q0.copy()
    off[2] += 0.9 * 0.15  # below the bound of j2
    assert set(modes(s.handle(cycle_bytes(14, q=off), DT))) == {4}
    s.set_reference(Q0, np.zeros(7))
    off[2] = Q0[2] + 1.2 * 0.15
    r = s.handle(cycle_bytes(15, q=off), 2 * DT)
    assert set(modes(r)) == {508} and s.counters["following_error"] == 1


def test_following_error_ignored_with_drives_off_or_monitor():
    """No 508 while the arm's status is not DRIVE_ON or the axes are in monitor mode."""
    s = running_session()
    s.set_reference(Q0, np.zeros(7))
    s.handle(cycle_bytes(13), 0.0)
    far = Q0 + 1.0
    s.set_reference(Q0, np.zeros(7))
    assert set(modes(s.handle(cycle_bytes(14, q=far, status=0), DT))) == {4}
    s.set_reference(Q0, np.zeros(7))
    assert set(modes(s.handle(cycle_bytes(15, q=far, mode=Mode.MONITOR), 2 * DT))) == {0}
    assert not s.faulted


def test_config_following_error_bound():
    """With use_init_following_error off the config's bounds apply."""
    cfg = C4gConfig(use_init_following_error=False, following_error=(0.01,) * 7)
    s = running_session(C4gSession(cfg))
    assert s.setup is not None
    np.testing.assert_allclose(s.setup.following_error, 0.01)
    s2 = running_session()
    assert s2.setup is not None
    np.testing.assert_allclose(s2.setup.following_error, (0.05, 0.15, 0.15, 0.15, 0.2, 0.2, 0.2),
                               rtol=1e-6)


def test_restarted_c4g_is_taken_while_the_old_link_runs():
    """Sync packets from seq 1 while running (a power-cycled C4G): a full new handshake."""
    s = running_session()
    s.handle(cycle_bytes(13), 0.0)
    s.handle(cycle_bytes(13)[:-36], DT)  # a fault on the old link
    assert s.faulted
    running_session(s)  # 9 syncs from seq 1, init, 2 syncs
    assert s.phase is Phase.RUNNING and not s.faulted and s.counters["restarts"] == 1
    r = s.handle(cycle_bytes(13), 0.0)
    assert len(r) == 264 and set(modes(r)) == {Mode.ABS_POSITION}


def test_monitor_mode_wrap_to_1_is_not_a_restart():
    """A C4G running in monitor mode wraps 0x7FFF -> 1: the link goes on."""
    s = running_session()
    s.handle(sync_bytes(0x7FFF), 0.0)
    r = s.handle(sync_bytes(1), DT)
    assert s.phase is Phase.RUNNING and s.counters["restarts"] == 0
    assert len(r) == 264 and _seq(r) == 2


def test_stale_reference_is_counted_even_when_allowed():
    """A cycle answered with the previous cycle's reference is counted (the real-time bench)."""
    s = C4gSession(C4gConfig(require_fresh_reference=False))
    running_session(s)
    s.handle(cycle_bytes(13), 0.0)
    s.set_reference(Q0, np.zeros(7))
    s.handle(cycle_bytes(14), DT)
    s.handle(cycle_bytes(15), 2 * DT)  # no new reference in between
    assert s.counters["stale_reference"] == 1 and not s.faulted
