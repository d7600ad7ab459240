"""C4G Open packets as bytes: the C structs of a 32-bit x86 PC, little-endian, no padding.

Facts from docs/design.md section 4 (``long`` = int32, ``float`` = float32):

- every cycle packet is a 12-byte header (int32 ``seqNumber``, then ``status`` and
  ``functionality``, 4 bytes each, one byte per arm, arm k in byte k-1) followed by 36 bytes
  per open axis (int32 ``mode`` + 8 float32), in both directions; 7 axes give 264 bytes;
- sync packets of the handshake are answered at the size of the full outgoing structure,
  12 + 20 x 36 = 732 bytes;
- the init packet is exactly 1200 bytes, its fields at the offsets of :data:`INIT_LAYOUT`;
- a reply carries the received sequence number plus one, wrapping past 0x7FFF back to 1.

A packet of the wrong length raises :class:`PacketLengthError`.
"""

from __future__ import annotations

import struct
from dataclasses import dataclass, replace
from enum import IntEnum

from schemas.errors import BallCatchError

MAX_ARMS = 4
MAX_AXES_PER_ARM = 10
MAX_OPEN_AXES = 20
SEQ_MAX = 0x7FFF
NOT_OPEN = 0xFF  # axis map entry of an axis that is not in open mode
DRIVE_ON = 5  # inward status byte: the arm's drives are on
EXIT_FROM_OPEN = 1  # outward status byte: the PC asks the arm to leave open mode
FIELDS_PER_AXIS = 9  # mode + 8 floats
FIELD_INT32 = 0  # field-type descriptor codes our emulator sends (not public: never checked)
FIELD_FLOAT32 = 1


class C4gError(BallCatchError):
    """An error of the C4G Open link."""


class PacketLengthError(C4gError):
    """A packet does not have the length its kind requires."""


class HandshakeError(C4gError):
    """The C4G's handshake does not follow the protocol (e.g. init seq not 10)."""


class InitPacketError(C4gError):
    """The init packet is inconsistent with itself or with this robot."""


class C4gTimeoutError(C4gError):
    """The other side of the link did not answer in time."""


class Mode(IntEnum):
    """Axis modes of C4G Open (chosen on the C4G side; the PC answers in them)."""

    MONITOR = 0
    MONITOR_DEBUG = 10  # the PC echoes what it receives
    POS_VEL_FFW = 1  # position + velocity + feed-forwards
    FFW = 2  # feed-forwards
    ABS_POSITION = 4
    REL_POSITION = 5
    ADD_POSITION = 7
    FFW_VELOCITY = 8
    DELTA_CURRENT = 9
    STANDBY_POS_VEL_FFW = 11
    STANDBY_FFW = 12
    STANDBY_ABS_POSITION = 14
    STANDBY_REL_POSITION = 15
    STANDBY_ADD_POSITION = 17
    ACTIVE_FREEZING = 500
    DRIVING_ON = 501
    PASSIVE_FREEZING = 502
    EXIT = 504
    DRIVE_OFF = 505
    CLIENT_RESTART = 506
    FOLLOWING_ERROR = 508


HEADER = struct.Struct("<i4B4B")
AXIS = struct.Struct("<i8f")
HEADER_SIZE = HEADER.size  # 12
AXIS_SIZE = AXIS.size  # 36
SYNC_REPLY_SIZE = HEADER_SIZE + MAX_OPEN_AXES * AXIS_SIZE  # 732

Grid = tuple[tuple[int, ...], ...]  # [4 arms][10 axes] of int32
FloatGrid = tuple[tuple[float, ...], ...]  # [4 arms][10 axes] of float32

INIT_LAYOUT: tuple[tuple[str, int, str], ...] = (
    ("seqNumber", 0, "i"),
    ("numberOfFieldsPerPacket", 4, "i"),
    ("numberOfFieldsPerAxis", 8, "i"),
    ("numberOfAxesInOpenMode", 12, "i"),
    ("openMode", 16, "40i"),  # [arm][axis], -1: not open
    ("fieldType", 176, "12i"),  # 3 header fields, then the 9 axis fields
    ("sampleTime", 224, "i"),  # [ms]
    ("axisMap", 228, "40i"),  # [arm][axis] -> index in the cycle packet, 0xFF: not open
    ("CalibrationConstant", 388, "40f"),  # [motor rot]
    ("CurrentLimit", 548, "40f"),
    ("version", 708, "3i"),  # major, minor, build
    ("KinInflCoeff", 720, "40f"),
    ("TxRate", 880, "40f"),  # motor rotations per output rotation
    ("FollowingError", 1040, "40f"),  # [motor rot]
)
"""The init packet, field by field: (name, byte offset, struct format), exactly the offset
table of docs/design.md section 4 (every array [4 arms][10 axes], arm-major)."""

INIT = struct.Struct("<" + "".join(f for _, _, f in INIT_LAYOUT))
INIT_SIZE = INIT.size  # 1200
INIT_OFFSETS: dict[str, int] = {name: off for name, off, _ in INIT_LAYOUT}
"""Byte offset of every init field (e.g. ``TxRate`` at 880)."""


def _check_layout() -> None:
    off = 0
    for name, at, fmt in INIT_LAYOUT:
        if at != off:  # pragma: no cover - a typo in the table above
            raise RuntimeError(f"init field {name} at {at}, the layout puts it at {off}")
        off += struct.calcsize("<" + fmt)
    if off != 1200:  # pragma: no cover
        raise RuntimeError(f"init layout is {off} bytes, not 1200")


_check_layout()


def next_seq(seq: int) -> int:
    """The sequence number of a reply: ``seq + 1``, wrapping past 0x7FFF back to 1."""
    return seq + 1 if seq < SEQ_MAX else 1


def cycle_size(n_axes: int) -> int:
    """Length of a cycle packet with ``n_axes`` open axes: 12 + 36 n."""
    return HEADER_SIZE + n_axes * AXIS_SIZE


def axes_in(data: bytes) -> int:
    """Number of axes of a cycle/sync packet (any count 0..20).

    Raises:
        PacketLengthError: the length is not 12 + 36 n with n <= 20.
    """
    n, rest = divmod(len(data) - HEADER_SIZE, AXIS_SIZE)
    if len(data) < HEADER_SIZE or rest or n > MAX_OPEN_AXES:
        raise PacketLengthError(f"{len(data)} bytes is not 12 + 36 n (n <= {MAX_OPEN_AXES})")
    return n


def peek_seq(data: bytes) -> int | None:
    """The first 4-byte field (the sequence number) of any packet, None if shorter."""
    return struct.unpack_from("<i", data)[0] if len(data) >= 4 else None


def echo(data: bytes, size: int | None = None) -> bytes:
    """``data`` with its sequence number incremented, zero-padded to ``size`` bytes.

    Raises:
        PacketLengthError: ``data`` is shorter than 4 bytes or longer than ``size``.
    """
    seq = peek_seq(data)
    size = len(data) if size is None else size
    if seq is None or len(data) > size:
        raise PacketLengthError(f"cannot echo {len(data)} bytes at {size} bytes")
    return struct.pack("<i", next_seq(seq)) + data[4:] + bytes(size - len(data))


@dataclass(frozen=True)
class Header:
    """The 12-byte header: sequence number, status and functionality bytes per arm."""

    seq: int
    status: tuple[int, int, int, int] = (0, 0, 0, 0)  # arm k in byte k-1
    functionality: tuple[int, int, int, int] = (0, 0, 0, 0)

    def pack(self) -> bytes:
        """The header's 12 bytes."""
        return HEADER.pack(self.seq, *self.status, *self.functionality)

    @staticmethod
    def unpack(data: bytes) -> Header:
        """Read the header at the start of ``data``."""
        v = HEADER.unpack_from(data)
        return Header(v[0], (v[1], v[2], v[3], v[4]), (v[5], v[6], v[7], v[8]))


@dataclass(frozen=True)
class AxisIn:
    """One axis of a C4G -> PC packet (positions in motor gear rotations)."""

    mode: int
    targetPosition: float = 0.0  # the vendor's field names
    targetVelocity: float = 0.0
    actualPosition: float = 0.0
    actualVelocity: float = 0.0
    targetCurrent: float = 0.0
    extra1: float = 0.0
    extra2: float = 0.0
    extra3: float = 0.0

    def floats(self) -> tuple[float, ...]:
        """The 8 float fields in packet order."""
        return (self.targetPosition, self.targetVelocity, self.actualPosition,
                self.actualVelocity, self.targetCurrent, self.extra1, self.extra2, self.extra3)


@dataclass(frozen=True)
class AxisOut:
    """One axis of a PC -> C4G packet (positions in motor gear rotations)."""

    mode: int
    targetPosition: float = 0.0  # the vendor's field names
    targetVelocity: float = 0.0
    measure: float = 0.0
    ffwVelocity: float = 0.0
    ffwCurrent: float = 0.0
    extra1: float = 0.0
    extra2: float = 0.0
    extra3: float = 0.0

    def floats(self) -> tuple[float, ...]:
        """The 8 float fields in packet order."""
        return (self.targetPosition, self.targetVelocity, self.measure, self.ffwVelocity,
                self.ffwCurrent, self.extra1, self.extra2, self.extra3)


@dataclass(frozen=True)
class C4gPacket:
    """A cycle packet from the C4G."""

    header: Header
    axes: tuple[AxisIn, ...]

    def pack(self) -> bytes:
        """The packet's 12 + 36 n bytes."""
        return self.header.pack() + b"".join(AXIS.pack(a.mode, *a.floats()) for a in self.axes)

    @staticmethod
    def unpack(data: bytes, n_axes: int | None = None) -> C4gPacket:
        """Parse a C4G packet of exactly ``n_axes`` axes (any count when None).

        Raises:
            PacketLengthError: the length is not 12 + 36 ``n_axes``.
        """
        n = _check_axes(data, n_axes)
        axes = tuple(AxisIn(*AXIS.unpack_from(data, HEADER_SIZE + i * AXIS_SIZE))
                     for i in range(n))
        return C4gPacket(Header.unpack(data), axes)


@dataclass(frozen=True)
class PcPacket:
    """A cycle packet from the PC."""

    header: Header
    axes: tuple[AxisOut, ...]

    def pack(self) -> bytes:
        """The packet's 12 + 36 n bytes."""
        return self.header.pack() + b"".join(AXIS.pack(a.mode, *a.floats()) for a in self.axes)

    @staticmethod
    def unpack(data: bytes, n_axes: int | None = None) -> PcPacket:
        """Parse a PC packet of exactly ``n_axes`` axes (any count when None).

        Raises:
            PacketLengthError: the length is not 12 + 36 ``n_axes``.
        """
        n = _check_axes(data, n_axes)
        axes = tuple(AxisOut(*AXIS.unpack_from(data, HEADER_SIZE + i * AXIS_SIZE))
                     for i in range(n))
        return PcPacket(Header.unpack(data), axes)


def _check_axes(data: bytes, n_axes: int | None) -> int:
    if n_axes is None:
        return axes_in(data)
    if len(data) != cycle_size(n_axes):
        raise PacketLengthError(
            f"cycle packet of {len(data)} bytes, expected {cycle_size(n_axes)} ({n_axes} axes)")
    return n_axes


def _grid(values: tuple[float, ...]) -> FloatGrid:
    return tuple(tuple(values[a * MAX_AXES_PER_ARM:(a + 1) * MAX_AXES_PER_ARM])
                 for a in range(MAX_ARMS))


def _igrid(values: tuple[int, ...]) -> Grid:
    return tuple(tuple(int(v) for v in values[a * MAX_AXES_PER_ARM:(a + 1) * MAX_AXES_PER_ARM])
                 for a in range(MAX_ARMS))


def _flat(grid: FloatGrid | Grid, name: str) -> list[float]:
    if len(grid) != MAX_ARMS or any(len(row) != MAX_AXES_PER_ARM for row in grid):
        raise InitPacketError(f"init field {name} must be {MAX_ARMS} x {MAX_AXES_PER_ARM}")
    return [v for row in grid for v in row]


@dataclass(frozen=True)
class InitPacket:
    """The 1200-byte init packet (layout: :data:`INIT_LAYOUT`).

    Every per-axis array is ``[arm][axis]`` (4 x 10, both 0-based here).
    ``axis_map[arm][axis]`` is the index of that logical axis in the cycle packet,
    :data:`NOT_OPEN` (0xFF) when it is not in open mode.
    """

    seq: int
    n_fields_per_packet: int
    n_fields_per_axis: int
    n_axes_open: int
    open_mode: Grid  # -1: not open
    field_types: tuple[int, ...]  # (12,) 3 header fields, then 9 axis fields
    sample_time_ms: int
    axis_map: Grid
    calibration: FloatGrid  # [motor rot]
    current_limit: FloatGrid
    version: tuple[int, int, int]  # major, minor, build
    kin_infl_coeff: FloatGrid
    tx_rate: FloatGrid  # motor rotations per output rotation
    following_error: FloatGrid  # [motor rot]

    def pack(self) -> bytes:
        """The packet's 1200 bytes.

        Raises:
            InitPacketError: an array does not have the size of its field.
        """
        if len(self.field_types) != 12 or len(self.version) != 3:
            raise InitPacketError("field_types must have 12 entries and version 3")
        return INIT.pack(
            self.seq, self.n_fields_per_packet, self.n_fields_per_axis, self.n_axes_open,
            *_flat(self.open_mode, "openMode"), *self.field_types, self.sample_time_ms,
            *_flat(self.axis_map, "axisMap"), *_flat(self.calibration, "CalibrationConstant"),
            *_flat(self.current_limit, "CurrentLimit"), *self.version,
            *_flat(self.kin_infl_coeff, "KinInflCoeff"), *_flat(self.tx_rate, "TxRate"),
            *_flat(self.following_error, "FollowingError"),
        )

    @staticmethod
    def unpack(data: bytes) -> InitPacket:
        """Parse an init packet.

        Raises:
            PacketLengthError: ``data`` is not 1200 bytes.
        """
        if len(data) != INIT_SIZE:
            raise PacketLengthError(f"init packet of {len(data)} bytes, expected {INIT_SIZE}")
        v = INIT.unpack(data)
        return InitPacket(
            seq=v[0], n_fields_per_packet=v[1], n_fields_per_axis=v[2], n_axes_open=v[3],
            open_mode=_igrid(v[4:44]), field_types=tuple(v[44:56]), sample_time_ms=v[56],
            axis_map=_igrid(v[57:97]), calibration=_grid(v[97:137]),
            current_limit=_grid(v[137:177]), version=(v[177], v[178], v[179]),
            kin_infl_coeff=_grid(v[180:220]), tx_rate=_grid(v[220:260]),
            following_error=_grid(v[260:300]),
        )

    def with_seq(self, seq: int) -> InitPacket:
        """A copy with another sequence number."""
        return replace(self, seq=seq)
