"""The PC side of C4G Open: a pure protocol state machine and a thin UDP server around it.

:class:`C4gSession` takes each packet's bytes (and its receive time) and returns the reply's
bytes, or None when a datagram gets no reply; it does no I/O and reads no clock. Its phases
(docs/design.md section 4):

1. ``SYNC``: after a C4G restart, 9 sync packets are each echoed (seq + 1) at 732 bytes;
2. ``INIT``: the init packet must carry sequence number 10; it is echoed (seq + 1). It
   comes directly after a client restart (a packet with every axis in mode 506, echoed),
   or as the very first packet;
3. ``POST_SYNC``: after the full handshake only, 2 more sync packets are echoed at 732
   bytes; after a direct init the cycles follow at once;
4. ``RUNNING``: every cycle packet is answered with seq + 1, each axis in the mode it came in
   (unless the PC requests one).

Only what the public facts fix is checked: the init's sequence number, the packet lengths
and the reply's own sequence number. The C4G's cycle sequence numbers may progress in any
way (gaps are counted, a fault only with ``check_sequence``), sync packets may carry any
mode, and a packet with sequence number 1 (other than the wrap after 0x7FFF) begins a new
handshake in any phase, its counts afresh. An init packet while running opens a new link
directly. A datagram whose length is not 12 + 36 n (or, while running, not this link's
cycle length) gets no reply: it is counted (``dropped_datagrams``) and reported.

**Safe re-entry.** The link is *engaged* while the arm's status is DRIVE_ON and every joint
is answered in a mode in which the C4G follows the PC's target (1 or 4: :data:`MODE_ROLES`,
one table from the public list). Whenever it becomes engaged (the first cycle after any
handshake, a drive-on, a switch back from monitor or a standby variant, a fault cleared)
the command is the measured actual position of every axis, references stored before are
dropped (and so are references computed for an earlier link, :attr:`C4gSession.link`), and
the robot is held there until the next fresh reference. While not engaged the command
tracks the measured position (it never runs ahead of an arm the C4G holds still) and each
axis is answered as its mode asks: the measured position as an absolute target (monitor,
standby of 1 and 4, drive off, freezing and the other special codes), 0 where the target
is an increment, a feed-forward, a velocity or a current. The drives going off and on
again are logged once each and counted (``drive_off``, ``drive_on``).

**Repeated packets.** A cycle packet with the sequence number of the previous one gets the
previous answer again, byte for byte, and changes nothing (``duplicates``): a datagram
that arrives twice moves the arm once.

**Slew gate.** In every cycle the commanded position of each joint moves from the previous
command at most by what its velocity and acceleration limits allow
(:func:`services.robot.limits.slew`) over the C4G time since the previous answer: the
init packet's sample time times the sequence step (a gap of n cycles allows n sample
times; a repeated packet is answered from the cache, above), so any number of packets per
cycle gives the same motion. A reference that jumps, starts beyond a limit or comes from a
stale pose becomes a ramp at the limits.

**Faults** are counted and latched: every axis is answered with 505 (drive off), or 508 on
a following error. Faults: ``missed_cycle`` (a sequence gap, only with ``check_sequence``),
``late_cycle`` (a cycle later than the watchdog bound, ``late_cycle_ms`` scaled by the init's
sample time), ``no_reference`` (no fresh reference since the previous answer, once the first
one arrived), ``bad_reference`` (not 7 finite values), ``following_error`` (|actual - last
target| above the init packet's bound on an axis in mode 1 or 4 while DRIVE_ON),
``bad_sample`` (a non-finite, out-of-range or unknown value from the C4G, reported once with
its field and value) and ``internal_error`` (an exception on the PC side). A latched fault is
cleared by a new handshake, by a drive-on of the arm after it drove off, or by
:meth:`C4gSession.clear_fault`; the link then re-enters safely (above).
"""

from __future__ import annotations

import logging
import math
import socket
import struct
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from enum import Enum
from types import TracebackType

import numpy as np
import numpy.typing as npt

from robot_bridge.c4g.config import C4gConfig
from robot_bridge.c4g.packets import (
    DRIVE_ON,
    EXIT_FROM_OPEN,
    INIT_SIZE,
    MAX_OPEN_AXES,
    SEQ_MAX,
    SYNC_REPLY_SIZE,
    AxisIn,
    AxisOut,
    C4gError,
    C4gPacket,
    C4gTimeoutError,
    HandshakeError,
    Header,
    InitPacket,
    InitPacketError,
    Mode,
    PacketLengthError,
    PcPacket,
    axes_in,
    cycle_size,
    echo,
    next_seq,
    peek_seq,
)
from robot_bridge.c4g.units import JointScales
from services.log import log_event
from services.robot.description import RobotConfig, limits
from services.robot.limits import JointLimits, slew
from services.rtloop import try_realtime

Arr = npt.NDArray[np.float64]

N_JOINTS = 7
JOINT_NAMES = ("track", "j1", "j2", "j3", "j4", "j5", "j6")
SYNC_BEFORE_INIT = 9
SYNC_AFTER_INIT = 2
INIT_SEQ = 10

@dataclass(frozen=True)
class ModeRole:
    """What an axis mode means to the bridge (docs/design.md section 4, the public list).

    ``follows``: the C4G moves the axis to the PC's target in this mode (the bridge's command
    is live and the following error is checked); in every other mode the bridge's reference
    tracks the measured pose. ``answer``: what the target fields of the answer carry:
    ``command`` (the gated command, when the link is engaged), ``pose`` (the measured
    position: an absolute target that moves nothing), ``zero`` (a relative, additive,
    feed-forward, velocity or current target of 0: no motion asked) or ``echo`` (what came
    in, monitor debug).
    """

    follows: bool
    answer: str
    meaning: str


MODE_ROLES: dict[int, ModeRole] = {
    Mode.MONITOR: ModeRole(False, "pose", "monitor: the C4G does not move the axis"),
    Mode.MONITOR_DEBUG: ModeRole(False, "echo", "monitor, debug: the PC echoes the packet"),
    Mode.POS_VEL_FFW: ModeRole(True, "command", "position + velocity + feed-forwards"),
    Mode.FFW: ModeRole(False, "zero", "feed-forwards only: not driven by this bridge"),
    Mode.ABS_POSITION: ModeRole(True, "command", "absolute position"),
    Mode.REL_POSITION: ModeRole(False, "zero", "relative position: not driven by this bridge"),
    Mode.ADD_POSITION: ModeRole(False, "zero", "additive position: not driven by this bridge"),
    Mode.FFW_VELOCITY: ModeRole(False, "zero", "feed-forward velocity: not driven"),
    Mode.DELTA_CURRENT: ModeRole(False, "zero", "delta current: not driven by this bridge"),
    Mode.STANDBY_POS_VEL_FFW: ModeRole(False, "pose", "standby of 1: the axis is held"),
    Mode.STANDBY_FFW: ModeRole(False, "zero", "standby of 2: the axis is held"),
    Mode.STANDBY_ABS_POSITION: ModeRole(False, "pose", "standby of 4: the axis is held"),
    Mode.STANDBY_REL_POSITION: ModeRole(False, "zero", "standby of 5: the axis is held"),
    Mode.STANDBY_ADD_POSITION: ModeRole(False, "zero", "standby of 7: the axis is held"),
    Mode.ACTIVE_FREEZING: ModeRole(False, "pose", "active freezing"),
    Mode.DRIVING_ON: ModeRole(False, "pose", "driving on"),
    Mode.PASSIVE_FREEZING: ModeRole(False, "pose", "passive freezing"),
    Mode.EXIT: ModeRole(False, "pose", "exit from open mode"),
    Mode.DRIVE_OFF: ModeRole(False, "pose", "drive off"),
    Mode.CLIENT_RESTART: ModeRole(False, "pose", "client restart"),
    Mode.FOLLOWING_ERROR: ModeRole(False, "pose", "following error"),
}
"""Every C4G Open mode, once: whether the C4G follows the PC's target in it, and what the
bridge answers (``tests/c4g/test_modes.py`` checks it against the public list)."""

FOLLOWING_MODES = frozenset(m for m, r in MODE_ROLES.items() if r.follows)
CHECKED_MODES = FOLLOWING_MODES  # the following error is checked where the C4G follows
KNOWN_MODES = frozenset(int(m) for m in Mode)
FAULTS = ("missed_cycle", "late_cycle", "no_reference", "bad_reference", "following_error",
          "bad_sample", "internal_error")
_MAX_MOTOR = 1.0e7  # [rot] beyond this a float32 target is meaningless

_log = logging.getLogger("bridge.c4g")


class LinkPhase(Enum):
    """Where the session is in the protocol."""

    SYNC = "sync"
    INIT = "init"
    POST_SYNC = "post_sync"
    RUNNING = "running"


def is_open(index: int) -> bool:
    """An axis-map entry that names a packet slot (0xFF, or anything outside 0..19: not open)."""
    return 0 <= index < MAX_OPEN_AXES


@dataclass(frozen=True)
class LinkSetup:
    """What the init packet fixed for the session."""

    n_axes: int  # open axes in every cycle packet
    index: tuple[int, ...]  # packet index of each joint, order [track, j1..j6]
    scales: JointScales  # per joint
    following_error: Arr  # [m, rad] per joint
    sample_time_ms: int
    late_ms: float | None  # [ms] cycle watchdog bound (None: off)


def logical_axes(cfg: C4gConfig) -> tuple[int, ...]:
    """Logical axis (0-based, on ``cfg.arm``) of each joint in order [track, j1..j6]."""
    return (cfg.track_axis - 1, 0, 1, 2, 3, 4, 5)


def setup_from_init(init: InitPacket, cfg: C4gConfig) -> LinkSetup:
    """Derive the joint map, scales, bounds and cycle watchdog from the init packet.

    The axis map of ``cfg.arm`` gives each joint's slot in the cycle packet. TxRate and
    calibration come from the init packet; where its TxRate is 0 or not finite the config's
    pair is used. Following-error bounds [motor rot] are the init packet's where positive
    and finite (and ``cfg.use_init_following_error``), else the config's. The watchdog bound
    is ``late_cycle_ms`` for a cycle of ``sample_time_ms``, scaled to the init's sampleTime.

    Raises:
        InitPacketError: a joint is not in open mode, a slot outside the packet or used
            twice, no open axis, or a sample time outside 1..100 ms.
    """
    n = init.n_axes_open
    if not 0 < n <= MAX_OPEN_AXES:
        raise InitPacketError(f"numberOfAxesInOpenMode {n}, expected 1..{MAX_OPEN_AXES}")
    if not 1 <= init.sample_time_ms <= 100:
        raise InitPacketError(f"sampleTime {init.sample_time_ms} ms, expected 1..100 ms")
    arm = cfg.arm - 1
    row = init.axis_map[arm]
    axes = logical_axes(cfg)
    missing = [f"{JOINT_NAMES[j]} (axis {ax + 1})" for j, ax in enumerate(axes)
               if not is_open(row[ax])]
    if missing:
        raise InitPacketError(f"arm {cfg.arm}: {', '.join(missing)} not in open mode "
                              f"(axis map {list(row)})")
    index = tuple(row[ax] for ax in axes)
    if len(set(index)) != N_JOINTS or max(index) >= n:
        raise InitPacketError(f"arm {cfg.arm}: joint slots {list(index)} must be distinct "
                              f"and below numberOfAxesInOpenMode {n}")

    def usable(v: float) -> bool:
        return math.isfinite(v) and v > 0.0

    txr, cal_row, fe_row = init.tx_rate[arm], init.calibration[arm], init.following_error[arm]
    tx = [txr[ax] if usable(txr[ax]) else cfg.tx_rate[i] for i, ax in enumerate(axes)]
    cal = [cal_row[ax] if usable(txr[ax]) and math.isfinite(cal_row[ax]) else cfg.calibration[i]
           for i, ax in enumerate(axes)]
    scales = JointScales.build(tx, cal, [True] + [False] * 6, cfg.track_m_per_rev)
    fe_rot = np.array([fe_row[ax] if usable(fe_row[ax]) else 0.0 for ax in axes])
    fe_init = scales.rate_to_si(fe_rot)
    fe = np.where(cfg.use_init_following_error & (fe_init > 0.0), fe_init,
                  np.asarray(cfg.following_error, dtype=np.float64))
    late = None if cfg.late_cycle_ms is None else \
        cfg.late_cycle_ms * init.sample_time_ms / cfg.sample_time_ms
    return LinkSetup(n, index, scales, fe, init.sample_time_ms, late)


@dataclass(frozen=True)
class Cycle:
    """One answered cycle packet."""

    index: int  # running cycles answered before this one (over all links)
    t: float  # [s] receive time (the caller's clock)
    packet: C4gPacket
    q: Arr  # [m, rad] actual positions, order [track, j1..j6] (last valid on a bad sample)
    qd: Arr  # [m/s, rad/s] actual velocities (zero on a bad sample)
    reply: PcPacket
    fault: str | None  # fault raised by this cycle, None if none
    link: int  # the link (handshake, then each engagement) this cycle belongs to
    engaged: bool = True  # answered engaged: the C4G follows the PC's targets


def default_limits() -> JointLimits:
    """The robot's joint limits (services.robot.description)."""
    return JointLimits(*(np.asarray(a, dtype=np.float64) for a in limits(RobotConfig())))


class C4gSession:
    """The protocol of one C4G link, bytes in, bytes out (no I/O, no clock)."""

    def __init__(self, cfg: C4gConfig | None = None, lim: JointLimits | None = None) -> None:
        """Wait for the first sync packet (or, on a client restart, the init packet).

        Args:
            cfg: the link's configuration.
            lim: joint limits of the slew gate and of the sample check (default: the
                robot's).
        """
        self.cfg = cfg or C4gConfig()
        self.limits = lim or default_limits()
        self.counters: dict[str, int] = {
            "cycles": 0, "faults": 0, "handshake_errors": 0, "stale_reference": 0,
            "restarts": 0, "links": 0, "dropped_datagrams": 0, "seq_gaps": 0,
            "stale_link_references": 0, "gate_limited": 0, "duplicates": 0, "drive_off": 0,
            "drive_on": 0, **{f: 0 for f in FAULTS}}
        self.notes: list[tuple[str, str]] = []  # (kind, text) for the server to log
        self.last_cycle: Cycle | None = None
        self.link = 0  # incremented at every handshake and whenever the link (re-)engages
        self.init: InitPacket | None = None
        self.setup: LinkSetup | None = None
        self.fault: str | None = None
        self.fault_detail: str | None = None
        self._mode_request: int | None = None
        self._exit = False
        self._raised: str | None = None  # fault raised during the current cycle
        self._new_link()
        self._restart()

    # ----------------------------------------------------------------- state
    def _restart(self, first_sync: bool = False) -> None:
        """Back to the start of a handshake (``first_sync``: this packet is its sync 1)."""
        self.phase = LinkPhase.SYNC
        self._syncs = 1 if first_sync else 0
        self._direct = False  # the init comes directly (client restart)

    def _new_link(self) -> None:
        self.fault = None
        self.fault_detail = None
        self._fault_mode: Mode | None = None
        self._last_seq: int | None = None
        self._last_t: float | None = None
        self._last_reply: bytes | None = None  # the answer to cycle _last_seq
        self._steps = 1  # C4G sample times since the previous answered cycle
        self._status: int | None = None  # the arm's status byte of the previous cycle
        self._engaged = False
        self._drop_reference()
        self._hold: Arr | None = None  # [motor rot] per packet index, at engagement
        self._cmd_q: Arr | None = None  # [m, rad] joint command of the last answer
        self._cmd_v: Arr = np.zeros(N_JOINTS)  # [m/s, rad/s] its rate
        self._last_target: Arr | None = None  # [m, rad] targets of the last engaged answer
        self._q_valid: Arr | None = None  # [m, rad] the last valid sample

    def _drop_reference(self) -> None:
        self._ref_q: Arr | None = None
        self._ref_qd: Arr = np.zeros(N_JOINTS)
        self._ref_fresh = False

    @property
    def faulted(self) -> bool:
        """A fault is latched: every axis is answered with 505 (or 508)."""
        return self._fault_mode is not None

    @property
    def cycles(self) -> int:
        """Running cycles answered so far (over all handshakes)."""
        return self.counters["cycles"]

    def clear_fault(self) -> None:
        """Unlatch the fault; the link re-engages at the measured position (safe re-entry)."""
        self.fault = None
        self.fault_detail = None
        self._fault_mode = None
        self._engaged = False
        self._drop_reference()

    def request_mode(self, mode: int | None) -> None:
        """Answer every axis in ``mode`` (None: in the mode each axis came in)."""
        self._mode_request = None if mode is None else int(Mode(mode))

    def request_exit(self) -> None:
        """Set EXIT_FROM_OPEN in the arm's status byte of every following answer."""
        self._exit = True

    def set_reference(self, q: npt.ArrayLike, qd: npt.ArrayLike, link: int | None = None) -> None:
        """The joint reference [m, rad], [m/s, rad/s] the next answer moves towards.

        Args:
            q: joint positions, order [track, j1..j6].
            qd: joint rates.
            link: the :attr:`link` the reference was computed for; a reference for an
                earlier link (the robot re-entered meanwhile) is dropped and counted.

        A reference that is not 7 finite values, or beyond the float32 motor range, is a
        PC-side error: the fault ``bad_reference`` is latched.
        """
        if link is not None and link != self.link:
            self.counters["stale_link_references"] += 1
            return
        qa = np.asarray(q, dtype=np.float64)
        qda = np.asarray(qd, dtype=np.float64)
        ok = qa.shape == (N_JOINTS,) and qda.shape == (N_JOINTS,) and bool(
            np.all(np.isfinite(qa)) and np.all(np.isfinite(qda)))
        if ok and self.setup is not None:
            ok = bool(np.all(np.abs(self.setup.scales.to_motor(qa)) < _MAX_MOTOR))
        if not ok:
            self._raise_fault("bad_reference", detail=f"reference {qa.tolist()}")
            return
        self._ref_q = qa.copy()
        self._ref_qd = qda.copy()
        self._ref_fresh = True

    def raise_fault(self, reason: str, detail: str | None = None) -> None:
        """Latch fault ``reason`` (one of ``FAULTS``) from the PC side: drive off (505).

        E.g. the bridge's lockstep deadline for a cycle passed (``late_cycle``). Counted
        like a fault the session found itself.

        Raises:
            C4gError: ``reason`` is not a known fault.
        """
        if reason not in FAULTS:
            raise C4gError(f"unknown C4G fault {reason!r} (known: {', '.join(FAULTS)})")
        self._raise_fault(reason, detail=detail)

    def _raise_fault(self, reason: str, mode: Mode = Mode.DRIVE_OFF,
                     detail: str | None = None) -> None:
        self.counters[reason] += 1
        self.counters["faults"] += 1
        self._raised = reason
        if self._fault_mode is None:
            self.fault = reason
            self.fault_detail = detail
            self._fault_mode = mode
            self.notes.append(("fault", f"{reason}: drive off ({int(mode)})"
                               + (f": {detail}" if detail else "")))

    def _note(self, kind: str, text: str) -> None:
        self.notes.append((kind, text))

    # ------------------------------------------------------------- protocol
    def handle(self, data: bytes, t: float) -> bytes | None:
        """Answer one datagram received at time ``t`` [s]; None: it gets no reply.

        Raises:
            HandshakeError: the handshake is out of order (e.g. init seq not 10).
            PacketLengthError: a datagram has a length no packet has (no reply).
            InitPacketError: the init packet does not fit this robot or config.
        """
        try:
            if self.phase is LinkPhase.RUNNING:
                return self._running(data, t)
            return self._handshake(data)
        except PacketLengthError:
            self.counters["dropped_datagrams"] += 1
            raise
        except C4gError:
            self.counters["handshake_errors"] += 1
            raise

    def _starts_handshake(self, data: bytes) -> bool:
        """Sequence number 1, not the wrap after 0x7FFF: a restarted C4G's first sync."""
        return peek_seq(data) == 1 and self._prev_seq() != SEQ_MAX

    def _prev_seq(self) -> int | None:
        return self._last_seq if self.phase is LinkPhase.RUNNING else None

    def _handshake(self, data: bytes) -> bytes:
        if len(data) == INIT_SIZE:
            return self._init(data)
        axes_in(data)  # length check: 12 + 36 n, n <= 20
        if _is_client_restart(data):
            self._restart()
            self.phase, self._direct = LinkPhase.INIT, True
            self._note("handshake", "client restart (506): waiting for the init packet")
            return echo(data)
        if peek_seq(data) == 1:  # a (new) handshake begins: its counts afresh
            self._restart(first_sync=True)
            return echo(data, SYNC_REPLY_SIZE)
        if self.phase is LinkPhase.INIT:
            self._restart()
            raise HandshakeError(f"expected the {INIT_SIZE}-byte init packet after "
                                 f"{SYNC_BEFORE_INIT} syncs, got {len(data)} bytes (seq "
                                 f"{peek_seq(data)}): waiting for a new handshake")
        self._syncs += 1
        if self.phase is LinkPhase.SYNC and self._syncs >= SYNC_BEFORE_INIT:
            self.phase = LinkPhase.INIT
        elif self.phase is LinkPhase.POST_SYNC and self._syncs >= SYNC_AFTER_INIT:
            self._open_link()
        return echo(data, SYNC_REPLY_SIZE)

    def _init(self, data: bytes) -> bytes:
        init = InitPacket.unpack(data)
        if init.seq != INIT_SEQ:
            raise HandshakeError(f"init packet with sequence number {init.seq}, expected 10")
        setup = setup_from_init(init, self.cfg)
        direct = self._direct or self._syncs == 0 or self.phase is LinkPhase.RUNNING
        self.setup, self.init = setup, init
        if setup.sample_time_ms != self.cfg.sample_time_ms:
            self._note("init", f"sampleTime {setup.sample_time_ms} ms, configured "
                       f"{self.cfg.sample_time_ms} ms: the C4G's is used")
        self._note("init", f"init packet: {setup.n_axes} open axes, joint slots "
                   f"{list(setup.index)}, sampleTime {setup.sample_time_ms} ms, version "
                   f"{'.'.join(map(str, init.version))}, open modes "
                   f"{list(init.open_mode[self.cfg.arm - 1])}, "
                   f"{'client restart' if direct else 'full handshake'}")
        if direct:  # client restart: the cycles follow at once
            self._open_link()
        else:
            self.phase, self._syncs = LinkPhase.POST_SYNC, 0
        return echo(data)

    def _open_link(self) -> None:
        self._new_link()
        self.phase = LinkPhase.RUNNING
        self.counters["links"] += 1
        self.link += 1  # references computed for the old link are stale from here

    def _running(self, data: bytes, t: float) -> bytes | None:
        setup = self.setup
        if setup is None:  # pragma: no cover - RUNNING implies an init packet
            raise HandshakeError("running without an init packet")
        if len(data) == INIT_SIZE:  # a new link, directly
            self.counters["restarts"] += 1
            return self._init(data)
        # (a length that is not 12 + 36 n raises PacketLengthError in _is_client_restart)
        if _is_client_restart(data) or self._starts_handshake(data):
            self.counters["restarts"] += 1
            return self._handshake(data)
        if len(data) != cycle_size(setup.n_axes):
            raise PacketLengthError(f"cycle packet of {len(data)} bytes, expected "
                                    f"{cycle_size(setup.n_axes)} ({setup.n_axes} axes)")
        if self._last_reply is not None and peek_seq(data) == self._last_seq:
            self.counters["duplicates"] += 1  # the same cycle again: the same answer
            return self._last_reply
        reply = self._cycle(C4gPacket.unpack(data, setup.n_axes), t, setup)
        self._last_reply = reply
        return reply

    def _cycle(self, pkt: C4gPacket, t: float, setup: LinkSetup) -> bytes:
        self._raised = None
        self._check_timing(pkt.header.seq, t)
        self._steps = self._c4g_steps(pkt.header.seq, t, setup)
        self._last_seq, self._last_t = pkt.header.seq, t
        status = pkt.header.status[self.cfg.arm - 1]
        drive_on_edge = status == DRIVE_ON and self._status is not None \
            and self._status != DRIVE_ON
        if status != DRIVE_ON and (self._status is None or self._status == DRIVE_ON):
            self.counters["drive_off"] += 1
            self._note("link", f"drives off (status {status}): answering the measured pose")
        elif drive_on_edge:
            self.counters["drive_on"] += 1
            self._note("link", "drives on: re-entering at the measured pose")
        self._status = status
        if drive_on_edge and self.faulted:
            self._note("link", f"drive on after {self.fault}: fault cleared")
            self.clear_fault()
        q, qd, bad = self._sample(pkt, setup)
        if bad is not None:
            self._raise_fault("bad_sample", detail=bad)
        if self._ref_q is not None and not self._ref_fresh and self._engaged:
            self.counters["stale_reference"] += 1  # answered with the previous cycle's
            if self.cfg.require_fresh_reference:
                self._raise_fault("no_reference", detail="no new reference since the "
                                  "previous cycle")
        self._check_following(pkt, q, status)
        reply = self._reply(pkt, q, status)
        self._ref_fresh = False
        self.last_cycle = Cycle(self.cycles, t, pkt, q, qd, reply, self._raised, self.link,
                                self._engaged and not self.faulted)
        self.counters["cycles"] += 1
        return reply.pack()

    def _sample(self, pkt: C4gPacket, setup: LinkSetup) -> tuple[Arr, Arr, str | None]:
        """Joint positions and rates of a packet, and what is wrong with it (None: fine)."""
        pos = np.array([pkt.axes[i].actualPosition for i in setup.index])
        vel = np.array([pkt.axes[i].actualVelocity for i in setup.index])
        with np.errstate(all="ignore"):
            q, qd = setup.scales.to_si(pos), setup.scales.rate_to_si(vel)
        lim, tol = self.limits, self.cfg.sample_margin
        modes = [pkt.axes[i].mode for i in setup.index]
        with np.errstate(invalid="ignore"):
            pos_ok = np.isfinite(pos) & (q >= lim.q_min - tol) & (q <= lim.q_max + tol)
            vel_ok = np.isfinite(vel) & (np.abs(qd) <= self.cfg.sample_speed_factor * lim.qd_max)
        wrong: list[str] = []
        if not (pos_ok.all() and vel_ok.all() and all(m in KNOWN_MODES for m in modes)):
            for j, i in enumerate(setup.index):  # say what is wrong, field by field
                name = f"{JOINT_NAMES[j]} (slot {i})"
                if modes[j] not in KNOWN_MODES:
                    wrong.append(f"{name} mode={modes[j]}: not a C4G Open mode")
                if not pos_ok[j]:
                    wrong.append(f"{name} actualPosition={float(pos[j])!r} rot ({q[j]:.6g} SI), "
                                 f"outside [{lim.q_min[j] - tol:.4g}, {lim.q_max[j] + tol:.4g}]")
                if not vel_ok[j]:
                    wrong.append(f"{name} actualVelocity={float(vel[j])!r} rot/s ({qd[j]:.6g} SI), "
                                 f"beyond {self.cfg.sample_speed_factor} x {lim.qd_max[j]:.4g}")
        bad = "; ".join(wrong) if wrong else None
        if bad is not None:
            last = self._q_valid if self._q_valid is not None else self._cmd_q
            q_out = last.copy() if last is not None else np.clip(
                np.nan_to_num(q), lim.q_min, lim.q_max)
            return q_out, np.zeros(N_JOINTS), bad
        self._q_valid = q.copy()
        return q, qd, None

    def _c4g_steps(self, seq: int, t: float, setup: LinkSetup) -> int:
        """C4G sample times since the previous cycle: the sequence step, at most the time's.

        A gap of n sequence numbers is n cycles of the C4G's clock; bounded by the receive
        times (plus one), so a sequence number that jumps alone allows no jump.
        """
        if self._last_seq is None or self._last_t is None:
            return 1
        step = seq - self._last_seq if seq > self._last_seq else SEQ_MAX - self._last_seq + seq
        elapsed = max(t - self._last_t, 0.0) / (setup.sample_time_ms / 1000.0)
        return max(1, min(step, math.floor(elapsed + 0.5) + 1))

    def _check_timing(self, seq: int, t: float) -> None:
        if self._last_seq is None or self._last_t is None or self.setup is None:
            return
        if seq != next_seq(self._last_seq):
            self.counters["seq_gaps"] += 1
            if self.cfg.check_sequence:
                self._raise_fault("missed_cycle", detail=f"seq {seq} after {self._last_seq}")
        late = self.setup.late_ms
        gap_ms = (t - self._last_t) * 1000.0
        if late is not None and gap_ms > late:
            self._raise_fault("late_cycle", detail=f"{gap_ms:.1f} ms after the previous "
                              f"cycle (bound {late:g} ms)")

    def _check_following(self, pkt: C4gPacket, q: Arr, status: int) -> None:
        setup = self.setup
        if self.faulted or self._last_target is None or setup is None or status != DRIVE_ON:
            return
        checked = np.array([pkt.axes[i].mode in CHECKED_MODES for i in setup.index])
        err = np.abs(q - self._last_target)
        over = checked & (err > setup.following_error)
        if np.any(over):
            j = int(np.argmax(over))
            self._raise_fault("following_error", Mode.FOLLOWING_ERROR,
                              detail=f"{JOINT_NAMES[j]} |actual - target| = {err[j]:.4g} > "
                              f"{setup.following_error[j]:.4g}")

    def _reply(self, pkt: C4gPacket, q: Arr, status: int) -> PcPacket:
        setup = self.setup
        if setup is None:  # pragma: no cover - set by the init
            raise HandshakeError("no link setup")
        header = self._header(pkt.header.seq, pkt.header.functionality)
        if self._cmd_q is None:
            self._cmd_q = q.copy()
        if self._fault_mode is not None:
            return self._fault_reply(header, setup.n_axes)
        modes = [a.mode if self._mode_request is None else self._mode_request
                 for a in pkt.axes]
        engaged = status == DRIVE_ON and all(modes[i] in FOLLOWING_MODES for i in setup.index)
        if not engaged:  # the command follows the robot: nothing to re-enter from
            if self._engaged and status == DRIVE_ON:  # (drives off: noted in _cycle)
                held = sorted({modes[i] for i in setup.index} - FOLLOWING_MODES)
                self._note("link", f"axes in mode {', '.join(map(str, held))} "
                           f"({'; '.join(MODE_ROLES[m].meaning for m in held if m in MODE_ROLES)})"
                           ": the command tracks the measured pose")
            self._engaged = False
            self._cmd_q, self._cmd_v = q.copy(), np.zeros(N_JOINTS)
            self._last_target = None
            self._drop_reference()
        elif not self._engaged:  # (re-)entry: hold the measured pose, drop older references
            self._engaged = True
            self.link += 1
            self._cmd_q, self._cmd_v = q.copy(), np.zeros(N_JOINTS)
            self._hold = np.array([a.actualPosition for a in pkt.axes], dtype=np.float64)
            self._drop_reference()
            self._note("link", f"link {self.link} engaged: holding the measured position "
                       f"{np.round(q, 5).tolist()}")
        else:
            self._gate(setup)
        hold = self._hold if self._hold is not None else np.array(
            [a.actualPosition for a in pkt.axes], dtype=np.float64)
        target = hold.copy()  # [motor rot] per packet index
        rate = np.zeros(setup.n_axes)  # [motor rot/s]
        idx = list(setup.index)
        target[idx] = setup.scales.to_motor(self._cmd_q)
        rate[idx] = setup.scales.rate_to_motor(self._cmd_v)
        axes = tuple(self._axis_out(a, m, float(target[i]), float(rate[i]))
                     for i, (a, m) in enumerate(zip(pkt.axes, modes, strict=True)))
        self._last_target = self._cmd_q.copy() if engaged else None
        return PcPacket(header, axes)

    def _gate(self, setup: LinkSetup) -> None:
        """Move the command towards the reference within the limits (module doc)."""
        if self._cmd_q is None:  # pragma: no cover - set in _reply
            return
        q_des = self._cmd_q if self._ref_q is None else self._ref_q
        v_des = np.zeros(N_JOINTS) if self._ref_q is None else self._ref_qd
        dt = setup.sample_time_ms / 1000.0 * self._steps  # the C4G's time since the last
        q, v = slew(self._cmd_q, self._cmd_v, q_des, v_des, dt, self.limits)
        if self._ref_q is not None and float(np.max(np.abs(q - self._ref_q))) > 1e-9:
            self.counters["gate_limited"] += 1
        self._cmd_q, self._cmd_v = q, v

    def _fault_reply(self, header: Header, n_axes: int) -> PcPacket:
        self._engaged = False
        self._last_target = None
        hold = self._hold if self._hold is not None else np.zeros(n_axes)
        setup = self.setup
        target = hold.copy()
        if setup is not None and self._cmd_q is not None:
            target[list(setup.index)] = setup.scales.to_motor(self._cmd_q)
        mode = int(self._fault_mode or Mode.DRIVE_OFF)
        return PcPacket(header, tuple(AxisOut(mode, float(target[i])) for i in range(n_axes)))

    def _axis_out(self, a: AxisIn, mode: int, target: float, rate: float) -> AxisOut:
        """One axis of the answer, by what ``mode`` means (:data:`MODE_ROLES`)."""
        role = MODE_ROLES.get(mode)
        answer = "zero" if role is None else role.answer
        if answer == "echo":
            return AxisOut(mode, *a.floats())
        if answer == "command":
            return AxisOut(mode, target, rate) if self._engaged else AxisOut(
                mode, a.actualPosition)
        if answer == "pose":  # an absolute target that moves nothing: where the axis is
            return AxisOut(mode, a.actualPosition)
        return AxisOut(mode)

    def _header(self, seq: int, functionality: tuple[int, int, int, int]) -> Header:
        status = [0, 0, 0, 0]
        if self._exit:
            status[self.cfg.arm - 1] = EXIT_FROM_OPEN
        return Header(next_seq(seq), (status[0], status[1], status[2], status[3]),
                      functionality)

    def drive_off_reply(self, data: bytes) -> bytes | None:
        """505 on every axis of a cycle packet of this link (after a PC-side exception)."""
        setup = self.setup
        seq = peek_seq(data)
        if setup is None or seq is None or len(data) != cycle_size(setup.n_axes):
            return None
        header = Header(next_seq(seq), (0, 0, 0, 0), (0, 0, 0, 0))
        return self._fault_reply(header, setup.n_axes).pack()


def _is_client_restart(data: bytes) -> bool:
    """Every axis of a 12 + 36 n packet in mode 506 (read without parsing the floats)."""
    n = axes_in(data)
    return n > 0 and all(struct.unpack_from("<i", data, 12 + 36 * i)[0] == Mode.CLIENT_RESTART
                         for i in range(n))


class RateLimitedLog:
    """At most ``burst`` log lines of a kind every ``period_s``; lines held back are counted."""

    def __init__(self, log: logging.Logger, period_s: float = 1.0, burst: int = 5) -> None:
        """Log to ``log``."""
        self.log = log
        self.period_s = period_s
        self.burst = burst
        self._window: dict[str, tuple[float, int]] = {}  # kind -> (window start, lines)
        self._held: dict[str, int] = {}

    def emit(self, kind: str, text: str, now: float, level: int = logging.WARNING) -> None:
        """Log ``text`` unless ``burst`` lines of ``kind`` were logged in this window."""
        start, n = self._window.get(kind, (-math.inf, 0))
        if now - start >= self.period_s:
            start, n = now, 0
        if n >= self.burst:
            self._held[kind] = self._held.get(kind, 0) + 1
            self._window[kind] = (start, n)
            return
        self._window[kind] = (start, n + 1)
        held = self._held.pop(kind, 0)
        log_event(self.log, level, f"C4G {kind}: {text}",
                  **({"suppressed_before": held} if held else {}))


_NOTE_LEVEL = {"fault": logging.WARNING, "error": logging.WARNING, "dropped": logging.WARNING,
               "internal": logging.ERROR}


class C4gServer:
    """The UDP server around a :class:`C4gSession`: one thread answers every packet.

    Thread-safe: the socket thread and the callers share the session under one lock; a
    condition is notified on every answered packet. While a link runs and its C4G was heard
    within ``cfg.peer_timeout_s``, datagrams from any other address are dropped and counted
    (``foreign_datagrams``). Every handshake or packet error, fault and link event is logged
    with its reason (at most one line of a kind a second). No exception leaves the socket
    thread: an unexpected one latches ``internal_error`` (505 on every axis) and the server
    keeps answering.
    """

    def __init__(
        self, cfg: C4gConfig | None = None, clock: Callable[[], float] = time.monotonic,
        stamp_clock: Callable[[], float] = time.time, lim: JointLimits | None = None,
        log: logging.Logger | None = None,
    ) -> None:
        """Build the session; ``clock`` times the cycles, ``stamp_clock`` stamps the samples."""
        self.cfg = cfg or C4gConfig()
        self.session = C4gSession(self.cfg, lim)
        self.clock = clock
        self.stamp_clock = stamp_clock
        self.errors: list[str] = []  # handshake and packet errors, newest last (at most 100)
        self.last_stamp = 0.0  # [s] stamp_clock at the newest running cycle
        self.foreign = 0  # datagrams dropped because they came from another address
        self.internal_errors = 0
        self._logs = RateLimitedLog(log or _log)
        self._peer: tuple[str, int] | None = None
        self._peer_t = -math.inf
        self._realtime = False
        self._cond = threading.Condition()
        self._stop = threading.Event()
        self._sock: socket.socket | None = None
        self._thread: threading.Thread | None = None

    @property
    def address(self) -> tuple[str, int]:
        """The bound (host, port).

        Raises:
            C4gError: the server is not started.
        """
        if self._sock is None:
            raise C4gError("C4G server not started")
        host, port = self._sock.getsockname()[:2]
        return str(host), int(port)

    def start(self, realtime: bool = False) -> tuple[str, int]:
        """Bind the port and start answering; returns the bound address.

        ``realtime``: the answering thread asks for SCHED_FIFO at ``cfg.realtime_priority``
        (the real robot; not in lockstep or in tests of the session).
        """
        self._realtime = realtime
        sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        sock.bind((self.cfg.host, self.cfg.port))
        sock.settimeout(self.cfg.recv_timeout_s)
        self._sock = sock
        self._stop.clear()
        self._thread = threading.Thread(target=self._loop, name="c4g-server", daemon=True)
        self._thread.start()
        return self.address

    def stop(self) -> None:
        """Stop the thread and close the socket."""
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=5.0)
        if self._sock is not None:
            self._sock.close()
        self._thread = None

    def __enter__(self) -> C4gServer:
        self.start()
        return self

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                 tb: TracebackType | None) -> None:
        self.stop()

    def set_reference(self, q: npt.ArrayLike, qd: npt.ArrayLike, link: int | None = None) -> None:
        """Reference [m, rad] for the answer to the next C4G packet (of link ``link``)."""
        with self._cond:
            self.session.set_reference(q, qd, link)

    def raise_fault(self, reason: str, detail: str | None = None) -> None:
        """Latch a PC-side fault (:meth:`C4gSession.raise_fault`): answers drive off."""
        with self._cond:
            self.session.raise_fault(reason, detail)
            notes, self.session.notes = self.session.notes, []
        for kind, text in notes:
            self._logs.emit(kind, text, self.clock(), _NOTE_LEVEL.get(kind, logging.INFO))

    def session_cycles(self) -> int:
        """Running cycles answered so far (over all handshakes)."""
        with self._cond:
            return self.session.cycles

    def fault(self) -> str | None:
        """The latched fault of the session, None when the link is fine."""
        with self._cond:
            return self.session.fault if self.session.faulted else None

    def counters(self) -> dict[str, int]:
        """A copy of the session's cycle and fault counters, and the server's own."""
        with self._cond:
            return {**self.session.counters, "foreign_datagrams": self.foreign,
                    "internal_errors": self.internal_errors}

    def fault_detail(self) -> str | None:
        """What the latched fault was about (field and value, timing), None if none."""
        with self._cond:
            return self.session.fault_detail if self.session.faulted else None

    def latest(self) -> tuple[Cycle | None, float]:
        """The newest running cycle and its stamp [s]."""
        with self._cond:
            return self.session.last_cycle, self.last_stamp

    def wait_cycles(self, n: int, timeout_s: float) -> Cycle:
        """Block until ``n`` running cycles were answered; returns the newest.

        Raises:
            C4gTimeoutError: fewer than ``n`` cycles within ``timeout_s``.
        """
        with self._cond:
            ok = self._cond.wait_for(lambda: self.session.cycles >= n, timeout=timeout_s)
            cycle = self.session.last_cycle
            if not ok or cycle is None:
                raise C4gTimeoutError(
                    f"C4G cycle {n - 1} not received within {timeout_s} s (phase"
                    f" {self.session.phase.value}, {self.session.cycles} cycles so far):"
                    " is the C4G (or the emulator) running and in open mode?")
            return cycle

    def _loop(self) -> None:
        sock = self._sock
        if sock is None:  # pragma: no cover - started by start()
            return
        if self._realtime and self.cfg.realtime_priority is not None:
            try_realtime(self._logs.log, priority=self.cfg.realtime_priority)
        while not self._stop.is_set():
            try:
                data, addr = sock.recvfrom(4096)
            except TimeoutError:
                continue
            except OSError:  # closed under us
                break
            reply = self._answer(data, addr)
            if reply is not None:
                try:
                    sock.sendto(reply, addr)
                except OSError as exc:  # e.g. the C4G's address unreachable for a moment
                    self._logs.emit("send", f"cannot answer {addr}: {exc}", self.clock())

    def _answer(self, data: bytes, addr: tuple[str, int]) -> bytes | None:
        """The reply to one datagram (None: none), under the lock; logs what it noted."""
        t = self.clock()
        reply: bytes | None = None
        with self._cond:
            session = self.session
            if (addr != self._peer and session.phase is LinkPhase.RUNNING
                    and t - self._peer_t < self.cfg.peer_timeout_s):
                self.foreign += 1
                session.notes.append(("dropped", f"{len(data)} bytes from {addr[0]}:{addr[1]}"
                                      f", not the C4G of the running link"))
            else:
                before = session.cycles
                try:
                    reply = session.handle(data, t)
                    self._peer, self._peer_t = addr, t
                except PacketLengthError as exc:
                    session.notes.append(("dropped", f"{exc} (no reply)"))
                    self._error(str(exc))
                except C4gError as exc:
                    session.notes.append(("error", f"{exc}"))
                    self._error(str(exc))
                except Exception as exc:  # a bug in the PC side must stop the robot, not the link
                    self.internal_errors += 1
                    session.notes.append(("internal", f"{type(exc).__name__}: {exc}"))
                    if session.phase is LinkPhase.RUNNING:
                        session.raise_fault("internal_error", f"{type(exc).__name__}: {exc}")
                        reply = session.drive_off_reply(data)
                if session.cycles > before:
                    self.last_stamp = self.stamp_clock()
            notes, session.notes = session.notes, []
            self._cond.notify_all()
        for kind, text in notes:
            self._logs.emit(kind, text, t, _NOTE_LEVEL.get(kind, logging.INFO))
        return reply

    def _error(self, text: str) -> None:
        self.errors.append(text)
        del self.errors[:-100]
