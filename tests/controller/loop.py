"""A closed loop for the controller tests: perfect joint tracking, a camera, a ball.

The robot follows q_ref exactly (q = q_ref, qd = qd_ref of the previous step); the camera
exposes at 112 fps and delivers the ball's normalised coordinates ``latency`` later; the
estimator is faked: nothing until ``est_after`` after the throw, then a valid estimate
whose start position error shrinks, flagged stable from ``stable_after``.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np
import numpy.typing as npt

from controller_service.config import ControllerConfig
from controller_service.core import ControllerCore, ControllerInput, MeasuredPoint
from controller_service.phases import Phase
from services.world import WorldConfig
from tests.controller.fakes import Ball, FakeEstimate, project

Arr = npt.NDArray[np.float64]


@dataclass
class Log:
    """What a run recorded, one entry per step."""

    t: list[float] = field(default_factory=list)
    phase: list[Phase] = field(default_factory=list)
    q: list[Arr] = field(default_factory=list)
    qd: list[Arr] = field(default_factory=list)
    c: list[Arr] = field(default_factory=list)
    hand: list[bool] = field(default_factory=list)
    err_px: list[float] = field(default_factory=list)
    scale: list[float] = field(default_factory=list)
    s: list[Arr | None] = field(default_factory=list)

    def phases(self) -> list[Phase]:
        """The sequence of distinct phases."""
        out: list[Phase] = []
        for p in self.phase:
            if not out or out[-1] is not p:
                out.append(p)
        return out

    def first(self, phase: Phase) -> int:
        """Index of the first step in ``phase``."""
        return self.phase.index(phase)


def run_throw(
    cfg: ControllerConfig,
    kin: Any,
    ball: Ball,
    t_end: float,
    est_after: float = 0.25,
    stable_after: float = 0.4,
    latency: float = 0.008,
    drop_camera_after: float | None = None,
    drop_joints_after: float | None = None,
    est_error: float = 0.05,
    pitcher: Callable[[float], bool | None] | None = None,
    free_flight: bool | Callable[[float], bool] = True,
    estimate: Callable[[float, FakeEstimate], FakeEstimate] | None = None,
) -> tuple[Log, ControllerCore]:
    """Run the core from t = 0 to ``t_end``; the throw happens at ``ball.t0``.

    ``pitcher``: the pitcher state reported at t (default: thrown from ``ball.t0`` on);
    ``free_flight``: the estimates' flag (False: fits of the ball still in the glove), or
    the flag of the estimate at t; ``estimate``: (t, the default estimate) -> the one sent.
    """
    core = ControllerCore(cfg, kin, WorldConfig())
    q, qd = np.array(kin.home_q, dtype=np.float64), np.zeros(7)
    log = Log()
    frame_dt = 1.0 / 112.0
    next_frame, pending = 0.0, []  # (deliver time, measurement)
    latest: MeasuredPoint | None = None
    n = round(t_end / cfg.dt)
    for k in range(n):
        t = k * cfg.dt
        r, c = kin.camera_pose(q)
        if t >= next_frame - 1e-12:
            next_frame += frame_dt
            if t >= ball.t0 and (drop_camera_after is None or t < drop_camera_after):
                s, z = project(ball.state(t)[0], r, c)
                seen = z > 0.1 and abs(s[0]) < 0.5 and abs(s[1]) < 0.375
                pending.append((t + latency, MeasuredPoint(bool(seen), s[0], s[1], t)))
        while pending and pending[0][0] <= t + 1e-12:
            latest = pending.pop(0)[1]
        est = None
        tau = t - ball.t0
        if tau >= est_after:
            shrink = max(0.0, 1.0 - (tau - est_after) / 0.3)
            est = FakeEstimate.of(
                ball,
                WorldConfig().goal.x,
                tau >= stable_after,
                np.array([0.0, 1.0, -1.0]) * est_error * shrink,
            )
            free = free_flight(t) if callable(free_flight) else free_flight
            est = replace(est, free_flight=free)
            if estimate is not None:
                est = estimate(t, est)
        joint_stamp = t if drop_joints_after is None or t < drop_joints_after else drop_joints_after
        inp = ControllerInput(
            t=t,
            q=q,
            qd=qd,
            joint_stamp=joint_stamp,
            ball=latest,
            pitcher_thrown=t >= ball.t0 if pitcher is None else pitcher(t),
            estimate=est,
        )
        out = core.step(inp)
        log.t.append(t)
        log.phase.append(out.phase)
        log.q.append(out.q_ref)
        log.qd.append(out.qd_ref)
        log.c.append(c)
        log.hand.append(out.hand_close)
        log.err_px.append(out.diag.image_error_px)
        log.scale.append(out.diag.scale)
        log.s.append(None if latest is None else np.array([latest.X, latest.Y]))
        q, qd = out.q_ref, out.qd_ref
    return log, core
