"""The controller service: the 2 ms loop around :class:`~controller_service.core.ControllerCore`.

Inputs (latest of each): joint state, ball measurement, pitcher state, trajectory estimate.
Outputs every step: a joint command for the bridge, the hand command when it changes, and
a (decimated) status for the dashboard. In lockstep the step runs in round 1, after the
bridge has published the joint state of the same step; in real time it runs on its own
absolute-deadline loop (:func:`controller_service.realtime.run_realtime`).
"""

from __future__ import annotations

import time

import numpy as np

from controller_service.config import ControllerConfig
from controller_service.core import ControllerCore, ControllerInput, Kinematics
from controller_service.core import MeasuredPoint as CoreBall
from controller_service.phases import Phase
from schemas.base import Message
from schemas.estimate import TrajectoryEstimate
from schemas.health import ControllerStatus
from schemas.keys import Keys
from schemas.robot import HandCommand, JointCommand, JointState
from schemas.vision import BallMeasurement, PitcherHandState
from services.ballistics import EstimateModel, warm_up
from services.handler import Emitter, ServiceHandler, Sub
from services.rtloop import LoopStats
from services.world import WorldConfig


class EstimateView:
    """A received :class:`TrajectoryEstimate` with the ``predict`` the core needs."""

    def __init__(self, msg: TrajectoryEstimate) -> None:
        """Keep the message's state as arrays."""
        self.msg = msg
        self.valid = msg.valid
        self.catch_point = np.array(msg.catch_point)
        self.catch_time = msg.catch_time
        self.stable_paper = msg.stable_paper
        self.stable_cov = msg.stable_cov
        self.free_flight = msg.free_flight
        self._memo: dict[float, tuple[np.ndarray, np.ndarray]] = {}
        # its gravity, drag and spin, read once (compiled RK4: the same bits, microseconds)
        self._model = EstimateModel(msg, compiled=True)

    def predict(self, t: float) -> tuple[np.ndarray, np.ndarray]:
        """Ball position and velocity at ``t`` from the estimate's model (drag, spin).

        Remembered per ``t`` (the core asks for the catch time every step, and for the
        step's time more than once): the same arrays as computing them again.
        """
        hit = self._memo.get(t)
        if hit is None:
            if len(self._memo) >= 8:
                self._memo.clear()
            hit = self._model.state(t)
            self._memo[t] = hit
        return hit[0].copy(), hit[1].copy()


class ControllerHandler(ServiceHandler):
    """Controller logic, transport-free."""

    name = "controller"
    rounds = (1,)

    def __init__(self, cfg: ControllerConfig, keys: Keys, kin: Kinematics,
                 status_every: int = 5, *, world: WorldConfig) -> None:
        """Build the core."""
        self.cfg = cfg
        self.world = world
        self.keys = keys
        self.kin = kin
        self.status_every = status_every
        self.core = ControllerCore(cfg, kin, self.world)
        warm_up()  # the compiled RK4 of EstimateView.predict: at the start, not in a step
        self._joint: JointState | None = None
        self._ball: CoreBall | None = None
        self._thrown: bool | None = None
        self._withdrawn: set[float] = set()  # [s] releases taken back this throw
        self._estimate: EstimateView | None = None
        self._prior: EstimateView | None = None
        self._hand: bool | None = None
        self._phase = ""
        self.n_withdrawn = 0
        self.stats: LoopStats | None = None
        self.n_estimates = 0
        self.last_step_ns = 0  # the last tick's wall time in the core's step [ns]
        self.last_publish_ns = 0  # ... and in building and sending its messages [ns]

    @property
    def servoing(self) -> bool:
        """The core is in a servo phase (INTERCEPT, CATCH): its steps are the heavy ones."""
        return self.core.phase in (Phase.INTERCEPT, Phase.CATCH)

    def subscriptions(self) -> list[Sub]:
        """Joint state, ball measurements, pitcher state, estimates."""
        k = self.keys
        return [Sub(k.joint_state, JointState, sources=("bridge",)),
                Sub(k.ball, BallMeasurement, sources=("vision",)),
                Sub(k.pitcher, PitcherHandState, sources=("vision",)),
                Sub(k.estimate, TrajectoryEstimate, sources=("estimator",))]

    def reset(self, episode: int) -> None:
        """A new throw from home: a fresh core."""
        self.core = ControllerCore(self.cfg, self.kin, self.world)
        self._joint = None
        self._ball = None
        self._thrown = None
        self._withdrawn = set()
        self._estimate = None
        self._prior = None
        self._hand = None
        self._phase = ""

    def on_message(self, key: str, msg: Message, payload: bytes | None) -> None:
        """Keep the latest of each input."""
        if isinstance(msg, JointState):
            self._joint = msg
        elif isinstance(msg, BallMeasurement):
            if msg.found:
                self._ball = CoreBall(found=True, X=msg.x_n, Y=msg.y_n, stamp=msg.stamp)
        elif isinstance(msg, PitcherHandState):
            self._on_pitcher(msg)
        elif isinstance(msg, TrajectoryEstimate) and msg.release_withdrawn:
            self._withdraw(msg.release_time)
        elif isinstance(msg, TrajectoryEstimate) and msg.method == "prior":
            self._prior = EstimateView(msg)
        elif isinstance(msg, TrajectoryEstimate):
            # the newest fit, valid or not: the core keeps its last valid one, and an
            # invalid fit after one of the glove tells it to stop steering by that one
            self._estimate = EstimateView(msg)
            self.n_estimates += int(msg.valid)

    def _on_pitcher(self, msg: PitcherHandState) -> None:
        """Thrown, held, or held again after thrown (the vision withdrew the release)."""
        if msg.state == "thrown":
            if msg.release_time not in self._withdrawn:
                self._thrown = True
        elif self._thrown:
            self._withdraw(msg.withdrawn_release)
        else:
            self._thrown = False

    def _withdraw(self, release_time: float | None) -> None:
        """A release taken back: the core returns to waiting; its estimates are dropped."""
        if release_time is not None:
            self._withdrawn.add(release_time)
        if self._thrown:
            self.n_withdrawn += 1
        self._thrown = False
        self._estimate = None

    def on_tick(self, step: int, t: float, rnd: int, out: Emitter) -> None:
        """One control step."""
        t0 = time.perf_counter_ns()
        j = self._joint
        inp = ControllerInput(
            t=t, q=None if j is None else np.array(j.q), qd=None if j is None else np.array(j.qd),
            joint_stamp=None if j is None else j.stamp, ball=self._ball,
            pitcher_thrown=self._thrown, estimate=self._estimate, prior=self._prior,
            robot_held=j is not None and j.mode == "held",
        )
        res = self.core.step(inp)
        t1 = time.perf_counter_ns()
        self.last_step_ns, self.last_publish_ns = t1 - t0, 0
        if not res.valid:
            return
        out.emit(self.keys.joint_cmd, JointCommand, stamp=t, step=step,
                 q_ref=tuple(res.q_ref.tolist()), qd_ref=tuple(res.qd_ref.tolist()))
        if res.hand_close != self._hand:
            self._hand = res.hand_close
            out.emit(self.keys.hand_cmd, HandCommand, stamp=t, close=res.hand_close,
                     reason=f"phase {res.phase.value}")
        phase = res.phase.value
        changed = phase != self._phase
        if changed or step % self.status_every == 0:
            d = res.diag
            out.emit(self.keys.controller_status, ControllerStatus, stamp=t, step=step,
                     phase=phase, image_error_px=float(d.image_error_px),
                     gain_k_so=float(d.k_so), scale=float(min(max(d.scale, 0.0), 1.0)),
                     compute_s=(time.perf_counter_ns() - t0) / 1e9,
                     detail=f"entered {phase}" if changed else "")
        self._phase = phase
        self.last_publish_ns = time.perf_counter_ns() - t1
