"""A C4G-side peer written from the public C4G Open facts alone (docs/design.md section 4).

Nothing here imports ``robot_bridge``: every packet is built and read with ``struct`` from
the offset table of the init packet and the cycle layout (12-byte header, 36 bytes per open
axis, little-endian int32/float32, no padding), so a mistake shared with
``robot_bridge/c4g/packets.py`` cannot pass unseen.

The peer is arm 1 with j1..j6 on logical axes 1-6 and the track on logical axis 7, placed in
the cycle packet by a deliberately scrambled axis map (:data:`SLOT`). Its robot is an ideal
servo: in a position mode with its drives on, the actual position of each axis is the
target the PC answered in the previous cycle.
"""

from __future__ import annotations

import math
import socket
import struct
import time
from dataclasses import dataclass, field

import numpy as np

# ------------------------------------------------------------------ public facts
SYNC_REPLY = 12 + 20 * 36  # 732: the library's full outgoing structure
INIT_LEN = 1200
HEADER = "<i4B4B"  # seqNumber, status (byte per arm), functionality (byte per arm)
AXIS = "<i8f"  # mode, then 8 float32
DRIVE_ON = 5
MODE_MONITOR, MODE_ABS, MODE_DRIVE_OFF, MODE_RESTART, MODE_FOLLOWING = 0, 4, 505, 506, 508
NOT_OPEN = 0xFF
DEG = math.pi / 180.0

# the robot (docs/design.md section 4; the track's numbers are this project's configuration)
Q_MIN = np.array([-1.0, -170 * DEG, -85 * DEG, -170 * DEG, -210 * DEG, -130 * DEG, -2700 * DEG])
Q_MAX = np.array([1.0, 170 * DEG, 155 * DEG, 0.0, 210 * DEG, 130 * DEG, 2700 * DEG])
QD_MAX = np.array([1.0, 140 * DEG, 160 * DEG, 170 * DEG, 450 * DEG, 375 * DEG, 550 * DEG])
TRACK_M_PER_REV = 0.2  # [m] per output rotation (the bridge's ``c4g.track_m_per_rev``)

# this peer's controller: joints in the order [track, j1..j6]
LOGICAL = (6, 0, 1, 2, 3, 4, 5)  # logical axis (0-based) of each joint on arm 1
SLOT = (4, 3, 0, 5, 1, 6, 2)  # packet slot of each joint (axis map: scrambled on purpose)
TX = (12.5, 147.0, 153.0, 141.0, 80.0, 80.0, 50.0)  # motor rot per output rot
CAL = (1.25, -12.5, 30.75, 7.5, -3.25, 2.5, 0.375)  # [motor rot]
FOLLOW_SI = (0.05, 0.15, 0.15, 0.15, 0.2, 0.2, 0.2)  # [m, rad] following-error bounds


def si_per_rot(j: int) -> float:
    """[m or rad] per output rotation of joint ``j``."""
    return TRACK_M_PER_REV if j == 0 else 2.0 * math.pi


def to_motor(j: int, q: float) -> float:
    """Motor rotations of a joint value: the inverse of deg = pos 360/Tx - calib 360/Tx."""
    return q / si_per_rot(j) * TX[j] + CAL[j]


def to_si(j: int, pos: float) -> float:
    """Joint value of motor rotations (degrees = pos*360/TxRate - calib*360/TxRate)."""
    return (pos - CAL[j]) / TX[j] * si_per_rot(j)


def init_packet(seq: int = 10, sample_time_ms: int = 2, n_open: int = 7, mode: int = 4,
                following: tuple[float, ...] = FOLLOW_SI) -> bytes:
    """The 1200-byte init packet, each field written at its offset of the public table."""
    buf = bytearray(INIT_LEN)
    struct.pack_into("<4i", buf, 0, seq, 3 + 9 * n_open, 9, n_open)
    open_mode = [-1] * 40
    axis_map = [NOT_OPEN] * 40
    calib, current, kin, tx, follow = ([0.0] * 40 for _ in range(5))
    for j, ax in enumerate(LOGICAL):
        open_mode[ax], axis_map[ax] = mode, SLOT[j]
        calib[ax], current[ax], tx[ax] = CAL[j], 8.0, TX[j]
        follow[ax] = following[j] / si_per_rot(j) * TX[j]  # [motor rot]
    struct.pack_into("<40i", buf, 16, *open_mode)
    struct.pack_into("<12i", buf, 176, *([0] * 3 + [0] + [1] * 8))  # field types
    struct.pack_into("<i", buf, 224, sample_time_ms)
    struct.pack_into("<40i", buf, 228, *axis_map)
    struct.pack_into("<40f", buf, 388, *calib)
    struct.pack_into("<40f", buf, 548, *current)
    struct.pack_into("<3i", buf, 708, 4, 2, 17)  # version numbers
    struct.pack_into("<40f", buf, 720, *kin)
    struct.pack_into("<40f", buf, 880, *tx)
    struct.pack_into("<40f", buf, 1040, *follow)
    return bytes(buf)


def cycle_packet(seq: int, q: np.ndarray, qd: np.ndarray | None = None, mode: int = MODE_ABS,
                 status: int = DRIVE_ON, n_open: int = 7,
                 target: np.ndarray | None = None) -> bytes:
    """A C4G -> PC packet: every open axis in ``mode``, actual positions ``q`` [SI]."""
    qd = np.zeros(7) if qd is None else qd
    tgt = q if target is None else target
    axes = [struct.pack(AXIS, mode, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)] * n_open
    for j, slot in enumerate(SLOT):
        axes[slot] = struct.pack(
            AXIS, mode, to_motor(j, float(tgt[j])), 0.0, to_motor(j, float(q[j])),
            float(qd[j]) / si_per_rot(j) * TX[j], 0.0, 0.0, 0.0, 0.0)
    return struct.pack(HEADER, seq, status, 0, 0, 0, 0, 0, 0, 0) + b"".join(axes)


@dataclass(frozen=True)
class Reply:
    """A PC answer to a cycle, read with the public layout."""

    seq: int
    size: int
    modes: tuple[int, ...]  # per joint [track, j1..j6]
    target: np.ndarray  # [m, rad] per joint
    actual: np.ndarray  # [m, rad] what the peer's robot measured when it sent the cycle


def read_reply(data: bytes, actual: np.ndarray) -> Reply:
    """Decode a cycle answer of 7 axes (modes and targetPosition of each joint's slot)."""
    seq = struct.unpack_from("<i", data, 0)[0]
    modes, target = [], []
    for j, slot in enumerate(SLOT):
        mode, tpos = struct.unpack_from("<if", data, 12 + 36 * slot)
        modes.append(mode)
        target.append(to_si(j, tpos))
    return Reply(seq, len(data), tuple(modes), np.array(target), actual.copy())


@dataclass
class Peer:
    """The C4G's side of the link over UDP (the PC is the server)."""

    server: tuple[str, int]
    q: np.ndarray  # [m, rad] the robot's actual joints
    dt: float = 0.002  # [s] sample time
    timeout_s: float = 1.0
    seq: int = 0
    status: int = DRIVE_ON
    mode: int = MODE_ABS
    replies: list[Reply | None] = field(default_factory=list)
    sock: socket.socket = field(init=False)

    def __post_init__(self) -> None:
        """Open the socket towards the PC's server."""
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.settimeout(self.timeout_s)
        self.sock.connect(self.server)
        self.q = np.array(self.q, dtype=float)

    def close(self) -> None:
        """Close the socket."""
        self.sock.close()

    def exchange(self, data: bytes, timeout_s: float | None = None) -> bytes | None:
        """Send one datagram and wait for the answer (None: none came)."""
        self.sock.settimeout(self.timeout_s if timeout_s is None else timeout_s)
        try:
            self.sock.send(data)
            return self.sock.recv(4096)
        except TimeoutError:
            return None
        except ConnectionRefusedError:  # nothing bound there (yet): the ICMP answer
            # as long as an unanswered datagram would take: the caller's retry stays bounded
            time.sleep(self.timeout_s if timeout_s is None else timeout_s)
            return None

    def expect(self, data: bytes, size: int) -> bytes:
        """Exchange and check the answer's size and sequence number (seq + 1)."""
        reply = self.exchange(data)
        sent = struct.unpack_from("<i", data)[0]
        if reply is None:
            raise AssertionError(f"no answer to seq {sent} ({len(data)} bytes)")
        got = struct.unpack_from("<i", reply)[0]
        want = sent + 1 if sent < 0x7FFF else 1
        if len(reply) != size or got != want:
            raise AssertionError(f"answer to seq {sent}: {len(reply)} bytes seq {got}, "
                                 f"expected {size} bytes seq {want}")
        return reply

    def full_handshake(self, sync_mode: int = MODE_MONITOR, **init_kw: int) -> None:
        """After a C4G restart: 9 syncs (seq 1-9), the init (seq 10), 2 syncs (11, 12)."""
        for s in range(1, 10):
            self.expect(cycle_packet(s, self.q, mode=sync_mode), SYNC_REPLY)
        reply = self.expect(init_packet(**init_kw), INIT_LEN)
        if reply[4:] != init_packet(**init_kw)[4:]:
            raise AssertionError("the init packet was not sent back as received")
        for s in (11, 12):
            self.expect(cycle_packet(s, self.q, mode=sync_mode), SYNC_REPLY)
        self.seq = 12

    def client_restart(self) -> None:
        """Mode 506 on every axis (echoed), then the init directly; the cycles follow."""
        self.seq += 1
        self.expect(cycle_packet(self.seq, self.q, mode=MODE_RESTART), 12 + 7 * 36)
        self.expect(init_packet(), INIT_LEN)
        self.seq = 10

    def cycle(self, mode: int | None = None, data: bytes | None = None) -> Reply | None:
        """One cycle: send the actual joints, read the answer, move the ideal servo."""
        self.seq = self.seq + 1 if self.seq < 0x7FFF else 1
        m = self.mode if mode is None else mode
        actual = self.q.copy()
        raw = self.exchange(data if data is not None else
                            cycle_packet(self.seq, self.q, mode=m, status=self.status))
        if raw is None or len(raw) != 12 + 7 * 36:
            self.replies.append(None)
            return None
        reply = read_reply(raw, actual)
        self.replies.append(reply)
        if any(md in (MODE_DRIVE_OFF, MODE_FOLLOWING) for md in reply.modes):
            self.status = 0  # the controller drives off
        elif self.status == DRIVE_ON and all(md == MODE_ABS for md in reply.modes):
            self.q = reply.target.copy()
        return reply

    def run(self, seconds: float) -> list[Reply | None]:
        """Cycles every ``dt`` of the wall clock for ``seconds``; returns their answers."""
        start = len(self.replies)
        deadline = time.perf_counter()
        end = deadline + seconds
        while deadline < end:
            self.cycle()
            deadline += self.dt
            time.sleep(max(0.0, deadline - time.perf_counter()))  # the C4G's 2 ms pace
        return self.replies[start:]


def largest_step(replies: list[Reply | None]) -> np.ndarray:
    """Largest change per cycle of the commanded position of each joint [m, rad].

    Over consecutive answers in absolute-position mode; the first one after a cycle that
    was not (a handshake, a drive-off) is compared with the position the robot measured
    when it sent that cycle, i.e. where the robot stood when the command reached it.
    """
    worst = np.zeros(7)
    prev: np.ndarray | None = None
    for r in replies:
        if r is None or any(m != MODE_ABS for m in r.modes):
            prev = None
            continue
        ref = r.actual if prev is None else prev
        worst = np.maximum(worst, np.abs(r.target - ref))
        prev = r.target
    return worst
