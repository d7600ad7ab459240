"""Byte layout of every C4G Open packet kind, sequence echo and length checks."""

from __future__ import annotations

import struct

import pytest

from robot_bridge.c4g.packets import (
    INIT_OFFSETS,
    INIT_SIZE,
    SYNC_REPLY_SIZE,
    AxisIn,
    AxisOut,
    C4gPacket,
    Header,
    InitPacket,
    Mode,
    PacketLengthError,
    PcPacket,
    axes_in,
    cycle_size,
    echo,
    next_seq,
)
from schemas.errors import BallCatchError
from tests.c4g import peer


def test_sizes():
    """Header 12, axis 36, 7 axes 264, sync answer 732, init 1200 bytes."""
    assert cycle_size(0) == 12
    assert cycle_size(1) - cycle_size(0) == 36
    assert cycle_size(7) == 264
    assert SYNC_REPLY_SIZE == 12 + 20 * 36 == 732
    assert INIT_SIZE == 1200
    assert len(InitPacket.unpack(peer.init_packet()).pack()) == 1200


def test_header_bytes_one_per_arm():
    """The seqNumber is int32 LE at 0; status arm k in byte 4 + k - 1; functionality at 8."""
    raw = Header(0x1234, (5, 0, 1, 0), (0, 7, 0, 9)).pack()
    assert raw[:4] == struct.pack("<i", 0x1234)
    assert raw[4:8] == bytes([5, 0, 1, 0])
    assert raw[8:12] == bytes([0, 7, 0, 9])
    assert Header.unpack(raw) == Header(0x1234, (5, 0, 1, 0), (0, 7, 0, 9))


def test_c4g_axis_field_offsets():
    """C4G -> PC axis: int32 mode then 8 float32 in docs/design.md section 4's order, no padding."""
    ax = AxisIn(4, 1.0, 2.0, 3.0, 4.0, 5.0, 6.0, 7.0, 8.0)
    raw = C4gPacket(Header(3), (AxisIn(0), ax)).pack()
    base = 12 + 36
    assert struct.unpack_from("<i", raw, base)[0] == 4
    names = ["targetPosition", "targetVelocity", "actualPosition", "actualVelocity",
             "targetCurrent", "extra1", "extra2", "extra3"]
    for k, name in enumerate(names):
        assert struct.unpack_from("<f", raw, base + 4 + 4 * k)[0] == getattr(ax, name)
    assert C4gPacket.unpack(raw, 2).axes[1] == ax


def test_pc_axis_field_offsets():
    """PC -> C4G axis: mode, targetPosition, targetVelocity, measure, ffwVelocity, ..."""
    ax = AxisOut(505, 1.5, 2.5, 3.5, 4.5, 5.5, 6.5, 7.5, 8.5)
    raw = PcPacket(Header(3), (ax,)).pack()
    assert struct.unpack_from("<i8f", raw, 12) == (505, 1.5, 2.5, 3.5, 4.5, 5.5, 6.5, 7.5, 8.5)
    assert PcPacket.unpack(raw, 1).axes[0].measure == 3.5
    assert PcPacket.unpack(raw, 1).axes[0].ffwCurrent == 5.5


def test_init_offsets_are_the_public_table():
    """Every init field lies at the byte offset of docs/design.md section 4's table."""
    table = {"seqNumber": 0, "numberOfFieldsPerPacket": 4, "numberOfFieldsPerAxis": 8,
             "numberOfAxesInOpenMode": 12, "openMode": 16, "fieldType": 176,
             "sampleTime": 224, "axisMap": 228, "CalibrationConstant": 388,
             "CurrentLimit": 548, "version": 708, "KinInflCoeff": 720, "TxRate": 880,
             "FollowingError": 1040}
    assert table == INIT_OFFSETS and INIT_SIZE == 1200


def test_init_read_from_the_peer_and_written_back():
    """The peer's init (written with struct from the table) reads as the peer meant it."""
    raw = peer.init_packet(sample_time_ms=3)
    init = InitPacket.unpack(raw)
    assert init.seq == 10 and init.n_axes_open == 7 and init.n_fields_per_axis == 9
    assert init.sample_time_ms == 3 and init.version == (4, 2, 17)
    for j, ax in enumerate(peer.LOGICAL):
        assert init.axis_map[0][ax] == peer.SLOT[j]
        assert init.open_mode[0][ax] == 4
        assert init.tx_rate[0][ax] == pytest.approx(peer.TX[j])
        assert init.calibration[0][ax] == pytest.approx(peer.CAL[j])
        assert init.current_limit[0][ax] == pytest.approx(8.0)
    assert init.axis_map[0][7:] == (0xFF, 0xFF, 0xFF)
    assert all(v == 0xFF for row in init.axis_map[1:] for v in row)
    assert all(v == -1 for row in init.open_mode[1:] for v in row)
    assert init.pack() == raw


@pytest.mark.parametrize("size", [0, 11, 263, 265, 300, 12 + 21 * 36])
def test_wrong_length_rejected(size):
    """A cycle packet not 12 + 36 n (n = 7 here) raises PacketLengthError."""
    data = bytes(size)
    with pytest.raises(PacketLengthError):
        C4gPacket.unpack(data, 7)
    with pytest.raises(PacketLengthError):
        PcPacket.unpack(data, 7)


def test_wrong_length_init_and_generic():
    """Init packets must be 1200 bytes; any-count parsing needs 12 + 36 n, n <= 20."""
    with pytest.raises(PacketLengthError) as e:
        InitPacket.unpack(bytes(1199))
    assert isinstance(e.value, BallCatchError)
    assert axes_in(bytes(264)) == 7
    with pytest.raises(PacketLengthError):
        axes_in(bytes(265))


def test_sequence_wraps_past_7fff_to_1():
    """Replies carry seq + 1; after 0x7FFF comes 1."""
    assert next_seq(1) == 2
    assert next_seq(0x7FFE) == 0x7FFF
    assert next_seq(0x7FFF) == 1


def test_echo_increments_and_pads():
    """An echo keeps the bytes, increments seq and pads with zeros to the given size."""
    raw = C4gPacket(Header(0x7FFF, (5, 0, 0, 0)), (AxisIn(0, 1.0),)).pack()
    out = echo(raw, SYNC_REPLY_SIZE)
    assert len(out) == 732
    assert struct.unpack_from("<i", out)[0] == 1
    assert out[4:len(raw)] == raw[4:]
    assert out[len(raw):] == bytes(732 - len(raw))
    with pytest.raises(PacketLengthError):
        echo(bytes(800), SYNC_REPLY_SIZE)


def test_mode_codes():
    """The modes carry the C4G Open codes."""
    codes = {0, 10, 1, 2, 4, 5, 7, 8, 9, 11, 12, 14, 15, 17, 500, 501, 502, 504, 505, 506, 508}
    assert {int(m) for m in Mode} == codes
    assert Mode.DRIVE_OFF == 505 and Mode.FOLLOWING_ERROR == 508
