"""Per-throw traces for the campaign report: ground truth, estimates and the result.

:class:`TraceRecorder` is a tap on :class:`ballcatch.inprocess.InProcessBus` (``bus.taps``):
it sees every message and keeps, for each of the first ``max_throws`` throws, the ball's true
positions, every valid :class:`~schemas.estimate.TrajectoryEstimate` and the
:class:`~schemas.throw.ThrowResult`, written as ``traces/<throw_id>.json`` when the result
arrives. :func:`load_traces` reads them back as validated :class:`ThrowTrace` models.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Annotated, Literal

from pydantic import Field

from schemas.base import FrozenModel, Message, Vec3
from schemas.estimate import TrajectoryEstimate
from schemas.keys import Keys
from schemas.throw import ThrowResult
from schemas.truth import GroundTruth

TRACES_DIR = "traces"
"""Folder of the traces inside a campaign's output folder."""


class TruthSample(FrozenModel):
    """The ball's true state at one instant."""

    t: float  # [s] sim time
    pos: Vec3  # [m] world
    vel: Vec3  # [m/s] world
    phase: Literal["idle", "windup", "flight", "settling"]


class EstimateSample(FrozenModel):
    """One valid trajectory estimate (the fields the report needs)."""

    stamp: float  # [s] exposure time of the newest sample used
    method: Literal["paper", "best", "prior"]
    n_samples: Annotated[int, Field(ge=0)]
    t_ref: float  # [s]
    p0: Vec3  # [m] position at t_ref
    v0: Vec3  # [m/s] velocity at t_ref
    drag_k: Annotated[float, Field(ge=0.0)]  # [1/m]
    gravity: Vec3  # [m/s^2] of the estimate's flight model
    spin: Vec3 = (0.0, 0.0, 0.0)  # [1/s] its Magnus term w x v (traces before it: none)
    catch_point: Vec3  # [m]
    catch_time: float  # [s]
    residual_rms: Annotated[float, Field(ge=0.0)]  # [-] normalised image units


class ThrowTrace(FrozenModel):
    """Everything recorded about one throw."""

    throw_id: Annotated[int, Field(ge=0)]
    truth: list[TruthSample]
    estimates: list[EstimateSample]
    invalid_estimates: Annotated[int, Field(ge=0)]  # estimator updates with valid=False
    result: ThrowResult


class TraceRecorder:
    """A bus tap that records the first ``max_throws`` throws into ``<out>/traces/``."""

    def __init__(self, keys: Keys, out_dir: Path, max_throws: int = 3,
                 clear: bool = True) -> None:
        """Record into ``out_dir / "traces"``, clearing an earlier campaign's traces there.

        ``max_throws`` = 0 records nothing (the old traces are still removed, so that a
        report never mixes campaigns). ``clear=False`` keeps them (a campaign's worker
        process adding the trace of its throw).
        """
        self.keys = keys
        self.dir = out_dir / TRACES_DIR
        for old in self.dir.glob("*.json") if clear else ():
            old.unlink()
        self.max_throws = max_throws
        self.written: list[Path] = []
        self._truth: list[TruthSample] = []
        self._estimates: list[EstimateSample] = []
        self._invalid = 0
        self._throw_id: int | None = None  # the throw whose samples are being collected

    @property
    def active(self) -> bool:
        """Whether more throws are still to be recorded."""
        return len(self.written) < self.max_throws

    def __call__(self, key: str, msg: Message, payload: bytes | None) -> None:
        """The tap: ``(key, message, payload)`` of every message on the bus."""
        if not self.active:
            return
        if isinstance(msg, GroundTruth) and key == self.keys.truth:
            if msg.throw_id != self._throw_id:  # a new episode: drop what the previous
                self._throw_id = msg.throw_id  # one sent after its result (settling)
                self._truth, self._estimates, self._invalid = [], [], 0
            self._truth.append(TruthSample(t=msg.stamp, pos=msg.ball_pos, vel=msg.ball_vel,
                                           phase=msg.phase))
        elif isinstance(msg, TrajectoryEstimate) and key == self.keys.estimate:
            if msg.valid:
                self._estimates.append(estimate_sample(msg))
            else:
                self._invalid += 1
        elif isinstance(msg, ThrowResult) and key == self.keys.throw_result:
            self._write(msg)

    def _write(self, result: ThrowResult) -> None:
        trace = ThrowTrace(throw_id=result.throw_id, truth=self._truth,
                           estimates=self._estimates, invalid_estimates=self._invalid,
                           result=result)
        self.dir.mkdir(parents=True, exist_ok=True)
        path = self.dir / f"{result.throw_id}.json"
        path.write_text(trace.model_dump_json() + "\n")
        self.written.append(path)
        self._truth, self._estimates, self._invalid = [], [], 0


def estimate_sample(msg: TrajectoryEstimate) -> EstimateSample:
    """The report's view of one valid estimate."""
    return EstimateSample(stamp=msg.stamp, method=msg.method, n_samples=msg.n_samples,
                          t_ref=msg.t_ref, p0=msg.p0, v0=msg.v0, drag_k=msg.drag_k,
                          gravity=msg.gravity, spin=msg.spin,
                          catch_point=msg.catch_point, catch_time=msg.catch_time,
                          residual_rms=msg.residual_rms)


def load_traces(out_dir: Path) -> list[ThrowTrace]:
    """All traces of a campaign folder, ordered by throw id (empty when there are none)."""
    folder = out_dir / TRACES_DIR
    if not folder.is_dir():
        return []
    traces = [ThrowTrace.model_validate(json.loads(p.read_text()))
              for p in folder.glob("*.json")]
    return sorted(traces, key=lambda t: t.throw_id)
