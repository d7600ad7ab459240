"""The simulator on the bus: what it publishes before each step and consumes after it.

:class:`SimDriver` wraps the pure :class:`~sim_service.core.SimCore` with the message
contracts. It is used by the Zenoh node (``sim_service.node``, the lockstep master) and by
the in-process runner (``ballcatch.inprocess``) alike, so both produce the same messages.

One *episode* is one throw: the world is reset with the robot at home and the ball in the
pitcher's glove, the pitcher winds up and throws, the judge decides, and the episode ends
``settle_s`` after the decision.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from schemas.base import Message
from schemas.camera import CameraFrameHeader, Roi, RoiRequest
from schemas.estimate import TrajectoryEstimate
from schemas.health import ControllerStatus
from schemas.keys import Keys
from schemas.robot import HandCommand, HandState, JointCommand, JointState
from schemas.throw import ThrowResult
from schemas.truth import GroundTruth
from services.handler import Emitter, Sub
from services.world import WorldConfig
from sim_service.config import SimConfig
from sim_service.core import SimCore
from sim_service.throws import ThrowSpec

HOLDING_PHASES = ("hold", "return")
"""The controller's phases that read nothing of the vision (``controller_service.phases``:
they end on time, rest and joint states alone)."""


@dataclass
class EpisodeLog:
    """What the judge needs beyond ground truth: the last estimate before arrival."""

    last_estimate: TrajectoryEstimate | None = None
    n_estimates: int = 0
    limit_violations: int = 0


@dataclass
class SimDriver:
    """Bus-facing wrapper of the simulation core."""

    cfg: SimConfig
    keys: Keys
    world: WorldConfig  # the truth the ball obeys (no default: the run's world)
    core: SimCore = field(init=False)
    step: int = 0
    episode: int = 0
    throw_id: int = 0
    truth_every: int = 5  # publish ground truth every N steps (dashboard, 100 Hz)
    settle_s: float = 0.05  # [s] the episode goes on this long after the judge decided
    # [s] added to the simulator's time in every stamp: 0 in lockstep (simulated time is the
    # common time base); in real time the wall-clock time at which simulated time was 0
    t_offset: float = 0.0
    # servo watchdog: after this many control periods without a fresh reference from the
    # bridge every joint decelerates to rest at its acceleration limit (the C4G's reaction)
    servo_watchdog_periods: int = 3
    # [s] after a fault the episode goes on (past settle_s) until the robot is at rest, at
    # most this long after the judge's decision
    fault_rest_s: float = 3.0
    rest_speed: float = 1e-3  # [rad/s, m/s] "at rest" below this on every joint

    def __post_init__(self) -> None:
        """Build the world."""
        self.core = SimCore(self.cfg, world=self.world)
        self._q_ref: np.ndarray | None = None
        self._qd_ref = np.zeros(7)
        self._hand_close = False
        self._frames: list[object] = []
        self._spec: ThrowSpec | None = None
        self._log = EpisodeLog()
        self._ends_at: float | None = None
        self.result: ThrowResult | None = None
        self._emit_result = False
        self._outcome: Any = None
        self._fresh_ref = False
        self._missed_refs = 0
        self.servo_braking = False  # the servo watchdog is stopping the robot
        self.servo_watchdog_stops = 0
        self._faults: list[str] = []
        self._step0 = 0

    # ------------------------------------------------------------------ inputs
    def subscriptions(self) -> list[Sub]:
        """References from the bridge, ROI requests from vision, estimates for judging."""
        servo = ("bridge", "c4g_emulator")  # the robot's controller side
        return [
            Sub(self.keys.sim_joint_ref, JointCommand, sources=servo),
            Sub(self.keys.sim_hand_ref, HandCommand, sources=servo),
            Sub(self.keys.camera_roi, RoiRequest, sources=("vision",)),
            Sub(self.keys.estimate, TrajectoryEstimate, sources=("estimator",)),
            Sub(self.keys.controller_status, ControllerStatus, sources=("controller",)),
        ]

    def on_message(self, key: str, msg: Message, payload: bytes | None) -> None:
        """Store the newest reference, hand command and ROI; keep the last estimate."""
        if isinstance(msg, JointCommand):
            self._q_ref = np.array(msg.q_ref)
            self._qd_ref = np.array(msg.qd_ref)
            self._fresh_ref = True
        elif isinstance(msg, HandCommand):
            self._hand_close = msg.close
        elif isinstance(msg, RoiRequest):
            r = msg.roi
            self.core.set_roi((r.x0, r.y0, r.w, r.h))
        elif isinstance(msg, ControllerStatus):
            # the ball has reached the hand (or the goal plane) and the controller holds it
            # or goes home, reading no vision: the rest of the episode's frames are rendered
            # only on request (render_while_holding). A status of the previous throw (a
            # real-time controller still going home) cannot stop the camera before arrival.
            if (msg.phase in HOLDING_PHASES and self._spec is not None
                    and self.core.judge.arrived
                    and not self.cfg.camera.render_while_holding):
                self.core.set_acquiring(False)
        elif (isinstance(msg, TrajectoryEstimate) and msg.valid and self._spec is not None
              and not self.core.judge.arrived):  # a prediction: made before the arrival
            self._log.last_estimate = msg
            self._log.n_estimates += 1

    # ---------------------------------------------------------------- episodes
    def begin(self, spec: ThrowSpec) -> int:
        """Start a new episode with ``spec``; returns its throw id."""
        self.episode += 1
        self.throw_id += 1
        # sensor noise and lighting of a throw depend only on its seed (or its id), not on
        # the throws before it, so any throw of a campaign can be replayed alone
        episode_seed = spec.seed if spec.seed is not None else 2**31 + self.throw_id
        self.core.reset(seed=self.cfg.seed * 1_000_003 + episode_seed)
        self.core.start_throw(spec)
        self._spec = spec
        self._step0 = self.step  # the episode's first step (ground truth is sampled from it)
        self._q_ref = None
        self._qd_ref = np.zeros(7)
        self._hand_close = False
        self._frames = []
        self._log = EpisodeLog()
        self._ends_at = None
        self.result = None
        self._fresh_ref = False
        self._missed_refs = 0
        self.servo_braking = False
        self._faults = []
        return self.throw_id

    # ------------------------------------------------------------------- faults
    def note_fault(self, text: str) -> None:
        """Record what went wrong; the episode then lasts until the robot is at rest."""
        self._faults.append(text)
        if self.result is not None:
            self.result = self.result.model_copy(update={"fault": self.fault})

    @property
    def fault(self) -> str | None:
        """The faults of the current episode, joined; None when there was none."""
        if not self._faults:
            return None
        text = "; ".join(self._faults)
        return text if len(text) <= 2000 else text[:1997] + "..."

    def at_rest(self) -> bool:
        """Every joint slower than ``rest_speed``."""
        return bool(np.max(np.abs(self.core.joint_state()[1])) < self.rest_speed)

    @property
    def active(self) -> bool:
        """An episode is running and has not ended."""
        if self._spec is None:
            return False
        if self._ends_at is None or self.core.time < self._ends_at:
            return True
        # after a fault: until the robot has come to rest (bounded)
        return (bool(self._faults) and not self.at_rest()
                and self.core.time < self._ends_at - self.settle_s + self.fault_rest_s)

    # -------------------------------------------------------------------- step
    def publish(self, out: Emitter) -> None:
        """Outputs at the current time: encoders, frames of the last step, hand, truth."""
        t = self.core.time + self.t_offset
        q, qd = self.core.joint_state()
        out.emit(self.keys.sim_joint_sensor, JointState, stamp=t, step=self.step,
                 q=tuple(float(x) for x in q), qd=tuple(float(x) for x in qd))
        for f in self._frames:
            x0, y0, w, h = f.roi  # type: ignore[attr-defined]
            out.emit(self.keys.camera_frame, CameraFrameHeader,
                     payload=f.image.tobytes(),  # type: ignore[attr-defined]
                     stamp=f.exposure_time + self.t_offset, frame_number=f.number,  # type: ignore[attr-defined]
                     full_width=self.cfg.camera.width, full_height=self.cfg.camera.height,
                     roi=Roi(x0=x0, y0=y0, w=w, h=h))
        self._frames = []
        if (self.step - self._step0) % self.truth_every == 0:  # from each episode's start
            hs = self.core.hand_state()
            out.emit(self.keys.hand_state, HandState, stamp=t,
                     finger_angles=tuple(float(a) for a in hs.finger_angles),
                     closed_fraction=float(np.clip(hs.closed_fraction, 0.0, 1.0)),
                     commanded_close=self._hand_close)
            tr = self.core.truth()
            out.emit(self.keys.truth, GroundTruth, stamp=t, throw_id=self.throw_id,
                     ball_pos=_v3(tr.ball_pos), ball_vel=_v3(tr.ball_vel),
                     camera_pos=_v3(tr.camera_pos),
                     camera_rot=tuple(_v3(r) for r in np.asarray(tr.camera_rot)),
                     glove_pos=_v3(tr.glove_pos), q=tuple(float(x) for x in q),
                     phase=tr.phase)
        if self.result is not None and self._emit_result:
            out.emit(self.keys.throw_result, ThrowResult, **self._result_fields())
            self._emit_result = False

    def advance(self) -> None:
        """Apply the inputs received for this step and advance the physics one period."""
        q_ref = self._q_ref if self._q_ref is not None else self.core.joint_state()[0]
        self._missed_refs = 0 if self._fresh_ref else self._missed_refs + 1
        self._fresh_ref = False
        brake = self._q_ref is not None and self._missed_refs >= self.servo_watchdog_periods
        if brake and not self.servo_braking:
            self.servo_watchdog_stops += 1
        self.servo_braking = brake
        self._frames = list(self.core.step(q_ref, self._qd_ref, self._hand_close, brake=brake))
        self.step += 1
        self._log.limit_violations += int(self.core.limit_violation())
        if self.result is None:
            outcome = self.core.outcome()
            if outcome is not None:
                self._finish(outcome)

    def _finish(self, outcome: object) -> None:
        self._ends_at = self.core.time + self.settle_s
        self._outcome = outcome
        self.result = ThrowResult(seq=self.throw_id, source="sim", **self._result_fields())
        self._emit_result = True

    def _result_fields(self) -> dict[str, Any]:
        spec = self._spec
        oc = self._outcome
        if spec is None:  # pragma: no cover - only called inside an episode
            raise RuntimeError("no episode")
        est = self._log.last_estimate
        arrival_time = float(oc.arrival_time)  # type: ignore[attr-defined]
        # the estimator predicts the crossing of the goal plane: judge it against the true one
        release_time = self.core.truth().release_time
        crossing_time = (release_time or 0.0) + spec.flight_time + self.t_offset
        crossing = np.asarray(spec.arrival_point)
        return dict(
            stamp=self.core.time + self.t_offset, throw_id=self.throw_id, seed=spec.seed,
            outcome=oc.outcome,  # type: ignore[attr-defined]
            miss_distance=float(oc.miss_distance),  # type: ignore[attr-defined]
            release_pos=spec.release_pos, release_vel=spec.release_vel,
            arrival_point=spec.arrival_point, flight_time=spec.flight_time,
            arrival_time=arrival_time + self.t_offset,
            catch_time_error=None if est is None else est.catch_time - crossing_time,
            catch_point_error=None if est is None
            else float(np.linalg.norm(np.array(est.catch_point) - crossing)),
            n_estimates=self._log.n_estimates,
            joint_limit_violations=self._log.limit_violations,
            fault=self.fault,
            early_close=bool(oc.early_close),  # type: ignore[attr-defined]
            conditions=spec.conditions,
            frames_dropped=self.core.frames_dropped,
        )


def _v3(a: object) -> tuple[float, float, float]:
    x = np.asarray(a, dtype=float).reshape(3)
    return (float(x[0]), float(x[1]), float(x[2]))
