"""The PC side of C4G Open: a pure protocol state machine and a thin UDP server around it.

:class:`C4gSession` takes each packet's bytes (and its receive time) and returns the reply's
bytes; it does no I/O and reads no clock. Its phases (DESIGN.md section 4):

1. ``SYNC``: after a C4G restart, 9 sync packets are each echoed (seq + 1) at 732 bytes;
   an init packet as the very first packet is the client-restart path (mode 506), where the
   init packet comes directly;
2. ``INIT``: the init packet must carry sequence number 10; it is echoed (seq + 1);
3. ``POST_SYNC``: 2 more sync packets are echoed at 732 bytes;
4. ``RUNNING``: every cycle packet is answered with seq + 1, each axis in the mode it came in
   (unless the PC requests one); absolute-position targets come from the latest reference.
   A packet whose axes are all in mode 506 (client restart) goes back to ``INIT``.

Faults in ``RUNNING`` are counted and latched until :meth:`C4gSession.clear_fault` (or a new
handshake): from then on every axis is answered with 505 (drive off), or 508 when the fault
was a following error (on every axis too). Faults: ``wrong_length``, ``missed_cycle`` (a gap
in the C4G's sequence numbers, our assumption that it counts up by one per cycle),
``late_cycle`` (more than ``late_cycle_ms`` after the previous packet), ``no_reference`` (no
new reference since the previous answer, once the first one arrived), ``bad_reference``
(not 7 finite values) and ``following_error`` (|actual - last target| above the bound on an
axis in mode 1 or 4 while the arm's status is DRIVE_ON). Before the first reference the
joints hold the position of the first cycle. Handshake violations raise (and restart the
handshake) since there is nothing to drive off yet.
"""

from __future__ import annotations

import socket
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
    FIELDS_PER_AXIS,
    INIT_SIZE,
    MAX_OPEN_AXES,
    NOT_OPEN,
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
    echo,
    next_seq,
    peek_seq,
)
from robot_bridge.c4g.units import JointScales

Arr = npt.NDArray[np.float64]

N_JOINTS = 7
SYNC_BEFORE_INIT = 9
SYNC_AFTER_INIT = 2
INIT_SEQ = 10
POSITION_MODES = frozenset({Mode.POS_VEL_FFW, Mode.ABS_POSITION,
                            Mode.STANDBY_POS_VEL_FFW, Mode.STANDBY_ABS_POSITION})
CHECKED_MODES = frozenset({Mode.POS_VEL_FFW, Mode.ABS_POSITION})
FAULTS = ("wrong_length", "missed_cycle", "late_cycle", "no_reference", "bad_reference",
          "following_error")
_MAX_MOTOR = 1.0e7  # [rot] beyond this a float32 target is meaningless


class Phase(Enum):
    """Where the session is in the protocol."""

    SYNC = "sync"
    INIT = "init"
    POST_SYNC = "post_sync"
    RUNNING = "running"


@dataclass(frozen=True)
class LinkSetup:
    """What the init packet fixed for the session."""

    n_axes: int  # open axes in every cycle packet
    index: tuple[int, ...]  # packet index of each joint, order [track, j1..j6]
    scales: JointScales  # per joint
    following_error: Arr  # [m, rad] per joint
    sample_time_ms: int


def logical_axes(cfg: C4gConfig) -> tuple[int, ...]:
    """Logical axis (0-based, on ``cfg.arm``) of each joint in order [track, j1..j6]."""
    return (cfg.track_axis - 1, 0, 1, 2, 3, 4, 5)


def setup_from_init(init: InitPacket, cfg: C4gConfig) -> LinkSetup:
    """Check the init packet and derive the joint map, scales and bounds.

    TxRate and calibration come from the init packet; where its TxRate is 0 the config's
    pair is used. Following-error bounds [motor rot] in the init packet are used where
    non-zero and ``cfg.use_init_following_error``; otherwise the config's bounds.

    Raises:
        InitPacketError: inconsistent counts or axis map, a joint not in open mode, or a
            sample time other than the configured one.
    """
    n = init.n_axes_open
    if init.n_fields_per_axis != FIELDS_PER_AXIS:
        raise InitPacketError(f"{init.n_fields_per_axis} fields per axis, expected 9")
    if not 0 < n <= MAX_OPEN_AXES:
        raise InitPacketError(f"{n} axes in open mode, expected 1..{MAX_OPEN_AXES}")
    used = [i for row in init.axis_map for i in row if i != NOT_OPEN]
    if sorted(used) != list(range(n)):
        raise InitPacketError(f"axis map uses packet indices {sorted(used)}, expected 0..{n - 1}")
    if init.sample_time_ms != cfg.sample_time_ms:
        raise InitPacketError(
            f"sampleTime {init.sample_time_ms} ms, configured {cfg.sample_time_ms} ms")
    row = init.axis_map[cfg.arm - 1]
    axes = logical_axes(cfg)
    missing = [ax + 1 for ax in axes if row[ax] == NOT_OPEN]
    if missing:
        raise InitPacketError(f"arm {cfg.arm} logical axes {missing} are not in open mode")
    tx = [init.tx_rate[ax] if init.tx_rate[ax] != 0.0 else cfg.tx_rate[i]
          for i, ax in enumerate(axes)]
    cal = [init.calibration[ax] if init.tx_rate[ax] != 0.0 else cfg.calibration[i]
           for i, ax in enumerate(axes)]
    scales = JointScales.build(tx, cal, [True] + [False] * 6, cfg.track_m_per_rev)
    fe_init = scales.rate_to_si(np.abs([init.following_error[ax] for ax in axes]))
    fe = np.where(cfg.use_init_following_error & (fe_init > 0.0), fe_init,
                  np.asarray(cfg.following_error, dtype=np.float64))
    return LinkSetup(n, tuple(row[ax] for ax in axes), scales, fe, init.sample_time_ms)


@dataclass(frozen=True)
class Cycle:
    """One answered cycle packet."""

    index: int  # running cycles answered before this one
    t: float  # [s] receive time (the caller's clock)
    packet: C4gPacket
    q: Arr  # [m, rad] actual positions, order [track, j1..j6]
    qd: Arr  # [m/s, rad/s] actual velocities
    reply: PcPacket
    fault: str | None  # fault raised by this cycle, None if none


class C4gSession:
    """The protocol of one C4G link, bytes in, bytes out (no I/O, no clock)."""

    def __init__(self, cfg: C4gConfig | None = None) -> None:
        """Wait for the first sync packet (or, on a client restart, the init packet)."""
        self.cfg = cfg or C4gConfig()
        self.counters: dict[str, int] = {"cycles": 0, "faults": 0, "handshake_errors": 0,
                                         "stale_reference": 0, "restarts": 0,
                                         **{f: 0 for f in FAULTS}}
        self.last_cycle: Cycle | None = None
        self._mode_request: int | None = None
        self._exit = False
        self._raised: str | None = None  # fault raised during the current cycle
        self._restart()

    # ----------------------------------------------------------------- state
    def _restart(self) -> None:
        self.phase = Phase.SYNC
        self.init: InitPacket | None = None
        self.setup: LinkSetup | None = None
        self._syncs = 0
        self._new_link()

    def _new_link(self) -> None:
        self.fault: str | None = None
        self._fault_mode: Mode | None = None
        self._last_seq: int | None = None
        self._last_t: float | None = None
        self._ref_q: Arr | None = None
        self._ref_qd: Arr = np.zeros(N_JOINTS)
        self._ref_fresh = False
        self._hold: Arr | None = None  # [motor rot] per packet index, first running cycle
        self._last_target: Arr | None = None  # [m, rad] joint targets of the last answer

    @property
    def faulted(self) -> bool:
        """A fault is latched: every axis is answered with 505 (or 508)."""
        return self._fault_mode is not None

    @property
    def cycles(self) -> int:
        """Running cycles answered so far (over all handshakes)."""
        return self.counters["cycles"]

    def clear_fault(self) -> None:
        """Unlatch the fault; the reference must be sent anew (the robot holds until then)."""
        self.fault = None
        self._fault_mode = None
        self._ref_q = None
        self._ref_fresh = False
        self._last_target = None
        self._hold = None

    def request_mode(self, mode: int | None) -> None:
        """Answer every axis in ``mode`` (None: in the mode each axis came in)."""
        self._mode_request = None if mode is None else int(Mode(mode))

    def request_exit(self) -> None:
        """Set EXIT_FROM_OPEN in the arm's status byte of every following answer."""
        self._exit = True

    def set_reference(self, q: npt.ArrayLike, qd: npt.ArrayLike) -> None:
        """The joint reference [m, rad], [m/s, rad/s] the next answer targets.

        A reference that is not 7 finite values, or beyond the float32 motor range, is a
        PC-side error: the fault ``bad_reference`` is latched.
        """
        qa = np.asarray(q, dtype=np.float64)
        qda = np.asarray(qd, dtype=np.float64)
        ok = qa.shape == (N_JOINTS,) and qda.shape == (N_JOINTS,) and bool(
            np.all(np.isfinite(qa)) and np.all(np.isfinite(qda)))
        if ok and self.setup is not None:
            ok = bool(np.all(np.abs(self.setup.scales.to_motor(qa)) < _MAX_MOTOR))
        if not ok:
            self._raise_fault("bad_reference")
            return
        self._ref_q = qa.copy()
        self._ref_qd = qda.copy()
        self._ref_fresh = True

    def raise_fault(self, reason: str) -> None:
        """Latch fault ``reason`` (one of ``FAULTS``) from the PC side: drive off (505).

        E.g. the bridge's lockstep deadline for a cycle passed (``late_cycle``). Counted
        like a fault the session found itself; cleared by :meth:`clear_fault` or a new
        handshake.

        Raises:
            C4gError: ``reason`` is not a known fault.
        """
        if reason not in FAULTS:
            raise C4gError(f"unknown C4G fault {reason!r} (known: {', '.join(FAULTS)})")
        self._raise_fault(reason)

    def _raise_fault(self, reason: str, mode: Mode = Mode.DRIVE_OFF) -> None:
        self.counters[reason] += 1
        self.counters["faults"] += 1
        self._raised = reason
        if self._fault_mode is None:
            self.fault = reason
            self._fault_mode = mode

    # ------------------------------------------------------------- protocol
    def handle(self, data: bytes, t: float) -> bytes:
        """Answer one packet received at time ``t`` [s].

        Raises:
            HandshakeError: the handshake is out of order (e.g. init seq not 10).
            PacketLengthError: a handshake packet has the wrong length.
            InitPacketError: the init packet does not fit this robot or config.
        """
        if self.phase is Phase.RUNNING:
            return self._cycle(data, t)
        try:
            return self._handshake(data)
        except C4gError:
            self.counters["handshake_errors"] += 1
            self._restart()
            raise

    def _handshake(self, data: bytes) -> bytes:
        if len(data) == INIT_SIZE:
            if self.phase is Phase.SYNC and self._syncs == 0:  # client restart: init directly
                self.phase = Phase.INIT
            if self.phase is not Phase.INIT:
                raise HandshakeError(
                    f"init packet in phase {self.phase.value} after {self._syncs} sync packets"
                    f" (expected after {SYNC_BEFORE_INIT})")
            return self._init(data)
        if self.phase is Phase.INIT:
            raise PacketLengthError(f"expected the {INIT_SIZE}-byte init packet, got {len(data)}")
        axes_in(data)  # length check
        if _is_client_restart(data):
            self.phase, self._syncs = Phase.INIT, 0
            return echo(data)
        self._syncs += 1
        if self.phase is Phase.SYNC and self._syncs == SYNC_BEFORE_INIT:
            self.phase = Phase.INIT
        elif self.phase is Phase.POST_SYNC and self._syncs == SYNC_AFTER_INIT:
            self.phase = Phase.RUNNING
        return echo(data, SYNC_REPLY_SIZE)

    def _init(self, data: bytes) -> bytes:
        init = InitPacket.unpack(data)
        if init.seq != INIT_SEQ:
            raise HandshakeError(f"init packet with sequence number {init.seq}, expected 10")
        self.setup = setup_from_init(init, self.cfg)
        self.init = init
        self._new_link()
        self.phase, self._syncs = Phase.POST_SYNC, 0
        return echo(data)

    def _cycle(self, data: bytes, t: float) -> bytes:
        setup = self.setup
        if setup is None:  # pragma: no cover - RUNNING implies an init packet
            raise HandshakeError("running without an init packet")
        try:
            pkt = C4gPacket.unpack(data, setup.n_axes)
        except PacketLengthError:
            self._raise_fault("wrong_length")
            seq = peek_seq(data)
            seq = seq if seq is not None else (self._last_seq or 0)
            return self._drive_off_reply(seq, setup.n_axes)
        if _is_client_restart(data):
            self.phase, self._syncs = Phase.INIT, 0
            return echo(data)
        if self._is_new_handshake(pkt):  # the C4G was restarted: its sync packets again
            self.counters["restarts"] += 1
            self._restart()
            return self._handshake(data)
        self._raised = None
        self._check_timing(pkt.header.seq, t)
        self._last_seq, self._last_t = pkt.header.seq, t
        pos = np.array([pkt.axes[i].actualPosition for i in setup.index])
        vel = np.array([pkt.axes[i].actualVelocity for i in setup.index])
        q, qd = setup.scales.to_si(pos), setup.scales.rate_to_si(vel)
        if self._hold is None:
            self._hold = np.array([a.actualPosition for a in pkt.axes])
        if self._ref_q is not None and not self._ref_fresh:
            self.counters["stale_reference"] += 1  # answered with the previous cycle's
            if self.cfg.require_fresh_reference:
                self._raise_fault("no_reference")
        self._check_following(pkt, q)
        reply = self._reply(pkt)
        self._ref_fresh = False
        self.last_cycle = Cycle(self.cycles, t, pkt, q, qd, reply, self._raised)
        self.counters["cycles"] += 1
        return reply.pack()

    def _is_new_handshake(self, pkt: C4gPacket) -> bool:
        """Sequence number 1, every axis in monitor mode, and not the wrap after 0x7FFF.

        A restarted C4G (power cycle, its open-mode program restarted) begins the full
        handshake again while this side is still running the old link.
        """
        return (pkt.header.seq == 1 and self._last_seq != SEQ_MAX
                and all(a.mode == Mode.MONITOR for a in pkt.axes))

    def _check_timing(self, seq: int, t: float) -> None:
        if self._last_seq is None or self._last_t is None:
            return
        if self.cfg.check_sequence and seq != next_seq(self._last_seq):
            self._raise_fault("missed_cycle")
        late = self.cfg.late_cycle_ms
        if late is not None and (t - self._last_t) * 1000.0 > late:
            self._raise_fault("late_cycle")

    def _check_following(self, pkt: C4gPacket, q: Arr) -> None:
        setup = self.setup
        if self.faulted or self._last_target is None or setup is None:
            return
        if pkt.header.status[self.cfg.arm - 1] != DRIVE_ON:
            return
        checked = np.array([pkt.axes[i].mode in CHECKED_MODES for i in setup.index])
        err = np.abs(q - self._last_target)
        if np.any(checked & (err > setup.following_error)):
            self._raise_fault("following_error", Mode.FOLLOWING_ERROR)

    def _reply(self, pkt: C4gPacket) -> PcPacket:
        setup = self.setup
        hold = self._hold
        if setup is None or hold is None:  # pragma: no cover - set by _cycle
            raise HandshakeError("no link setup")
        header = self._header(pkt.header.seq, pkt.header.functionality)
        if self._fault_mode is not None:
            self._last_target = None
            return PcPacket(header, tuple(AxisOut(int(self._fault_mode), float(hold[i]))
                                          for i in range(setup.n_axes)))
        target = hold.copy()  # [motor rot] per packet index
        rate = np.zeros(setup.n_axes)  # [motor rot/s]
        if self._ref_q is not None:
            target[list(setup.index)] = setup.scales.to_motor(self._ref_q)
            rate[list(setup.index)] = setup.scales.rate_to_motor(self._ref_qd)
        axes = tuple(self._axis_out(a, float(target[i]), float(rate[i]))
                     for i, a in enumerate(pkt.axes))
        self._last_target = setup.scales.to_si(target[list(setup.index)])
        return PcPacket(header, axes)

    def _axis_out(self, a: AxisIn, target: float, rate: float) -> AxisOut:
        mode = a.mode if self._mode_request is None else self._mode_request
        if mode == Mode.MONITOR_DEBUG:
            return AxisOut(mode, *a.floats())
        if mode in POSITION_MODES:
            return AxisOut(mode, target, rate)
        return AxisOut(mode)

    def _header(self, seq: int, functionality: tuple[int, int, int, int]) -> Header:
        status = [0, 0, 0, 0]
        if self._exit:
            status[self.cfg.arm - 1] = EXIT_FROM_OPEN
        return Header(next_seq(seq), (status[0], status[1], status[2], status[3]),
                      functionality)

    def _drive_off_reply(self, seq: int, n_axes: int) -> bytes:
        hold = self._hold if self._hold is not None else np.zeros(n_axes)
        mode = int(self._fault_mode or Mode.DRIVE_OFF)
        header = self._header(seq, (0, 0, 0, 0))
        return PcPacket(header, tuple(AxisOut(mode, float(hold[i]))
                                      for i in range(n_axes))).pack()


def _is_client_restart(data: bytes) -> bool:
    pkt = C4gPacket.unpack(data)
    return bool(pkt.axes) and all(a.mode == Mode.CLIENT_RESTART for a in pkt.axes)


class C4gServer:
    """The UDP server around a :class:`C4gSession`: one thread answers every packet.

    Thread-safe: the socket thread and the callers share the session under one lock; a
    condition is notified on every answered packet.
    """

    def __init__(
        self, cfg: C4gConfig | None = None, clock: Callable[[], float] = time.monotonic,
        stamp_clock: Callable[[], float] = time.time,
    ) -> None:
        """Build the session; ``clock`` times the cycles, ``stamp_clock`` stamps the samples."""
        self.cfg = cfg or C4gConfig()
        self.session = C4gSession(self.cfg)
        self.clock = clock
        self.stamp_clock = stamp_clock
        self.errors: list[str] = []  # handshake errors, newest last
        self.last_stamp = 0.0  # [s] stamp_clock at the newest running cycle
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

    def start(self) -> tuple[str, int]:
        """Bind the port and start answering; returns the bound address."""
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

    def set_reference(self, q: npt.ArrayLike, qd: npt.ArrayLike) -> None:
        """Reference [m, rad] for the answer to the next C4G packet."""
        with self._cond:
            self.session.set_reference(q, qd)

    def raise_fault(self, reason: str) -> None:
        """Latch a PC-side fault (:meth:`C4gSession.raise_fault`): answers drive off."""
        with self._cond:
            self.session.raise_fault(reason)

    def session_cycles(self) -> int:
        """Running cycles answered so far (over all handshakes)."""
        with self._cond:
            return self.session.cycles

    def fault(self) -> str | None:
        """The latched fault of the session, None when the link is fine."""
        with self._cond:
            return self.session.fault if self.session.faulted else None

    def counters(self) -> dict[str, int]:
        """A copy of the session's cycle and fault counters."""
        with self._cond:
            return dict(self.session.counters)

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
        while not self._stop.is_set():
            try:
                data, addr = sock.recvfrom(4096)
            except TimeoutError:
                continue
            except OSError:  # closed under us
                break
            t = self.clock()
            reply: bytes | None = None
            with self._cond:
                before = self.session.cycles
                try:
                    reply = self.session.handle(data, t)
                except C4gError as e:
                    self.errors.append(str(e))
                if self.session.cycles > before:
                    self.last_stamp = self.stamp_clock()
                self._cond.notify_all()
            if reply is not None:
                sock.sendto(reply, addr)
