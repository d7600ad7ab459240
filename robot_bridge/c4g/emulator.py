"""A C4G emulator: the controller's side of C4G Open as a UDP client.

It performs the handshake (9 sync packets, the init packet with seq 10 and its constants,
2 sync packets; or, after a client restart, a 506 packet and the init packet directly,
then the cycles), speaking the public packet layout (docs/design.md section 4),
then sends one packet per :meth:`C4gEmulator.step` with its axes' actual positions and
applies the PC's absolute-position targets. Its axes are a joint model of its own
(:class:`ServoAxes`, a second-order servo with velocity and acceleration limits) or the
simulator (:class:`SimAxes`, fed by :class:`EmulatorHandler` from ``sim_joint_sensor``).

Faults for tests (:meth:`C4gEmulator.inject`): a late cycle (the packet is held back by
``late_delay_s``), a missing cycle (its sequence number is skipped, nothing is sent), a
corrupted packet (one byte short), a following error (an offset on one joint's reported
position from then on).
"""

from __future__ import annotations

import socket
import threading
import time
from enum import Enum
from typing import Protocol

import numpy as np
import numpy.typing as npt

from robot_bridge.c4g.config import EmulatorConfig
from robot_bridge.c4g.packets import (
    DRIVE_ON,
    EXIT_FROM_OPEN,
    FIELD_FLOAT32,
    FIELD_INT32,
    FIELDS_PER_AXIS,
    INIT_SIZE,
    MAX_ARMS,
    MAX_AXES_PER_ARM,
    NOT_OPEN,
    SYNC_REPLY_SIZE,
    AxisIn,
    C4gError,
    C4gPacket,
    C4gTimeoutError,
    Header,
    InitPacket,
    Mode,
    PcPacket,
    cycle_size,
    next_seq,
    peek_seq,
)
from robot_bridge.c4g.units import JointScales
from schemas.base import Message
from schemas.keys import Keys
from schemas.robot import JointCommand, JointState
from services.handler import Emitter, ServiceHandler, Sub
from services.robot.description import RobotConfig, limits

Arr = npt.NDArray[np.float64]

N_JOINTS = 7
PACKET_INDEX: tuple[int, ...] = (6, 0, 1, 2, 3, 4, 5)
"""Packet index of each joint [track, j1..j6]: j1..j6 are axes 1-6 of arm 1, the track 7."""

SIM_FOLLOWING_ERROR: tuple[float, ...] = (0.08, 0.4, 0.4, 0.4, 0.4, 0.4, 0.4)
"""Following-error bounds [m, rad x6] of the emulator backed by the simulator: its 25 Hz
servo lags the bridge's reference by up to 0.029 m (track) and 0.25 rad (j3, seed 2) in
normal catches with the MuJoCo backend (seeds 0-7), above the protocol defaults."""

_POSITION_MODES = frozenset({Mode.POS_VEL_FFW, Mode.ABS_POSITION})
_STOP_MODES = frozenset({Mode.DRIVE_OFF, Mode.FOLLOWING_ERROR})


class Fault(Enum):
    """Faults the emulator can inject into its next cycle(s)."""

    LATE = "late"
    MISSING = "missing"
    CORRUPT = "corrupt"
    FOLLOWING_ERROR = "following_error"


class Axes(Protocol):
    """What the emulated controller drives: joints in SI, order [track, j1..j6]."""

    def actual(self) -> tuple[Arr, Arr]:
        """Positions [m, rad] and velocities [m/s, rad/s] now."""
        ...

    def command(self, q: Arr, qd: Arr) -> None:
        """Follow this target from now on."""
        ...

    def advance(self, dt: float) -> None:
        """Move on by ``dt`` [s]."""
        ...


class ServoAxes:
    """Independent second-order position servos: qdd = wn^2 (q_t - q) - 2 zeta wn qd.

    The acceleration is clipped to ``qdd_max`` and the velocity to ``qd_max``; each period
    is integrated in ``substeps`` semi-implicit Euler steps. A ramp at speed v is followed
    with a steady lag of 2 zeta v / wn.
    """

    def __init__(self, q0: npt.ArrayLike, wn: float = 80.0, zeta: float = 1.0,
                 qd_max: npt.ArrayLike | None = None, qdd_max: npt.ArrayLike | None = None,
                 substeps: int = 4) -> None:
        """Start at rest at ``q0``; limits default to the robot's (services.robot)."""
        _, _, qd_lim, qdd_lim = limits(RobotConfig())
        self.q = np.array(q0, dtype=np.float64)
        self.qd = np.zeros_like(self.q)
        self.target = self.q.copy()
        self.wn, self.zeta, self.substeps = wn, zeta, substeps
        self.qd_max = np.asarray(qd_lim if qd_max is None else qd_max, dtype=np.float64)
        self.qdd_max = np.asarray(qdd_lim if qdd_max is None else qdd_max, dtype=np.float64)

    def actual(self) -> tuple[Arr, Arr]:
        """Positions and velocities now (copies)."""
        return self.q.copy(), self.qd.copy()

    def command(self, q: Arr, qd: Arr) -> None:
        """New position target (the velocity target is not used by a position servo)."""
        self.target = np.array(q, dtype=np.float64)

    def advance(self, dt: float) -> None:
        """Integrate the servos over ``dt`` [s]."""
        h = dt / self.substeps
        for _ in range(self.substeps):
            qdd = self.wn**2 * (self.target - self.q) - 2.0 * self.zeta * self.wn * self.qd
            qdd = np.clip(qdd, -self.qdd_max, self.qdd_max)
            self.qd = np.clip(self.qd + h * qdd, -self.qd_max, self.qd_max)
            self.q = self.q + h * self.qd


class SimAxes:
    """Axes backed by the simulator: actual values from its encoders, targets kept to publish.

    Targets are kept inside the robot's position and velocity limits, as the controller's
    own drive limits would: this also absorbs the float32 rounding of the wire (a target
    at exactly the velocity limit comes back a few 1e-8 above it).
    """

    def __init__(self) -> None:
        """No sample and no target yet; limits are the robot's (services.robot)."""
        self.q: Arr | None = None
        self.qd: Arr = np.zeros(N_JOINTS)
        self.target: Arr | None = None
        self.target_qd: Arr = np.zeros(N_JOINTS)
        self.q_min, self.q_max, self.qd_max, _ = (
            np.asarray(a, dtype=np.float64) for a in limits(RobotConfig()))

    def measure(self, q: npt.ArrayLike, qd: npt.ArrayLike) -> None:
        """Take an encoder sample [m, rad], [m/s, rad/s]."""
        self.q = np.array(q, dtype=np.float64)
        self.qd = np.array(qd, dtype=np.float64)

    def actual(self) -> tuple[Arr, Arr]:
        """The newest encoder sample.

        Raises:
            C4gError: no sample yet.
        """
        if self.q is None:
            raise C4gError("no joint sample from the simulator yet")
        return self.q.copy(), self.qd.copy()

    def command(self, q: Arr, qd: Arr) -> None:
        """Keep the target for the simulator (clipped into the limits)."""
        self.target = np.clip(np.asarray(q, dtype=np.float64), self.q_min, self.q_max)
        self.target_qd = np.clip(np.asarray(qd, dtype=np.float64), -self.qd_max, self.qd_max)

    def advance(self, dt: float) -> None:
        """Nothing: the simulator advances itself."""


def emulator_init(cfg: EmulatorConfig, scales: JointScales) -> InitPacket:
    """The init packet (seq 10) of a 7-axis arm 1: j1..j6 = axes 1-6, the track axis 7.

    Every other axis of every arm is not open (open mode -1, axis map 0xFF).
    """
    def grid(fill: float) -> list[list[float]]:
        return [[fill] * MAX_AXES_PER_ARM for _ in range(MAX_ARMS)]

    amap = [[NOT_OPEN] * MAX_AXES_PER_ARM for _ in range(MAX_ARMS)]
    omode = [[-1] * MAX_AXES_PER_ARM for _ in range(MAX_ARMS)]
    tx, cal, fe, cur = grid(0.0), grid(0.0), grid(0.0), grid(0.0)
    fe_rot = scales.rate_to_motor(cfg.following_error)  # [motor rot]
    for j, idx in enumerate(PACKET_INDEX):
        ax = idx  # logical axis (0-based) equals the packet index for this arm
        amap[0][ax], omode[0][ax] = idx, cfg.mode
        tx[0][ax], cal[0][ax], fe[0][ax] = cfg.tx_rate[j], cfg.calibration[j], float(fe_rot[j])
        cur[0][ax] = 10.0

    def frozen(g: list[list[float]]) -> tuple[tuple[float, ...], ...]:
        return tuple(tuple(r) for r in g)

    return InitPacket(
        seq=10, n_fields_per_packet=3 + FIELDS_PER_AXIS * N_JOINTS,
        n_fields_per_axis=FIELDS_PER_AXIS, n_axes_open=N_JOINTS,
        open_mode=tuple(tuple(r) for r in omode),
        field_types=(FIELD_INT32, FIELD_INT32, FIELD_INT32, FIELD_INT32)
        + (FIELD_FLOAT32,) * 8,
        sample_time_ms=cfg.sample_time_ms, axis_map=tuple(tuple(r) for r in amap),
        calibration=frozen(cal), current_limit=frozen(cur), version=(1, 0, 0),
        kin_infl_coeff=frozen(grid(0.0)), tx_rate=frozen(tx), following_error=frozen(fe),
    )


class C4gEmulator:
    """The emulated controller: UDP client to a :class:`~robot_bridge.c4g.server.C4gServer`."""

    def __init__(self, cfg: EmulatorConfig, server: tuple[str, int], axes: Axes,
                 track_m_per_rev: float = 0.2) -> None:
        """Open a socket towards ``server``; nothing is sent before :meth:`handshake`."""
        self.cfg = cfg
        self.axes = axes
        self.scales = JointScales.build(cfg.tx_rate, cfg.calibration, [True] + [False] * 6,
                                        track_m_per_rev)
        self.init = emulator_init(cfg, self.scales)
        self.dt = cfg.sample_time_ms / 1000.0  # [s]
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.settimeout(cfg.reply_timeout_s)
        self.sock.connect(server)
        self.seq = 0
        self.connected = False
        self.drive_on = True
        self.exit_requested = False
        self.last_reply: PcPacket | None = None
        self.offset = np.zeros(N_JOINTS)  # [m, rad] injected error on reported positions
        self._pending: set[Fault] = set()
        self._target_rot = np.zeros(N_JOINTS)  # [motor rot] per packet index
        self._target_rate = np.zeros(N_JOINTS)  # [motor rot/s]

    def close(self) -> None:
        """Close the socket."""
        self.sock.close()

    # ------------------------------------------------------------ handshake
    def _exchange(self, data: bytes, size: int) -> bytes:
        self.sock.send(data)
        try:
            reply = self.sock.recv(4096)
        except TimeoutError as e:
            raise C4gTimeoutError(
                f"no answer to packet seq {peek_seq(data)} within {self.cfg.reply_timeout_s} s"
                " (is the PC server running?)") from e
        if len(reply) != size or peek_seq(reply) != next_seq(peek_seq(data) or 0):
            raise C4gError(f"bad answer: {len(reply)} bytes (expected {size}), seq"
                           f" {peek_seq(reply)} for {peek_seq(data)}")
        return reply

    def _packet(self, seq: int, mode: int, status: int) -> C4gPacket:
        q, qd = self.axes.actual()
        pos = self.scales.to_motor(q + self.offset)
        vel = self.scales.rate_to_motor(qd)
        axes: list[AxisIn] = [AxisIn(mode)] * N_JOINTS
        for j, idx in enumerate(PACKET_INDEX):
            axes[idx] = AxisIn(mode, float(self._target_rot[idx]), float(self._target_rate[idx]),
                               float(pos[j]), float(vel[j]))
        return C4gPacket(Header(seq, (status, 0, 0, 0)), tuple(axes))

    def handshake(self, client_restart: bool = False) -> None:
        """Open the link: 9 sync, init (seq 10), 2 sync; or (client restart) 506, init.

        Raises:
            C4gTimeoutError: the PC does not answer.
            C4gError: an answer has the wrong size or sequence number.
        """
        q, _ = self.axes.actual()
        hold = self.scales.to_motor(q)
        for j, idx in enumerate(PACKET_INDEX):
            self._target_rot[idx] = hold[j]
        if client_restart:
            restart = self._packet(next_seq(self.seq), Mode.CLIENT_RESTART, DRIVE_ON).pack()
            self._exchange(restart, len(restart))
        else:
            for s in range(1, 10):
                self._exchange(self._packet(s, Mode.MONITOR, DRIVE_ON).pack(), SYNC_REPLY_SIZE)
        self._exchange(self.init.pack(), INIT_SIZE)
        self.seq = 10
        if not client_restart:  # after a client restart the cycles follow the init at once
            for s in (11, 12):
                self._exchange(self._packet(s, Mode.MONITOR, DRIVE_ON).pack(), SYNC_REPLY_SIZE)
            self.seq = 12
        self.connected = True
        self.drive_on = True

    # ---------------------------------------------------------------- cycles
    def inject(self, fault: Fault, joint: int = 1, offset: float | None = None) -> None:
        """Inject ``fault`` into the next cycle (a following error stays until cleared).

        Args:
            fault: which fault.
            joint: joint index [track, j1..j6] of a following error.
            offset: [m, rad] error added to that joint's position (default 3 x its bound).
        """
        if fault is Fault.FOLLOWING_ERROR:
            self.offset[joint] = 3.0 * self.cfg.following_error[joint] if offset is None \
                else offset
        else:
            self._pending.add(fault)

    def clear_following_error(self) -> None:
        """Report true positions again."""
        self.offset[:] = 0.0

    def step(self) -> PcPacket | None:
        """One cycle: send the actual positions, apply the answer, advance the axes.

        Returns:
            The PC's answer, None when the cycle was dropped (missing-cycle fault).

        Raises:
            C4gError: not connected, or a bad answer.
            C4gTimeoutError: the PC does not answer.
        """
        if not self.connected:
            raise C4gError("emulator not connected: call handshake() first")
        self.seq = next_seq(self.seq)
        if Fault.MISSING in self._pending:
            self._pending.discard(Fault.MISSING)
            self.axes.advance(self.dt)
            return None
        status = DRIVE_ON if self.drive_on else 0
        data = self._packet(self.seq, self.cfg.mode, status).pack()
        if Fault.CORRUPT in self._pending:
            self._pending.discard(Fault.CORRUPT)
            data = data[:-1]
        if Fault.LATE in self._pending:
            self._pending.discard(Fault.LATE)
            threading.Event().wait(self.cfg.late_delay_s)  # the fault itself, not a sync
        reply = PcPacket.unpack(self._exchange(data, cycle_size(N_JOINTS)), N_JOINTS)
        self._apply(reply)
        self.axes.advance(self.dt)
        return reply

    def _apply(self, reply: PcPacket) -> None:
        self.last_reply = reply
        if reply.header.status[0] == EXIT_FROM_OPEN:
            self.exit_requested = True
        if any(a.mode in _STOP_MODES for a in reply.axes):
            self.drive_on = False
        if not self.drive_on:
            q, _ = self.axes.actual()
            self.axes.command(q, np.zeros(N_JOINTS))  # brake where it is
            return
        if all(a.mode in _POSITION_MODES for a in reply.axes):
            for i, a in enumerate(reply.axes):
                self._target_rot[i] = a.targetPosition
                self._target_rate[i] = a.targetVelocity
            idx = list(PACKET_INDEX)
            self.axes.command(self.scales.to_si(self._target_rot[idx]),
                              self.scales.rate_to_si(self._target_rate[idx]))

    def run(self, stop: threading.Event, cycles: int | None = None) -> None:
        """Real-time loop: one :meth:`step` per sample time until ``stop`` (or ``cycles``)."""
        deadline = time.monotonic()
        n = 0
        while not stop.is_set() and (cycles is None or n < cycles):
            self.step()
            n += 1
            deadline += self.dt
            stop.wait(max(0.0, deadline - time.monotonic()))


class EmulatorHandler(ServiceHandler):
    """The emulator as a lockstep participant, its axes being the MuJoCo robot.

    Each tick sends the C4G packet of the step with the simulator's encoder sample and
    publishes the target the PC answered with on ``sim_joint_ref``. It must tick before
    the bridge waits for the cycle (an earlier round, or its own process in the same round).

    Every episode after the first opens the link anew (client restart: 506, init, 2 sync)
    at its first tick: the simulator put the robot back home, which no open-mode session
    could follow, and a drive-off of the last episode is cleared on both sides.
    """

    name = "c4g_emulator"
    rounds = (0,)

    def __init__(self, cfg: EmulatorConfig, keys: Keys, server: tuple[str, int],
                 track_m_per_rev: float = 0.2) -> None:
        """Open the socket; the handshake runs at the first tick with a sample."""
        self.keys = keys
        self.axes = SimAxes()
        self.emulator = C4gEmulator(cfg, server, self.axes, track_m_per_rev)
        self.handshakes = 0

    def subscriptions(self) -> list[Sub]:
        """The simulator's encoder stream."""
        return [Sub(self.keys.sim_joint_sensor, JointState)]

    def on_message(self, key: str, msg: Message, payload: bytes | None) -> None:
        """Keep the newest encoder sample."""
        if isinstance(msg, JointState):
            self.axes.measure(msg.q, msg.qd)

    def reset(self, episode: int) -> None:
        """A new episode: the link is opened again at the next tick (robot back home)."""
        self.emulator.connected = False
        self.axes.target = None

    def on_tick(self, step: int, t: float, rnd: int, out: Emitter) -> None:
        """Send this step's C4G packet and publish the answered target."""
        if self.axes.q is None:
            return
        if not self.emulator.connected:
            self.emulator.handshake(client_restart=self.handshakes > 0)
            self.handshakes += 1
        self.emulator.step()
        target = self.axes.target
        if target is not None:
            out.emit(self.keys.sim_joint_ref, JointCommand, stamp=t, step=step,
                     q_ref=tuple(float(x) for x in target),
                     qd_ref=tuple(float(x) for x in self.axes.target_qd))

    def counters(self) -> dict[str, int]:
        """Whether the emulated drives are on, and how often the link was opened."""
        return {"drive_on": int(self.emulator.drive_on), "handshakes": self.handshakes}

    def close(self) -> None:
        """Close the emulator's socket."""
        self.emulator.close()
