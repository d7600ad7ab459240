"""The estimator service: rays from measurements and joint states, trajectory, catch point.

Joint states fill a :class:`~estimator_service.rays.JointHistory`; each found ball
measurement after the release reported by the vision service (the wind-up is no ballistic
flight; samples are held back until the throw is confirmed) becomes an optical ray with
the camera pose interpolated at its exposure time (a measurement outside the buffered
history is rejected and counted, never guessed), is added to the
:class:`~estimator_service.core.TrajectoryEstimator`, and every update is published as a
:class:`~schemas.estimate.TrajectoryEstimate`.

The reported release is not taken on trust (docs/architecture.md, "The release
decision"): the estimator finds the free flight in its samples itself
(:mod:`estimator_service.free_flight`); the vision's "held" after "thrown" withdraws the
release, and so does the estimator when the samples after it make no consistent arc for
``withdraw_after_s`` (a ``release_withdrawn`` estimate). A withdrawn release's samples are
forgotten and its later "thrown" messages ignored; the recent measurements are kept for
the next declared release.
"""

from __future__ import annotations

import math
import time
from collections import deque
from dataclasses import replace
from typing import Any

import numpy as np

from estimator_service.config import EstimatorConfig
from estimator_service.core import EstimateResult, TrajectoryEstimator, prior_estimate
from estimator_service.rays import (
    CameraPoseModel,
    HistoryOrderError,
    JointHistory,
    OutOfHistoryError,
    camera_ray,
    measured_radius,
)
from schemas.base import Message
from schemas.estimate import MAX_SPIN_PER_S, TrajectoryEstimate
from schemas.keys import Keys
from schemas.robot import JointState
from schemas.vision import BallMeasurement, PitcherHandState
from services.handler import Emitter, ServiceHandler, Sub
from services.world import WorldConfig


def _v3(a: np.ndarray) -> tuple[float, float, float]:
    return (float(a[0]), float(a[1]), float(a[2]))


def _finite_or(x: float, default: float) -> float:
    return float(x) if math.isfinite(x) else default


def estimate_fields(res: EstimateResult, stamp: float, update_s: float) -> dict[str, Any]:
    """The fields of a TrajectoryEstimate message for one estimator result."""
    fields: dict[str, Any] = dict(
        stamp=stamp, valid=res.valid, reason=res.reason[:200],
        method=res.method if res.method in ("paper", "best", "prior") else "best",
        n_samples=res.n_samples, update_s=min(update_s, 10.0), gravity=_v3(res.gravity),
        free_flight=bool(res.free_flight),
    )
    if math.isfinite(res.t_free):
        fields["release_time"] = max(res.t_free, 0.0)
    finite = bool(np.all(np.isfinite(res.p0)) and np.all(np.isfinite(res.v0)))
    spin_ok = bool(np.all(np.isfinite(res.spin)) and np.max(np.abs(res.spin)) <= MAX_SPIN_PER_S)
    if finite:
        fields.update(t_ref=max(res.t_ref, 0.0), p0=_v3(res.p0), v0=_v3(res.v0),
                      drag_k=float(res.drag_k),
                      residual_rms=_finite_or(res.residual_rms, 0.0))
        if spin_ok:
            fields["spin"] = _v3(res.spin)
        elif res.valid:  # a catch point the published model could not reproduce
            fields.update(valid=False, reason="spin out of range")
    if finite and np.all(np.isfinite(res.catch_point)) and math.isfinite(res.catch_time):
        cov = res.catch_cov if np.all(np.isfinite(res.catch_cov)) else np.zeros((3, 3))
        fields.update(catch_point=_v3(res.catch_point), catch_time=max(res.catch_time, 0.0),
                      catch_cov=tuple(_v3(r) for r in cov),
                      catch_time_std=min(_finite_or(res.catch_time_std, 0.0), 100.0),
                      stable_paper=res.stable_paper, stable_cov=res.stable_cov)
    elif res.valid:
        fields.update(valid=False, reason="never reaches the plane")
    return fields


class EstimatorHandler(ServiceHandler):
    """Estimator logic, transport-free."""

    name = "estimator"
    rounds = (0,)
    HOLD_BACK = 40  # measurements kept while the throw is not yet confirmed (~0.36 s)
    WAIT_FOR_HISTORY_S = 0.1  # [s] real time: how long a measurement may wait for joints

    def __init__(self, cfg: EstimatorConfig, keys: Keys, kin: CameraPoseModel, *,
                 world: WorldConfig) -> None:
        """Use ``kin`` for the camera pose at exposure time, ``world`` for the flight model."""
        self.cfg = cfg
        self.world = world
        self.keys = keys
        self.kin = kin
        self.history = JointHistory(capacity=2000)
        self.est = TrajectoryEstimator(cfg, world=self.world)
        self._pending: list[BallMeasurement] = []
        self._recent: deque[BallMeasurement] = deque(maxlen=self.HOLD_BACK)
        self._withdrawn: set[float] = set()  # [s] releases withdrawn this throw
        self._newest: float | None = None  # [s] newest sample added since the release
        self.n_withdrawn = 0
        self.n_glove_bound = 0
        self._release: float | None = None
        self._prior_sent = False
        self.n_out_of_history = 0
        self.n_bad_history = 0
        self.n_updates = 0
        self.n_before_release = 0
        self.n_waited = 0

    def subscriptions(self) -> list[Sub]:
        """Joint states, ball measurements, pitcher state."""
        k = self.keys
        return [Sub(k.joint_state, JointState, sources=("bridge",)),
                Sub(k.ball, BallMeasurement, sources=("vision",)),
                Sub(k.pitcher, PitcherHandState, sources=("vision",))]

    def reset(self, episode: int) -> None:
        """A new throw: forget samples and history."""
        self.history.clear()
        self.n_glove_bound += self.est.n_dropped
        self.est.reset()
        self._pending = []
        self._recent.clear()
        self._withdrawn = set()
        self._newest = None
        self._release = None
        self._prior_sent = False

    def on_message(self, key: str, msg: Message, payload: bytes | None) -> None:
        """Buffer joint samples and measurements."""
        if isinstance(msg, JointState):
            try:
                self.history.push(msg.stamp, np.array(msg.q))
            except HistoryOrderError:
                self.n_bad_history += 1
        elif isinstance(msg, BallMeasurement):
            if msg.found:
                self._pending.append(msg)
                self._recent.append(msg)
        elif isinstance(msg, PitcherHandState):
            self._on_pitcher(msg)

    def _on_pitcher(self, msg: PitcherHandState) -> None:
        """A declared release starts the flight; "held" after it withdraws it."""
        if msg.state == "thrown" and msg.release_time is not None:
            if self._release is None and msg.release_time not in self._withdrawn:
                self._release = msg.release_time
                self.est.set_release_time(msg.release_time)
            if self._release is not None and msg.separated:
                self.est.set_separated(True)
        elif msg.state == "held" and self._release is not None:
            self._withdraw()  # the vision saw the ball still move with the glove

    def _withdraw(self) -> None:
        """Forget the declared release and its samples; wait for the next one.

        The recent measurements are kept: those after the next declared release are used.
        """
        if self._release is not None:
            self._withdrawn.add(self._release)
        self.n_glove_bound += self.est.n_dropped
        self._release = None
        self._newest = None
        self.est.reset()
        self._prior_sent = False
        self._pending = list(self._recent)
        self.n_withdrawn += 1

    def on_tick(self, step: int, t: float, rnd: int, out: Emitter) -> None:
        """Turn pending measurements into rays and publish every update."""
        if self._release is not None and not self._prior_sent:
            self._prior_sent = True
            prior = prior_estimate(self._release, self.cfg, world=self.world)
            out.emit(self.keys.estimate, TrajectoryEstimate, **estimate_fields(prior, t, 0.0))
        if self._release is None:  # still in the pitcher's hand: not a ballistic flight
            self._pending = self._pending[-self.HOLD_BACK:]
            return
        pending, self._pending = self._pending, []
        for i, m in enumerate(pending):
            if m.stamp < self._release:
                self.n_before_release += 1
                continue
            if rnd == -1 and self._joints_not_yet(m.stamp, t):
                self._pending = pending[i:]  # wait for the joint states of these exposures
                self.n_waited += 1
                break
            try:
                obs = camera_ray(self.history, self.kin, m.stamp, m.x_n, m.y_n)
                if self.cfg.radius_from_vision:
                    obs = replace(obs, radius=measured_radius(m, self.cfg.focal_px))
            except OutOfHistoryError:
                self.n_out_of_history += 1
                continue
            t0 = time.perf_counter()
            res = self.est.add(obs)
            dt = time.perf_counter() - t0
            self.n_updates += 1
            self._newest = m.stamp
            if res.n_samples >= 2:
                out.emit(self.keys.estimate, TrajectoryEstimate,
                         **estimate_fields(res, m.stamp, dt))
        self._maybe_withdraw(out)

    def _maybe_withdraw(self, out: Emitter) -> None:
        """Withdraw a declared release whose samples never made one consistent arc.

        Once ``withdraw_after_s`` of samples after the declared release gave no consistent
        fit (:mod:`estimator_service.free_flight`), a ``release_withdrawn`` estimate is
        published (the vision service re-arms its pitcher tracker, the controller returns
        to waiting) and the estimator waits for the next declared release. The paper's
        method has no consistency test (and needs 50 samples): it never withdraws.
        """
        rel, newest = self._release, self._newest
        if (rel is None or newest is None or self.est.t_consistent is not None
                or self.cfg.method == "paper"):
            return
        if newest - rel < self.cfg.withdraw_after_s:
            return
        out.emit(self.keys.estimate, TrajectoryEstimate, stamp=newest, valid=False,
                 reason="release withdrawn: its samples make no ballistic arc",
                 method=self.cfg.method, n_samples=self.est.n_samples,
                 gravity=_v3(self.world.g), release_time=max(rel, 0.0),
                 release_withdrawn=True)
        self._withdraw()

    def _joints_not_yet(self, stamp: float, now: float) -> bool:
        """Real time: ``stamp`` is after the newest joint state, which may still come."""
        if now - stamp > self.WAIT_FOR_HISTORY_S:
            return False
        if not len(self.history):
            return True
        return stamp > self.history.span()[1]

    def counters(self) -> dict[str, int]:
        """Rejected measurements and updates."""
        return {"out_of_history": self.n_out_of_history, "bad_history": self.n_bad_history,
                "updates": self.n_updates, "before_release": self.n_before_release,
                "waited_for_joints": self.n_waited, "withdrawn": self.n_withdrawn,
                "glove_bound_dropped": self.n_glove_bound + self.est.n_dropped}
