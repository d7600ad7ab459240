"""Judging one throw from ground truth: caught, intercepted or missed (docs/design.md section 7).

- The ball *arrives* when its centre, expressed in the palm frame (origin at the palm centre,
  z along the approach axis), comes within one ball radius (plus a margin) of the palm plane
  while in front of it (the crossing is interpolated between samples), or when it stops
  approaching the palm while inside the hand (held by fingers before touching the palm).
- *Intercepted*: at arrival the ball's centre lies within the palm square (side ``palm_side``).
- *Caught*: intercepted and, ``hold_time`` after arrival, the ball is still inside the closed
  hand (in front of the palm, within the fingers' reach) with the hand commanded closed.
- Otherwise *missed*. If the ball never reaches the palm, arrival is the crossing of the goal
  plane and the throw is decided once the ball is well past it, on the floor, or too late.
- The miss distance is the smallest distance from the ball's centre to the palm centre over
  the flight (whatever the outcome).
- An *early close*: the hand was commanded closed (its fingers started closing) while the
  ball was still in the pitcher's glove, i.e. at a time before the true release (whatever
  the outcome: such a throw may still be caught, if the hand opened again in time).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import numpy as np
import numpy.typing as npt

from services.ballistics import plane_distance, segment_crossing
from services.world import Ball, GoalPlane

NDArrayF = npt.NDArray[np.float64]

OutcomeKind = Literal["caught", "intercepted", "missed"]


@dataclass(frozen=True)
class ThrowOutcome:
    """How a throw ended."""

    outcome: OutcomeKind
    intercepted: bool  # the centre passed within the palm square at arrival
    caught: bool  # still held hold_time after arrival
    miss_distance: float  # [m] closest ball centre to palm centre distance
    arrival_time: float  # [s] ball reached the hand (or the goal plane if it never did)
    arrival_pos: tuple[float, float, float]  # [m] world ball centre at arrival
    arrival_offset: tuple[float, float]  # [m] ball centre in palm axes (x, y) at arrival
    decided_at: float  # [s] time of the decision
    early_close: bool = False  # the hand was commanded closed before the release


class Judge:
    """Decides one throw from a stream of ground-truth samples (pure, no clock)."""

    def __init__(
        self,
        palm_side: float = 0.11,
        ball_radius: float | None = None,
        hold_time: float = 0.5,
        hand_depth: float = 0.15,
        goal: GoalPlane | None = None,
        arrival_margin: float = 0.02,
        miss_settle: float = 0.1,
        timeout: float = 3.0,
    ) -> None:
        """Set the geometry and timing of the decision.

        Args:
            palm_side: side of the square palm [m].
            ball_radius: ball radius [m] (default: the standard world's ball).
            hold_time: caught = still held this long after arrival [s].
            hand_depth: how far in front of the palm a held ball's centre may be [m].
            goal: the goal plane, any point and normal (arrival when the palm is never
                reached; default: the standard world's, x = 1 m).
            arrival_margin: the ball arrives at palm-plane distance ball_radius + this [m].
            miss_settle: a miss is decided this long after arrival (closest approach) [s].
            timeout: a throw is decided missed this long after release at the latest [s].
        """
        self.palm_side = palm_side
        self.ball_radius = ball_radius if ball_radius is not None else Ball().radius_m
        self.hold_time = hold_time
        self.hand_depth = hand_depth
        self.goal = goal if goal is not None else GoalPlane()
        self._plane = (self.goal.origin, self.goal.unit_normal)  # (point, unit normal)
        self.arrival_margin = arrival_margin
        self.miss_settle = miss_settle
        self.timeout = timeout
        self.reset(None)

    def reset(self, release_time: float | None) -> None:
        """Forget the previous throw; ``release_time`` None means no throw is in flight."""
        self.release_time = release_time
        self._prev: tuple[float, NDArrayF, NDArrayF] | None = None  # t, ball world, ball palm
        self._min_dist = float("inf")
        self._arrival: tuple[float, NDArrayF, NDArrayF] | None = None
        self._intercepted = False
        self._plane_crossing: tuple[float, NDArrayF] | None = None
        self._outcome: ThrowOutcome | None = None
        self._early_close = False

    @property
    def early_close(self) -> bool:
        """Whether the hand was commanded closed before the release (this throw so far)."""
        return self._early_close

    def hand_command(self, t: float, close: bool) -> None:
        """The hand's command from time ``t`` on (call when it is applied, each period).

        A close commanded at a time before the release time is an early close: the
        fingers start closing while the ball is still in the glove (a time within 1 ns of
        the release is the release: times are sums of physics substeps).
        """
        if close and self.release_time is not None and t < self.release_time - 1e-9:
            self._early_close = True

    @property
    def arrived(self) -> bool:
        """Whether the ball has reached the hand (or the goal plane)."""
        return self._arrival is not None

    def outcome(self) -> ThrowOutcome | None:
        """The decision, or None until decided."""
        return self._outcome

    def update(
        self,
        t: float,
        ball_pos: NDArrayF,
        palm_rot: NDArrayF,
        palm_pos: NDArrayF,
        hand_closed: bool,
    ) -> ThrowOutcome | None:
        """Feed one sample (call at a steady rate, e.g. every control period).

        Args:
            t: time [s].
            ball_pos: ball centre in the world [m].
            palm_rot: world <- palm rotation (the camera frame's axes).
            palm_pos: palm centre in the world [m].
            hand_closed: the hand is commanded closed.

        Returns:
            The outcome once decided (then always the same), else None.
        """
        if self._outcome is not None or self.release_time is None or t < self.release_time:
            return self._outcome
        b = np.asarray(ball_pos, dtype=np.float64)
        p = palm_rot.T @ (b - palm_pos)  # [m] ball centre in palm axes
        self._min_dist = min(self._min_dist, float(np.linalg.norm(p)))
        level = self.ball_radius + self.arrival_margin
        if self._prev is not None and self._arrival is None:
            t0, b0, p0 = self._prev
            if p0[2] > level >= p[2] and p[2] > -self.ball_radius:
                s = (p0[2] - level) / (p0[2] - p[2])
                pa = p0 + s * (p - p0)
                ba = b0 + s * (b - b0)
                self._arrival = (t0 + s * (t - t0), ba, pa)
                h = self.palm_side / 2
                self._intercepted = bool(abs(pa[0]) <= h and abs(pa[1]) <= h)
            elif p[2] >= p0[2] and self._inside(p0):
                self._arrival = (t0, b0, p0)  # closest approach inside the hand
                self._intercepted = True
            if self._plane_crossing is None:
                self._plane_crossing = segment_crossing(t0, b0, t, b, *self._plane)
        self._prev = (t, b, p)
        self._decide(t, b, p, hand_closed)
        return self._outcome

    def _inside(self, p: NDArrayF) -> bool:
        h = self.palm_side / 2
        in_square = abs(p[0]) <= h and abs(p[1]) <= h
        return bool(in_square and -self.ball_radius <= p[2] <= self.hand_depth)

    def _held(self, p: NDArrayF, hand_closed: bool) -> bool:
        h = self.palm_side / 2 + 0.02
        return bool(
            hand_closed and abs(p[0]) <= h and abs(p[1]) <= h
            and -self.ball_radius <= p[2] <= self.hand_depth
        )

    def _decide(self, t: float, b: NDArrayF, p: NDArrayF, hand_closed: bool) -> None:
        if self._arrival is not None:
            ta, ba, pa = self._arrival
            if self._intercepted and t >= ta + self.hold_time:
                caught = self._held(p, hand_closed)
                self._finish("caught" if caught else "intercepted", ta, ba, pa, t)
            elif not self._intercepted and t >= ta + self.miss_settle:
                self._finish("missed", ta, ba, pa, t)
            return
        release = self.release_time if self.release_time is not None else 0.0
        past = self._plane_crossing is not None and plane_distance(b, *self._plane) < -0.5
        if past or b[2] < self.ball_radius * 0.5 or t > release + self.timeout:
            if self._plane_crossing is not None:
                tc, bc = self._plane_crossing
            else:
                tc, bc = t, b
            self._finish("missed", tc, bc, p, t)

    def _finish(
        self, kind: OutcomeKind, ta: float, ba: NDArrayF, pa: NDArrayF, t: float
    ) -> None:
        self._outcome = ThrowOutcome(
            outcome=kind,
            intercepted=kind != "missed",
            caught=kind == "caught",
            miss_distance=self._min_dist,
            arrival_time=float(ta),
            arrival_pos=(float(ba[0]), float(ba[1]), float(ba[2])),
            arrival_offset=(float(pa[0]), float(pa[1])),
            decided_at=float(t),
            early_close=self._early_close,
        )
