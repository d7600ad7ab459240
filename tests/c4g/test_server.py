"""The pure C4G session against packets written from the public layout (tests/c4g/peer.py).

Handshake paths (full, client restart, init first, a new handshake mid-way, syncs in any
mode), what is and is not checked (init seq 10, lengths, the reply's own seq; any cycle
seq progression), safe re-entry at the measured pose, the slew gate, and faults: a bad
sample from the wire, late cycles, missing or bad references, following error, drive-on.
"""

from __future__ import annotations

import math
import struct

import numpy as np
import pytest

from robot_bridge.c4g.config import C4gConfig
from robot_bridge.c4g.packets import C4gError, HandshakeError, InitPacketError, PacketLengthError
from robot_bridge.c4g.server import C4gSession, LinkPhase, default_limits
from tests.c4g import peer
from tests.c4g.fakes import (
    DT,
    INIT_BYTES,
    Q0,
    cycle_bytes,
    modes,
    reply_of,
    running_session,
    sync_bytes,
    targets,
)

LIM = default_limits()
STEP_MAX = LIM.qd_max * DT * (1 + 1e-6) + 1e-6  # [m, rad] per cycle, float32 slack
ABS = peer.MODE_ABS


def _seq(reply: bytes | None) -> int:
    if reply is None:
        raise AssertionError("no answer")
    return int(struct.unpack_from("<i", reply)[0])


def _run(s: C4gSession, n: int, q: np.ndarray, seq0: int, t0: float = 0.0,
         ref: np.ndarray | None = None) -> list[np.ndarray]:
    """``n`` cycles of a robot that follows the targets exactly; returns the targets."""
    out = []
    for k in range(n):
        if ref is not None:
            s.set_reference(ref, np.zeros(7))
        r = s.handle(cycle_bytes(seq0 + k, q), t0 + k * DT)
        q = targets(r)
        out.append(q)
    return out


# ----------------------------------------------------------------- handshake
def test_full_handshake_from_the_public_layout():
    """9 syncs echoed at 732 bytes, init seq 10 echoed as received, 2 syncs, then cycles.

    The session reads the peer's own axis map, TxRate and calibration from the offset
    table: the first cycle's measured joints are the peer's.
    """
    s = C4gSession()
    for seq in range(1, 10):
        assert s.phase is LinkPhase.SYNC
        r = s.handle(sync_bytes(seq), 0.0)
        assert r is not None and len(r) == 732 and _seq(r) == seq + 1
        assert r[4:264] == sync_bytes(seq)[4:] and r[264:] == bytes(732 - 264)
    r = s.handle(INIT_BYTES, 0.0)
    assert r is not None and len(r) == 1200 and _seq(r) == 11 and r[4:] == INIT_BYTES[4:]
    for seq in (11, 12):
        r = s.handle(sync_bytes(seq), 0.0)
        assert r is not None and len(r) == 732
    assert s.phase is LinkPhase.RUNNING
    assert s.setup is not None and s.setup.index == peer.SLOT
    assert s.init is not None and s.init.version == (4, 2, 17)
    np.testing.assert_allclose(s.setup.scales.tx_rate, peer.TX, rtol=1e-6)
    np.testing.assert_allclose(s.setup.following_error, peer.FOLLOW_SI, rtol=1e-5)
    r = s.handle(cycle_bytes(13), 0.0)
    assert r is not None and len(r) == 264 and _seq(r) == 14
    assert s.last_cycle is not None
    np.testing.assert_allclose(s.last_cycle.q, Q0, atol=1e-5)
    np.testing.assert_allclose(targets(r), Q0, atol=1e-5)  # held where it stands


@pytest.mark.parametrize("sync_mode", [peer.MODE_MONITOR, ABS, 1, 505])
def test_syncs_in_any_mode(sync_mode):
    """Sync packets may carry any mode: they are answered at 732 bytes all the same."""
    s = C4gSession()
    for seq in range(1, 10):
        assert len(s.handle(sync_bytes(seq, mode=sync_mode), 0.0) or b"") == 732
    s.handle(INIT_BYTES, 0.0)
    for seq in (11, 12):
        assert len(s.handle(sync_bytes(seq, mode=sync_mode), 0.0) or b"") == 732
    assert s.phase is LinkPhase.RUNNING
    assert len(s.handle(cycle_bytes(13), 0.0) or b"") == 264


def test_client_restart_then_cycles_directly():
    """506 on every axis is echoed; the init comes directly; the cycles follow at once."""
    s = running_session()
    s.handle(cycle_bytes(13), 0.0)
    r = s.handle(cycle_bytes(14, mode=peer.MODE_RESTART), DT)
    assert r is not None and len(r) == 264 and _seq(r) == 15
    assert modes(r) == {506} and s.phase is LinkPhase.INIT
    assert len(s.handle(INIT_BYTES, 2 * DT) or b"") == 1200
    assert s.phase is LinkPhase.RUNNING
    for seq in (11, 12, 13):  # answered as cycles, not as syncs
        r = s.handle(cycle_bytes(seq), 3 * DT)
        assert r is not None and len(r) == 264 and modes(r) == {ABS}


def test_init_as_first_packet_is_the_client_restart_path():
    """A PC started while the C4G re-enters open mode: the init first, then cycles."""
    s = C4gSession()
    assert len(s.handle(INIT_BYTES, 0.0) or b"") == 1200
    r = s.handle(cycle_bytes(11), 0.0)
    assert s.phase is LinkPhase.RUNNING and r is not None and len(r) == 264


@pytest.mark.parametrize("seq", [9, 11, 0, -1])
def test_init_seq_not_10_is_error(seq):
    """An init packet whose sequence number is not 10 gets no answer and is counted."""
    s = C4gSession()
    for k in range(1, 10):
        s.handle(sync_bytes(k), 0.0)
    with pytest.raises(HandshakeError, match="sequence number"):
        s.handle(peer.init_packet(seq=seq), 0.0)
    assert s.counters["handshake_errors"] == 1
    s2 = running_session()
    with pytest.raises(HandshakeError):  # nor while running: the link goes on
        s2.handle(peer.init_packet(seq=seq), 0.0)
    assert s2.phase is LinkPhase.RUNNING


def test_a_new_handshake_starts_its_counts_afresh():
    """Seq 1 in the middle of a handshake (the C4G restarted again): count from there."""
    s = C4gSession()
    for k in range(1, 6):
        s.handle(sync_bytes(k), 0.0)
    running_session(s)  # seq 1..9 again, init, 2 syncs
    assert s.phase is LinkPhase.RUNNING and s.counters["handshake_errors"] == 0


def test_init_missing_joint_is_error():
    """An init whose axis map leaves the track (logical axis 7) out is refused, named."""
    raw = bytearray(INIT_BYTES)
    struct.pack_into("<i", raw, 228 + 4 * 6, 0xFF)
    with pytest.raises(InitPacketError, match="track"):
        C4gSession().handle(bytes(raw), 0.0)


def test_sample_time_of_the_init_sets_the_watchdog_and_the_gate():
    """SampleTime 4 ms: the 4 ms late bound (for 2 ms cycles) becomes 8 ms; dt is 4 ms."""
    s = C4gSession(C4gConfig(late_cycle_ms=4.0))
    assert len(s.handle(peer.init_packet(sample_time_ms=4), 0.0) or b"") == 1200
    assert s.setup is not None and s.setup.late_ms == pytest.approx(8.0)
    s.handle(cycle_bytes(11), 0.0)
    s.handle(cycle_bytes(12), 0.007)
    assert not s.faulted
    s.handle(cycle_bytes(13), 0.016)
    assert s.fault == "late_cycle"


# ------------------------------------------------------------- wire checks
def test_any_cycle_sequence_progression_is_accepted():
    """Gaps and jumps of the C4G's seq are counted, never a fault; replies +1.

    A repeat (16, 16) is a duplicate: answered again as the first copy, not a gap.
    """
    s = running_session()
    for k, seq in enumerate([13, 16, 16, 200, 150, 0x7FFF, 1, 2]):
        r = s.handle(cycle_bytes(seq), k * DT)
        assert _seq(r) == (seq + 1 if seq < 0x7FFF else 1)
        assert modes(r) == {ABS}
    assert not s.faulted and s.counters["seq_gaps"] == 4 and s.counters["restarts"] == 0
    assert s.counters["duplicates"] == 1


@pytest.mark.parametrize("size", [0, 3, 11, 263, 265, 300, 12 + 21 * 36, 1199, 1201, 4000])
def test_wrong_size_datagram_gets_no_reply(size):
    """A datagram of no packet's length is dropped and counted; the link runs on."""
    s = running_session()
    s.handle(cycle_bytes(13), 0.0)
    with pytest.raises(PacketLengthError):
        s.handle(bytes([7]) * size, DT)
    assert s.counters["dropped_datagrams"] == 1 and not s.faulted
    assert modes(s.handle(cycle_bytes(14), 2 * DT)) == {ABS}


def test_cycle_of_another_axis_count_gets_no_reply():
    """A 12 + 36 n packet with n other than the init's is not a cycle of this link."""
    s = running_session()
    with pytest.raises(PacketLengthError):
        s.handle(cycle_bytes(13)[:-36], 0.0)
    assert s.phase is LinkPhase.RUNNING and not s.faulted


def _extreme_packets():
    base = cycle_bytes(13)
    floats = [math.nan, math.inf, -math.inf, 3.4e38, -3.4e38, 1e-45, 0.0]
    ints = [-2**31, 2**31 - 1, -1, 0, 3, 505, 506, 508, 0xFF]
    for slot in range(7):
        for v in ints:
            raw = bytearray(base)
            struct.pack_into("<i", raw, 12 + 36 * slot, v)
            yield f"slot{slot}.mode={v}", bytes(raw)
        for f in range(8):
            for v in floats:
                raw = bytearray(base)
                struct.pack_into("<f", raw, 12 + 36 * slot + 4 + 4 * f, v)
                yield f"slot{slot}.float{f}={v}", bytes(raw)
    for v in ints:
        for off in (0, 4, 8):
            raw = bytearray(base)
            struct.pack_into("<i", raw, off, v)
            yield f"header@{off}={v}", bytes(raw)


def test_extreme_values_in_every_field_never_escape():
    """Every field of a cycle at extreme values: a reply or a C4G error, never a crash.

    A value the robot's joints cannot have (a non-finite or out-of-range position or
    velocity, an unknown mode) is a bad sample: 505 on every axis, its field in the
    fault's detail; the sample handed on keeps the last valid pose (finite, in range).
    """
    n_bad = 0
    for name, raw in _extreme_packets():
        s = running_session()
        s.handle(cycle_bytes(12), 0.0)
        try:
            r = s.handle(raw, DT)
        except C4gError:
            continue
        assert r is not None and len(r) in (264, 732), name
        if s.fault == "bad_sample":
            n_bad += 1
            assert modes(r) == {505}, name
            assert s.fault_detail is not None and "slot" in s.fault_detail
        if s.phase is LinkPhase.RUNNING and s.last_cycle is not None:
            q = s.last_cycle.q
            assert np.all(np.isfinite(q)) and np.all(np.isfinite(s.last_cycle.qd)), name
            assert np.all(q >= LIM.q_min - 0.1) and np.all(q <= LIM.q_max + 0.1), name
    assert n_bad > 100  # the joints' positions, velocities and modes at least


def test_bad_sample_latches_then_drive_on_re_enters_at_the_measured_pose():
    """A NaN position: 505 until the arm drives off and on again; then hold where it is."""
    s = running_session()
    s.handle(cycle_bytes(13), 0.0)
    raw = bytearray(cycle_bytes(14))
    struct.pack_into("<f", raw, 12 + 36 * peer.SLOT[3] + 12, math.nan)  # j3 actualPosition
    assert modes(s.handle(bytes(raw), DT)) == {505}
    assert s.fault == "bad_sample" and "j3" in (s.fault_detail or "")
    assert s.counters["bad_sample"] == 1
    moved = Q0 + 0.05
    assert modes(s.handle(cycle_bytes(15, moved), 2 * DT)) == {505}  # still latched
    assert modes(s.handle(cycle_bytes(16, moved, status=0), 3 * DT)) == {505}  # drives off
    r = s.handle(cycle_bytes(17, moved), 4 * DT)  # drive on again
    assert not s.faulted and modes(r) == {ABS}
    np.testing.assert_allclose(targets(r), moved, atol=1e-5)


# ------------------------------------------------------------ safe re-entry
def test_re_handshake_with_the_robot_moved_holds_the_new_pose():
    """A fresh handshake (syncs in mode 4) after J3 moved 20 degrees: no step back.

    The bridge's references for the old link are dropped; the first answer is the measured
    pose; a reference from the old pose that still comes is slewed within the limits.
    """
    s = running_session()
    old = Q0.copy()
    link0 = _run(s, 5, old, 13, ref=old)
    assert s.last_cycle is not None
    stale_link = s.last_cycle.link
    moved = old.copy()
    moved[3] -= 20 * math.pi / 180
    running_session(s, sync_mode=ABS, q=moved)
    assert s.counters["restarts"] == 1
    s.set_reference(old, np.zeros(7), link=stale_link)  # computed before the re-entry
    r = s.handle(cycle_bytes(13, moved), 1.0)
    np.testing.assert_allclose(targets(r), moved, atol=1e-5)
    assert s.counters["stale_link_references"] == 1
    q = moved
    prev = q
    for k in range(200):  # the old pose asked for again, untagged: a ramp at the limits
        s.set_reference(old, np.zeros(7))
        q = targets(s.handle(cycle_bytes(14 + k, q), 1.0 + (k + 1) * DT))
        assert np.all(np.abs(q - prev) <= STEP_MAX), k
        prev = q
    assert link0 and np.abs(q[3] - old[3]) < abs(moved[3] - old[3])


def test_monitor_mode_then_position_mode_engages_where_the_robot_is():
    """Jogged in monitor mode (the command follows), then mode 4: the target is measured."""
    s = running_session()
    s.set_reference(Q0, np.zeros(7))
    s.handle(cycle_bytes(13), 0.0)
    jogged = Q0 + np.array([0.1, 0.3, -0.2, 0.2, 0.5, 0.4, 1.0])
    r = s.handle(cycle_bytes(14, jogged, mode=peer.MODE_MONITOR), DT)
    assert modes(r) == {0}
    r = s.handle(cycle_bytes(15, jogged), 2 * DT)
    np.testing.assert_allclose(targets(r), jogged, atol=1e-5)


@pytest.mark.parametrize("beyond", [0.0, 0.02])
def test_start_at_the_j3_limit_is_never_clipped_in_one_step(beyond):
    """J3 at (or just beyond) its 0 rad limit: held there, then moved within the limits."""
    q0 = Q0.copy()
    q0[3] = LIM.q_max[3] + beyond
    s = running_session(q=q0)
    r = s.handle(cycle_bytes(13, q0), 0.0)
    np.testing.assert_allclose(targets(r), q0, atol=1e-5)
    inside = q0.copy()
    inside[3] = LIM.q_max[3] - 0.05
    tg = _run(s, 100, q0, 14, DT, ref=inside)
    steps = np.abs(np.diff(np.vstack([q0, *tg]), axis=0))
    assert np.all(steps <= STEP_MAX)
    assert tg[-1][3] == pytest.approx(inside[3], abs=1e-5)


def test_reference_step_becomes_a_ramp_within_the_limits():
    """A 0.5 rad step on every joint: per cycle within qd_max dt, rate within qdd_max dt."""
    s = running_session()
    s.handle(cycle_bytes(13), 0.0)
    goal = Q0 + 0.5 * np.array([0.2, 1, 1, -1, 1, 1, 1])
    tg = np.vstack([Q0, *_run(s, 800, Q0, 14, DT, ref=goal)])
    v = np.diff(tg, axis=0) / DT
    assert np.all(np.abs(v) <= LIM.qd_max * (1 + 1e-6) + 1e-3)
    assert np.all(np.abs(np.diff(v, axis=0)) <= LIM.qdd_max * DT * (1 + 1e-3) + 2e-3)
    np.testing.assert_allclose(tg[-1], goal, atol=1e-5)


def test_a_feasible_reference_passes_the_gate_unchanged():
    """A slow sine within the limits is answered exactly (the gate only acts on excess)."""
    s = running_session()
    s.handle(cycle_bytes(13), 0.0)
    q = Q0
    w = 2 * math.pi * 0.5  # [rad/s]
    for k in range(1, 300):  # 1 - cos from rest: 0.1 m/s^2 at most, well within the limits
        ref = Q0 + 0.01 * (1.0 - np.cos(w * k * DT))
        qd = 0.01 * w * np.sin(w * k * DT) * np.ones(7)
        s.set_reference(ref, qd)
        r = s.handle(cycle_bytes(13 + k, q), k * DT)
        np.testing.assert_allclose(targets(r), ref, atol=2e-6)
        q = targets(r)


# ------------------------------------------------------------------ faults
def test_missing_reference_drives_off():
    """Once references flow, a cycle with no new reference is a fault: 505."""
    s = running_session()
    s.handle(cycle_bytes(13), 0.0)
    s.set_reference(Q0, np.zeros(7))
    assert modes(s.handle(cycle_bytes(14), DT)) == {ABS}
    assert modes(s.handle(cycle_bytes(15), 2 * DT)) == {505}
    assert s.counters["no_reference"] == 1


def test_late_cycle_drives_off():
    """A packet later than the bound after the previous one: counted, 505."""
    s = running_session(C4gSession(C4gConfig(late_cycle_ms=4.0)))
    s.handle(cycle_bytes(13), 0.0)
    s.handle(cycle_bytes(14), 0.003)
    assert not s.faulted
    assert modes(s.handle(cycle_bytes(15), 0.008)) == {505}
    assert s.counters["late_cycle"] == 1 and s.last_cycle is not None
    assert s.last_cycle.fault == "late_cycle" and "ms" in (s.fault_detail or "")


def test_check_sequence_makes_a_gap_a_fault():
    """With check_sequence (a C4G known to count by one) a gap is a missed cycle."""
    s = running_session(C4gSession(C4gConfig(check_sequence=True)))
    s.handle(cycle_bytes(13), 0.0)
    assert modes(s.handle(cycle_bytes(15), DT)) == {505}
    assert s.fault == "missed_cycle"


@pytest.mark.parametrize("bad", [np.full(7, np.nan), np.zeros(6), np.full(7, 1e12)])
def test_bad_reference_drives_off(bad):
    """A reference that is not 7 finite values in range latches a drive-off."""
    s = running_session()
    s.handle(cycle_bytes(13), 0.0)
    s.set_reference(bad, np.zeros(len(bad)))
    assert modes(s.handle(cycle_bytes(14), DT)) == {505}
    assert s.fault == "bad_reference"


def test_following_error_sends_508():
    """|actual - last target| above the init packet's bound gives 508 on every axis."""
    s = running_session()
    s.handle(cycle_bytes(13), 0.0)
    off = Q0.copy()
    off[2] += 0.9 * peer.FOLLOW_SI[2]  # below the bound of j2
    s.set_reference(Q0, np.zeros(7))
    assert modes(s.handle(cycle_bytes(14, off), DT)) == {ABS}
    off[2] = Q0[2] + 1.2 * peer.FOLLOW_SI[2]
    s.set_reference(Q0, np.zeros(7))
    r = s.handle(cycle_bytes(15, off), 2 * DT)
    assert modes(r) == {508} and s.counters["following_error"] == 1
    assert "j2" in (s.fault_detail or "")


def test_following_error_ignored_with_drives_off_or_monitor():
    """No 508 while the arm's status is not DRIVE_ON or the axes are in monitor mode."""
    s = running_session()
    s.handle(cycle_bytes(13), 0.0)
    far = Q0 + 0.3
    assert modes(s.handle(cycle_bytes(14, far, status=0), DT)) == {ABS}
    assert modes(s.handle(cycle_bytes(15, far, mode=peer.MODE_MONITOR), 2 * DT)) == {0}
    assert not s.faulted


def test_config_following_error_bound():
    """With use_init_following_error off the config's bounds apply."""
    cfg = C4gConfig(use_init_following_error=False, following_error=(0.01,) * 7)
    s = running_session(C4gSession(cfg))
    assert s.setup is not None
    np.testing.assert_allclose(s.setup.following_error, 0.01)


def test_mode_echo_monitor_and_debug():
    """Monitor mode: mode 0, the measured pose as target; mode 10 echoes the axis floats.

    The pose moves nothing (the C4G does not follow the PC in monitor).
    """
    s = running_session()
    r = s.handle(cycle_bytes(13, mode=peer.MODE_MONITOR), 0.0)
    assert modes(r) == {0}
    np.testing.assert_allclose(reply_of(r).target, Q0, atol=1e-5)
    raw = cycle_bytes(14, mode=10)
    r = s.handle(raw, DT)
    assert modes(r) == {10} and (r or b"")[16:48] == raw[16:48]


def test_pc_requested_mode_and_exit():
    """A mode requested by the PC overrides the received one; exit sets status byte 1."""
    s = running_session()
    s.request_mode(500)
    s.request_exit()
    r = s.handle(cycle_bytes(13), 0.0)
    assert modes(r) == {500}
    assert struct.unpack_from("<4B", r or b"", 4) == (1, 0, 0, 0)


def test_stale_reference_is_counted_even_when_allowed():
    """A cycle answered with the previous cycle's reference is counted (the real-time bench)."""
    s = running_session(C4gSession(C4gConfig(require_fresh_reference=False)))
    s.handle(cycle_bytes(13), 0.0)
    s.set_reference(Q0, np.zeros(7))
    s.handle(cycle_bytes(14), DT)
    s.handle(cycle_bytes(15), 2 * DT)  # no new reference in between
    assert s.counters["stale_reference"] == 1 and not s.faulted


def test_monitor_mode_wrap_to_1_is_not_a_restart():
    """A C4G wrapping 0x7FFF -> 1 goes on running: seq 1 after 0x7FFF is no handshake."""
    s = running_session()
    s.handle(cycle_bytes(0x7FFF), 0.0)
    r = s.handle(cycle_bytes(1), DT)
    assert s.phase is LinkPhase.RUNNING and s.counters["restarts"] == 0
    assert r is not None and len(r) == 264 and _seq(r) == 2


def test_reply_is_read_back_with_the_public_layout():
    """The answer's joints sit in the peer's scrambled slots, in its units."""
    s = running_session()
    ref = Q0 + 1e-5
    s.handle(cycle_bytes(13), 0.0)
    s.set_reference(ref, np.zeros(7))
    rep = reply_of(s.handle(cycle_bytes(14), DT))
    assert rep.size == 264 and rep.seq == 15
    np.testing.assert_allclose(rep.target, ref, atol=2e-6)
