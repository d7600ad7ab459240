"""Real-time paths (``--clock wall``): behaviour that lockstep delivery never exercises."""

from __future__ import annotations

import argparse
from typing import Any

import numpy as np
import pytest

from estimator_service.config import EstimatorConfig
from estimator_service.handler import EstimatorHandler
from robot_bridge.config import BridgeConfig
from robot_bridge.handler import BridgeHandler
from robot_bridge.limits import JointLimits
from robot_bridge.mujoco_backend import MujocoBackend
from schemas.keys import Keys
from schemas.robot import JointCommand, JointState
from schemas.vision import BallMeasurement, PitcherHandState
from services.handler import SeqEmitterBase
from services.process import ScaledWallClock, base_parser
from services.robot.kinematics import RobotKinematics
from services.world import WorldConfig

KEYS = Keys("smartsix")


class ListEmitter(SeqEmitterBase):
    """Collects what a handler emits."""

    def __init__(self) -> None:
        super().__init__("test")
        self.sent: list[tuple[str, Any]] = []

    def emit(self, key: str, cls: type, payload: bytes | None = None, **fields: Any) -> Any:
        msg = self.build(key, cls, fields)
        self.sent.append((key, msg))
        return msg

    def on(self, key: str) -> list[Any]:
        return [m for k, m in self.sent if k == key]


def _joint(seq: int, t: float, q: np.ndarray) -> JointState:
    return JointState(source="sim", seq=seq, stamp=t, step=seq, q=tuple(q), qd=(0.0,) * 7)


def test_bridge_acts_once_per_robot_sample_in_real_time() -> None:
    """Woken by commands between two samples, the bridge acts once per sample.

    It neither republishes the joint state nor cycles its limit core (the watchdog counts
    robot cycles, not wake-ups).
    """
    kin = RobotKinematics()
    limits = JointLimits.of(kin)
    h = BridgeHandler(BridgeConfig(), KEYS, limits, kin.home_q, MujocoBackend(KEYS))
    out = ListEmitter()
    h.on_message(KEYS.sim_joint_sensor, _joint(0, 10.0, kin.home_q), None)
    h.on_tick(0, 10.0, -1, out)
    for i in range(3):  # three commands before the next sample
        h.on_message(KEYS.joint_cmd, JointCommand(source="c", seq=i, stamp=10.0, step=i,
                                                  q_ref=tuple(kin.home_q), qd_ref=(0.0,) * 7),
                     None)
        h.on_tick(1 + i, 10.001, -1, out)
    assert len(out.on(KEYS.joint_state)) == 1
    assert len(out.on(KEYS.sim_joint_ref)) == 1
    h.on_message(KEYS.sim_joint_sensor, _joint(1, 10.002, kin.home_q), None)
    h.on_tick(4, 10.002, -1, out)
    assert len(out.on(KEYS.joint_state)) == 2
    assert h.core.counters.watchdog_stops == 0


def test_bridge_reset_acts_on_the_next_sample_again() -> None:
    """After an episode reset the same sample time is acted on (the world restarted)."""
    kin = RobotKinematics()
    limits = JointLimits.of(kin)
    h = BridgeHandler(BridgeConfig(), KEYS, limits, kin.home_q, MujocoBackend(KEYS))
    out = ListEmitter()
    h.on_message(KEYS.sim_joint_sensor, _joint(0, 5.0, kin.home_q), None)
    h.on_tick(0, 5.0, -1, out)
    h.reset(2)
    h.on_tick(1, 5.0, -1, out)
    assert len(out.on(KEYS.joint_state)) == 2


def _ball(seq: int, t: float) -> BallMeasurement:
    return BallMeasurement(source="vision", seq=seq, stamp=t, frame_number=seq, found=True,
                           u=250.0, v=187.5, x_n=0.0, y_n=0.0, radius_px=5.0, confidence=1.0,
                           processing_s=0.001,
                           roi={"x0": 0, "y0": 0, "w": 150, "h": 150})


def test_estimator_waits_for_the_joint_state_of_a_measurement_in_real_time() -> None:
    """A measurement newer than every joint state waits for it in real time.

    It is kept, not rejected, until the joint state of its exposure arrives; lockstep
    ticks (rnd 0) still reject it at once.
    """
    kin = RobotKinematics()
    for rnd, expect_rejected in ((-1, 0), (0, 1)):
        h = EstimatorHandler(EstimatorConfig(), KEYS, kin, world=WorldConfig())
        out = ListEmitter()
        h.on_message(KEYS.pitcher, PitcherHandState(source="vision", seq=0, stamp=1.0,
                                                    frame_number=0, state="thrown",
                                                    release_time=1.0), None)
        h.on_message(KEYS.joint_state, _joint(0, 1.000, kin.home_q), None)
        h.on_message(KEYS.ball, _ball(0, 1.010), None)
        h.on_tick(0, 1.012, rnd, out)
        assert h.n_out_of_history == expect_rejected
        if rnd == -1:
            assert h.n_updates == 0
            h.on_message(KEYS.joint_state, _joint(1, 1.020, kin.home_q), None)
            h.on_tick(1, 1.021, rnd, out)
            assert h.n_updates == 1 and h.n_out_of_history == 0


def test_time_scale_flag() -> None:
    """--time-scale takes values in [0.01, 1]; the scaled clock is scale x time.time()."""
    p = base_parser("x")
    assert p.parse_args(["--time-scale", "0.25"]).time_scale == 0.25
    with pytest.raises(SystemExit):
        p.parse_args(["--time-scale", "2"])
    assert isinstance(p.parse_args([]), argparse.Namespace)
    a = ScaledWallClock(1.0).now()
    b = ScaledWallClock(0.5).now()
    assert b < a
