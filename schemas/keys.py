"""Key expressions of every stream, namespaced per robot: ``bc/<robot>/...``.

One place names them all, so a topic is spelled once. ``Keys("smartsix").joint_state``
gives ``bc/smartsix/robot/joint_state``. Each key is a stream of :data:`schemas.streams.STREAMS`
(or a wildcard over one of its families), and each stream has its key here
(``tests/schemas/test_streams.py`` checks both ways).
"""

from __future__ import annotations

import re
from dataclasses import dataclass

from schemas.errors import ConfigError

_ROBOT_NAME = re.compile(r"^[a-z][a-z0-9_\-]{0,31}$")


@dataclass(frozen=True)
class Keys:
    """All key expressions for one robot."""

    robot: str = "smartsix"

    def __post_init__(self) -> None:
        """Reject robot names that would break the key space."""
        if not _ROBOT_NAME.match(self.robot):
            raise ConfigError(f"robot name {self.robot!r} must match {_ROBOT_NAME.pattern}")

    def _k(self, tail: str) -> str:
        return f"bc/{self.robot}/{tail}"

    # time
    @property
    def clock_tick(self) -> str:
        """Lockstep ticks from the simulator."""
        return self._k("clock/tick")

    def clock_ack(self, participant: str) -> str:
        """Acknowledgement of one lockstep participant."""
        return self._k(f"clock/ack/{participant}")

    @property
    def clock_ack_all(self) -> str:
        """Wildcard over all acknowledgements."""
        return self._k("clock/ack/*")

    def time_sync(self, server: str) -> str:
        """NTP-style clock offset queryable of one host's service."""
        return self._k(f"time/sync/{server}")

    # camera and vision
    @property
    def camera_frame(self) -> str:
        """Camera frames: header as attachment, pixels as payload."""
        return self._k("camera/frame")

    @property
    def camera_roi(self) -> str:
        """ROI requests from the vision service to the camera."""
        return self._k("camera/roi")

    @property
    def ball(self) -> str:
        """Ball measurements."""
        return self._k("vision/ball")

    @property
    def pitcher(self) -> str:
        """Pitcher-hand state."""
        return self._k("vision/pitcher")

    # estimator
    @property
    def estimate(self) -> str:
        """Trajectory estimates with catch point."""
        return self._k("estimator/estimate")

    # robot
    @property
    def joint_state(self) -> str:
        """Joint state from the robot bridge (every 2 ms)."""
        return self._k("robot/joint_state")

    @property
    def joint_cmd(self) -> str:
        """Joint commands from the controller to the robot bridge."""
        return self._k("robot/joint_cmd")

    @property
    def hand_cmd(self) -> str:
        """Hand commands from the controller."""
        return self._k("hand/cmd")

    @property
    def hand_state(self) -> str:
        """Hand state from the simulator / hand driver."""
        return self._k("hand/state")

    @property
    def controller_status(self) -> str:
        """Controller phase and diagnostics."""
        return self._k("controller/status")

    # simulator (the robot's "hardware" side in simulation)
    @property
    def sim_joint_sensor(self) -> str:
        """Simulated joint encoders, read by the bridge's MuJoCo backend."""
        return self._k("sim/joint_sensor")

    @property
    def sim_joint_ref(self) -> str:
        """Joint references from the bridge's MuJoCo backend to the simulated servos."""
        return self._k("sim/joint_ref")

    @property
    def sim_hand_ref(self) -> str:
        """Hand command forwarded by the bridge to the simulated hand."""
        return self._k("sim/hand_ref")

    @property
    def truth(self) -> str:
        """Ground truth (judging and dashboard only)."""
        return self._k("sim/truth")

    @property
    def throw(self) -> str:
        """Queryable: inject a throw and get its result."""
        return self._k("sim/throw")

    @property
    def throw_result(self) -> str:
        """Published result of every throw."""
        return self._k("sim/throw_result")

    # housekeeping
    @property
    def echo(self) -> str:
        """Queryable: the link's round trip between two hosts (tests/deploy/test_netns.py)."""
        return self._k("test/echo")

    def health(self, service: str) -> str:
        """Health of one service."""
        return self._k(f"health/{service}")

    @property
    def health_all(self) -> str:
        """Wildcard over all health reports."""
        return self._k("health/*")

    def alive(self, service: str) -> str:
        """Liveliness token of one service."""
        return self._k(f"alive/{service}")

    @property
    def alive_all(self) -> str:
        """Wildcard over all liveliness tokens."""
        return self._k("alive/*")
