"""Configuration of the Comau C4G Open link: the PC server and the C4G emulator.

Joint tuples are in the project's joint order [track, j1..j6] (docs/conventions.md). Transmission
ratios and calibration constants of the real Smart-Six are not public: the defaults below
are plausible values of our own, and on the real link the init packet's values are used.
"""

from __future__ import annotations

from typing import Annotated

from pydantic import Field

from schemas.base import Finite, FrozenModel

JointTuple = Annotated[tuple[Finite, ...], Field(min_length=7, max_length=7)]
PositiveJointTuple = Annotated[
    tuple[Annotated[float, Field(gt=0.0, le=1.0e4)], ...], Field(min_length=7, max_length=7)
]

TX_RATE_DEFAULT: tuple[float, ...] = (10.0, 147.0, 153.0, 141.0, 80.0, 80.0, 50.0)
"""Motor gear rotations per output rotation, [track, j1..j6] (our assumption, not vendor)."""

FOLLOWING_ERROR_DEFAULT: tuple[float, ...] = (0.05, 0.15, 0.15, 0.15, 0.2, 0.2, 0.2)
"""Following-error bounds [m, rad x6]: well above the servo lag at full speed."""


class C4gConfig(FrozenModel):
    """The PC side of C4G Open: socket, timing and the fallbacks for the init constants.

    The track transmission is an assumption (docs/design.md section 4 gives only the rotary
    formula): the formula's output rotation drives a pinion, so
    ``track [m] = (pos - calib) / TxRate * track_m_per_rev``.
    """

    host: str = "0.0.0.0"  # interface the UDP server binds (the dedicated real-time NIC)
    port: Annotated[int, Field(ge=0, le=65535)] = 1000  # UDP port (0: any free, for tests)
    sample_time_ms: Annotated[int, Field(ge=1, le=100)] = 2  # expected C4G cycle [ms]
    late_cycle_ms: Annotated[float, Field(gt=0.0, le=10000.0)] | None = 4.0
    # [ms] a packet later than this after the previous one is a fault (None: no check, lockstep)
    check_sequence: bool = False  # a gap in the C4G's sequence numbers is a fault
    # (off: nothing public says the C4G counts up by one per cycle; gaps are counted anyway)
    require_fresh_reference: bool = True  # after the first reference, one is due every cycle
    following_error: PositiveJointTuple = FOLLOWING_ERROR_DEFAULT  # [m, rad] |actual - target|
    use_init_following_error: bool = True  # prefer the init packet's non-zero bounds
    tx_rate: PositiveJointTuple = TX_RATE_DEFAULT  # used where the init packet's TxRate is 0
    calibration: JointTuple = (0.0,) * 7  # [motor rot] used where the init packet gives 0 TxRate
    track_m_per_rev: Annotated[float, Field(gt=0.0, le=10.0)] = 0.2  # [m] per output rotation
    arm: Annotated[int, Field(ge=1, le=4)] = 1  # arm (1-based) that carries the 7 joints
    track_axis: Annotated[int, Field(ge=7, le=10)] = 7  # logical axis (1-based) of the track
    recv_timeout_s: Annotated[float, Field(gt=0.0, le=5.0)] = 0.05  # socket poll (stop check)
    realtime_priority: Annotated[int, Field(ge=1, le=99)] | None = 80
    # SCHED_FIFO priority of the server's thread and the bridge's loop in real time (None:
    # the normal scheduler); refused without the privilege, which is logged
    peer_timeout_s: Annotated[float, Field(gt=0.0, le=60.0)] = 1.0
    # [s] while the running link's C4G was heard this recently, other senders are dropped
    sample_margin: Annotated[float, Field(ge=0.0, le=1.0)] = 0.1
    # [m, rad] an actual position further than this outside the joint limits is a bad sample
    sample_speed_factor: Annotated[float, Field(ge=1.0, le=10.0)] = 2.0
    # an actual velocity above this x the joint's velocity limit is a bad sample


class EmulatorConfig(FrozenModel):
    """The emulated C4G: its init constants and its joint model (a second-order servo)."""

    sample_time_ms: Annotated[int, Field(ge=1, le=100)] = 2  # cycle sent in the init packet
    tx_rate: PositiveJointTuple = TX_RATE_DEFAULT  # motor rotations per output rotation
    calibration: JointTuple = (1.5, -12.25, 30.5, 7.75, -3.0, 2.5, 0.125)  # [motor rot]
    following_error: PositiveJointTuple = FOLLOWING_ERROR_DEFAULT  # [m, rad] sent as motor rot
    mode: Annotated[int, Field(ge=0, le=600)] = 4  # open mode of every axis (4: absolute)
    servo_wn: Annotated[float, Field(gt=0.0, le=1000.0)] = 80.0  # [rad/s] servo bandwidth
    servo_zeta: Annotated[float, Field(gt=0.0, le=5.0)] = 1.0  # servo damping ratio
    reply_timeout_s: Annotated[float, Field(gt=0.0, le=30.0)] = 2.0  # [s] wait for the PC
    late_delay_s: Annotated[float, Field(ge=0.0, le=10.0)] = 0.3  # [s] injected lateness
    server_host: str = "127.0.0.1"  # the PC's C4G Open server (the bridge) ...
    server_port: Annotated[int, Field(ge=1, le=65535)] = 1000  # ... and its UDP port
    track_m_per_rev: Annotated[float, Field(gt=0.0, le=10.0)] = 0.2  # [m] per output rotation
