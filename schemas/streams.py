"""Who writes and who reads every stream of the bus: the one table access derives from.

Each :class:`Stream` names a key (its tail under ``bc/<robot>/``), the identities that
*write* it and those that *read* it. What writing and reading mean depends on its kind:

- ``pubsub``: writers put and delete, readers declare subscribers;
- ``query``: writers declare the queryable and reply, readers query;
- ``token``: writers declare the liveliness token, readers query and watch liveliness.

The routers' access control (:mod:`ballcatch.security`) is generated from this table, with
default deny and an allow rule per identity for exactly these keys; every node rejects a
message whose claimed source is not one of the stream's writers (:mod:`services.node`).
``tests/schemas/test_streams.py`` checks the table against each service's subscriptions.
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass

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


@dataclass(frozen=True)
class Stream:
    """One key of the bus, who writes it and who reads it.

    ``read_tail``: the key the readers declare when it is wider than ``tail`` (a family
    such as ``health/*``); None: ``tail`` itself.
    """

    tail: str
    writers: tuple[str, ...]
    readers: tuple[str, ...]
    kind: str = PUBSUB
    read_tail: str | None = None

    def key(self, robot: str = "*") -> str:
        """The written key expression (``*``: any robot)."""
        return f"bc/{robot}/{self.tail}"

    def read_key(self, robot: str = "*") -> str:
        """The key expression the readers declare."""
        return f"bc/{robot}/{self.read_tail or self.tail}"


def _data() -> list[Stream]:
    return [
        Stream("clock/tick", (SIM,), PARTICIPANTS),
        Stream(CAMERA_FRAME_TAIL, (SIM, VISION), (VISION, DASHBOARD)),  # vision: a real camera
        Stream("camera/roi", (VISION,), (SIM, VISION)),
        Stream("vision/ball", (VISION,), (ESTIMATOR, CONTROLLER, DASHBOARD)),
        Stream("vision/pitcher", (VISION,), (ESTIMATOR, CONTROLLER, DASHBOARD)),
        Stream("estimator/estimate", (ESTIMATOR,), (VISION, CONTROLLER, SIM, DASHBOARD)),
        Stream("robot/joint_state", (BRIDGE,), (VISION, ESTIMATOR, CONTROLLER, DASHBOARD)),
        Stream("robot/joint_cmd", (CONTROLLER,), (BRIDGE,)),
        Stream("hand/cmd", (CONTROLLER,), (BRIDGE,)),
        Stream("hand/state", (SIM,), ()),
        Stream("controller/status", (CONTROLLER,), (SIM, DASHBOARD, OPERATOR)),
        Stream("sim/joint_sensor", (SIM,), (BRIDGE, C4G_EMULATOR, OPERATOR)),
        Stream("sim/joint_ref", (BRIDGE, C4G_EMULATOR), (SIM,)),
        Stream("sim/hand_ref", (BRIDGE,), (SIM,)),
        Stream("sim/truth", (SIM,), (DASHBOARD, OPERATOR)),
        Stream("sim/throw_result", (SIM,), (DASHBOARD, OPERATOR)),
        Stream("sim/throw", (SIM,), (OPERATOR,), QUERY),
        # the link's round trip, measured by tests/deploy/test_netns.py between two hosts
        Stream("test/echo", (OPERATOR,), (OPERATOR,), QUERY),
    ]


def _own() -> list[Stream]:
    out: list[Stream] = []
    for p in PARTICIPANTS:
        out.append(Stream(f"clock/ack/{p}", (p,), (SIM, OPERATOR)))
    for n in NODES:
        out.append(Stream(f"health/{n}", (n,), (OPERATOR,), read_tail="health/*"))
        out.append(Stream(f"time/sync/{n}", (n,), (VISION,), QUERY))
    for n in (*NODES, DASHBOARD):
        out.append(Stream(f"alive/{n}", (n,), (SIM, OPERATOR), TOKEN, read_tail="alive/*"))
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
    parts = key.split("/", 2)
    if len(parts) != 3 or parts[0] != "bc":
        return None
    s = stream(parts[2])
    return None if s is None else s.writers


def of_identity(name: str, streams: Iterable[Stream] = STREAMS) -> list[Stream]:
    """The streams ``name`` writes or reads."""
    return [s for s in streams if name in s.writers or name in s.readers]
