"""Who writes and who reads every stream of the bus: the one table access derives from.

Each :class:`Stream` names a key (its tail under ``bc/<robot>/``), the identities that
*write* it and those that *read* it, its message type and its QoS class. What writing and
reading mean depends on its kind:

- ``pubsub``: writers put and delete, readers declare subscribers;
- ``query``: writers declare the queryable and reply, readers query;
- ``token``: writers declare the liveliness token, readers query and watch liveliness.

The routers' access control (:mod:`ballcatch.security`) is generated from this table, with
default deny and an allow rule per identity for exactly these keys; every node rejects a
message whose claimed source is not one of the stream's writers (:mod:`services.node`).
The message types ``ballcatch topics`` decodes with (:data:`ballcatch.topics.MESSAGE_TYPES`)
and each publisher's QoS (:func:`services.qos.qos_for`) are read from it too.
``tests/schemas/test_streams.py`` checks the table against each service's subscriptions and
against :class:`schemas.keys.Keys`.
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass

from schemas.base import Message
from schemas.camera import CameraFrameHeader, RoiRequest
from schemas.clock import ClockTick, LockstepAck
from schemas.estimate import TrajectoryEstimate
from schemas.health import ControllerStatus, ServiceHealth
from schemas.robot import HandCommand, HandState, JointCommand, JointState
from schemas.throw import ThrowResult
from schemas.truth import GroundTruth
from schemas.vision import BallMeasurement, PitcherHandState

SIM, BRIDGE, VISION, ESTIMATOR = "sim", "bridge", "vision", "estimator"
CONTROLLER, DASHBOARD, C4G_EMULATOR = "controller", "dashboard", "c4g_emulator"
OPERATOR = "operator"

IDENTITIES = (SIM, BRIDGE, VISION, ESTIMATOR, CONTROLLER, DASHBOARD, C4G_EMULATOR, OPERATOR)
"""Every identity: the services, plus ``operator``: the person at the lab, who starts throws
(``ballcatch throw``, the launcher's injection) and watches the run (health, acks, the
simulator's sensors and truth, the controller's status: what ``tests/deploy/test_netns.py``
and ``ballcatch endurance`` observe). It writes no stream the robot obeys."""

PARTICIPANTS = (BRIDGE, VISION, ESTIMATOR, CONTROLLER, C4G_EMULATOR)
"""Lockstep participants: they read the ticks and acknowledge each round."""

NODES = (SIM, BRIDGE, VISION, ESTIMATOR, CONTROLLER, C4G_EMULATOR)
"""Services run by ``services.process``/the simulator's node: health reports, a time server."""

VISION_PC = (VISION,)
"""The services on the vision PC (the paper's split; ``ballcatch up --role vision-pc``): the
camera is attached to it; everything else runs on the control PC."""

CAMERA_FRAME_TAIL = "camera/frame"
"""The camera's frames (the simulator's, or a real camera's through the vision service)."""

PUBSUB, QUERY, TOKEN = "pubsub", "query", "token"
KINDS = (PUBSUB, QUERY, TOKEN)

CONTROL, FRAMES, DATA = "control", "frames", "data"
QOS_CLASSES = (CONTROL, FRAMES, DATA)
"""QoS classes (:mod:`services.qos`): ``control`` (express, BLOCK, REAL_TIME: the control
chain and its state), ``frames`` (camera frames: DROP in real time, BLOCK in lockstep),
``data`` (BLOCK at DATA priority: everything else)."""


@dataclass(frozen=True)
class Stream:
    """One key of the bus, who writes it and who reads it.

    ``message``: the type of what is published (a frame: its header, in the attachment);
    None for queries and tokens. ``qos``: its QoS class (:data:`QOS_CLASSES`).
    ``read_tail``: the key the readers declare when it is wider than ``tail`` (a family
    such as ``health/*``); None: ``tail`` itself. ``family``: the pattern that names every
    stream of its family (``clock/ack/*``: one stream per participant); None: ``tail``.
    """

    tail: str
    writers: tuple[str, ...]
    readers: tuple[str, ...]
    message: type[Message] | None = None
    qos: str = DATA
    kind: str = PUBSUB
    read_tail: str | None = None
    family: str | None = None

    @property
    def pattern(self) -> str:
        """The tail, or the pattern of its family (``health/*``)."""
        return self.family or self.tail

    def key(self, robot: str = "*") -> str:
        """The written key expression (``*``: any robot)."""
        return f"bc/{robot}/{self.tail}"

    def read_key(self, robot: str = "*") -> str:
        """The key expression the readers declare."""
        return f"bc/{robot}/{self.read_tail or self.tail}"


def _data() -> list[Stream]:
    return [
        Stream("clock/tick", (SIM,), PARTICIPANTS, ClockTick, CONTROL),
        *_acks(),
        # vision writes frames too: a real camera's
        Stream(CAMERA_FRAME_TAIL, (SIM, VISION), (VISION, DASHBOARD), CameraFrameHeader, FRAMES),
        Stream("camera/roi", (VISION,), (SIM, VISION), RoiRequest),
        Stream("vision/ball", (VISION,), (ESTIMATOR, CONTROLLER, DASHBOARD), BallMeasurement,
               CONTROL),
        Stream("vision/pitcher", (VISION,), (ESTIMATOR, CONTROLLER, DASHBOARD),
               PitcherHandState, CONTROL),
        Stream("estimator/estimate", (ESTIMATOR,), (VISION, CONTROLLER, SIM, DASHBOARD),
               TrajectoryEstimate, CONTROL),
        Stream("robot/joint_state", (BRIDGE,), (VISION, ESTIMATOR, CONTROLLER, DASHBOARD),
               JointState, CONTROL),
        Stream("robot/joint_cmd", (CONTROLLER,), (BRIDGE,), JointCommand, CONTROL),
        Stream("hand/cmd", (CONTROLLER,), (BRIDGE,), HandCommand, CONTROL),
        Stream("hand/state", (SIM,), (), HandState, CONTROL),
        Stream("controller/status", (CONTROLLER,), (SIM, DASHBOARD, OPERATOR), ControllerStatus),
        Stream("sim/joint_sensor", (SIM,), (BRIDGE, C4G_EMULATOR, OPERATOR), JointState, CONTROL),
        Stream("sim/joint_ref", (BRIDGE, C4G_EMULATOR), (SIM,), JointCommand, CONTROL),
        Stream("sim/hand_ref", (BRIDGE,), (SIM,), HandCommand, CONTROL),
        Stream("sim/truth", (SIM,), (DASHBOARD, OPERATOR), GroundTruth),
        Stream("sim/throw_result", (SIM,), (DASHBOARD, OPERATOR), ThrowResult),
        Stream("sim/throw", (SIM,), (OPERATOR,), kind=QUERY),
        # the link's round trip, measured by tests/deploy/test_netns.py between two hosts
        Stream("test/echo", (OPERATOR,), (OPERATOR,), kind=QUERY),
    ]


def _acks() -> list[Stream]:
    return [Stream(f"clock/ack/{p}", (p,), (SIM, OPERATOR), LockstepAck, CONTROL,
                   family="clock/ack/*") for p in PARTICIPANTS]


def _own() -> list[Stream]:
    out: list[Stream] = []
    for n in NODES:
        out.append(Stream(f"health/{n}", (n,), (OPERATOR,), ServiceHealth,
                          read_tail="health/*", family="health/*"))
        out.append(Stream(f"time/sync/{n}", (n,), (VISION,), kind=QUERY, family="time/sync/*"))
    for n in (*NODES, DASHBOARD):
        out.append(Stream(f"alive/{n}", (n,), (SIM, OPERATOR), kind=TOKEN, read_tail="alive/*",
                          family="alive/*"))
    return out


STREAMS: tuple[Stream, ...] = tuple(_data() + _own())
"""Every stream of the bus."""


def stream(tail: str) -> Stream | None:
    """The stream whose key tail is ``tail`` (``robot/joint_cmd``), or None."""
    for s in STREAMS:
        if s.tail == tail:
            return s
    return None


def writers_of(key: str) -> tuple[str, ...] | None:
    """The writers of a concrete key ``bc/<robot>/<tail>``; None when it is not in the table."""
    s = stream_of_key(key)
    return None if s is None else s.writers


def stream_of_key(key: str) -> Stream | None:
    """The stream of a concrete key ``bc/<robot>/<tail>``, or None."""
    parts = key.split("/", 2)
    if len(parts) != 3 or parts[0] != "bc":
        return None
    return stream(parts[2])


def of_identity(name: str, streams: Iterable[Stream] = STREAMS) -> list[Stream]:
    """The streams ``name`` writes or reads."""
    return [s for s in streams if name in s.writers or name in s.readers]
