"""Optical rays: the joint-state history, the camera pose at exposure time and the ray buffer.

A measurement s = (X, Y) (normalised image coordinates, OpenCV camera axes) taken at exposure
time t becomes a ray of the world frame: origin c(t) and second point r = c + R s~ with
s~ = [X, Y, 1] (paper 4.1), where (R, c) is the camera pose from the robot's direct kinematics
at the joint state interpolated at t.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from schemas.errors import BallCatchError
from schemas.vision import BallMeasurement
from services.robot.kinematics import CameraPoseModel

FloatArray = npt.NDArray[np.float64]


class OutOfHistoryError(BallCatchError):
    """A measurement's exposure time lies outside the buffered joint-state history."""


class HistoryOrderError(BallCatchError):
    """A joint-state sample is older than the newest one already buffered."""


@dataclass(frozen=True)
class Observation:
    """One optical ray: exposure time, camera origin, camera orientation and image point."""

    t: float  # [s] exposure time, common time base
    c: FloatArray  # [m] (3,) camera origin, world frame
    R: FloatArray  # (3,3) world <- camera rotation
    s: tuple[float, float]  # [-] normalised image coordinates (X, Y)
    # [-] the ball's apparent radius in normalised image units (radius_px / focal_px); NaN:
    # not measured (the fit then has the ray alone)
    radius: float = math.nan

    def is_finite(self) -> bool:
        """True if every number in the observation is finite and the shapes are right."""
        if np.shape(self.c) != (3,) or np.shape(self.R) != (3, 3) or len(self.s) != 2:
            return False
        total = float(self.t) + float(np.sum(self.c)) + float(np.sum(self.R))
        return math.isfinite(total) and math.isfinite(self.s[0]) and math.isfinite(self.s[1])

    def direction(self) -> FloatArray:
        """Unit direction of the ray in the world frame, R s~ / |s~|."""
        s_tilde = np.array([self.s[0], self.s[1], 1.0])
        d: FloatArray = self.R @ s_tilde
        return d / np.linalg.norm(d)


class JointHistory:
    """Ring buffer of joint-state samples (t, q), interpolated linearly in time."""

    def __init__(self, capacity: int = 1000, nq: int = 7) -> None:
        """Keep at most ``capacity`` samples of ``nq`` joints (1000 at 2 ms = 2 s)."""
        if capacity < 2:
            raise ValueError("capacity must be at least 2")
        self.capacity = capacity
        self.nq = nq
        self._t = np.empty(2 * capacity)
        self._q = np.empty((2 * capacity, nq))
        self._start = 0
        self._end = 0

    def __len__(self) -> int:
        """Number of buffered samples."""
        return self._end - self._start

    def clear(self) -> None:
        """Forget every sample."""
        self._start = self._end = 0

    def push(self, t: float, q: FloatArray) -> None:
        """Append the sample (t [s], q (nq,)); the oldest is dropped when full.

        Raises:
            HistoryOrderError: t is not later than the newest buffered sample.
            ValueError: q has the wrong shape or t, q are not finite.
        """
        q_arr = np.asarray(q, np.float64)
        if q_arr.shape != (self.nq,) or not np.isfinite(t) or not np.all(np.isfinite(q_arr)):
            raise ValueError(f"joint sample must be finite with shape ({self.nq},)")
        if len(self) and t <= self._t[self._end - 1]:
            newest = self._t[self._end - 1]
            raise HistoryOrderError(
                f"joint sample at t={t:.6f} s is not after the newest ({newest:.6f} s)"
            )
        if self._end == 2 * self.capacity:  # compact: keep the newest capacity - 1
            keep = self.capacity - 1
            self._t[:keep] = self._t[self._end - keep : self._end]
            self._q[:keep] = self._q[self._end - keep : self._end]
            self._start, self._end = 0, keep
        self._t[self._end] = t
        self._q[self._end] = q_arr
        self._end += 1
        if len(self) > self.capacity:
            self._start += 1

    def span(self) -> tuple[float, float]:
        """(oldest, newest) buffered sample time [s]; raises OutOfHistoryError when empty."""
        if not len(self):
            raise OutOfHistoryError("joint-state history is empty")
        return float(self._t[self._start]), float(self._t[self._end - 1])

    def interpolate(self, t: float) -> FloatArray:
        """Joint vector at time t, linear between the two neighbouring samples.

        Raises:
            OutOfHistoryError: t is before the oldest or after the newest sample (a stale or
                future measurement, or no joint state received yet).
        """
        t0, t1 = self.span()
        if not (t0 <= t <= t1):
            raise OutOfHistoryError(
                f"exposure time {t:.6f} s outside the joint history [{t0:.6f}, {t1:.6f}] s"
            )
        ts = self._t[self._start : self._end]
        i = int(np.searchsorted(ts, t, side="right")) - 1
        i = min(max(i, 0), len(ts) - 2) if len(ts) > 1 else 0
        if len(ts) == 1:
            return np.array(self._q[self._start])
        qa, qb = self._q[self._start + i], self._q[self._start + i + 1]
        a = (t - ts[i]) / (ts[i + 1] - ts[i])
        return np.asarray(qa + a * (qb - qa), np.float64)


def camera_ray(
    history: JointHistory,
    kin: CameraPoseModel,
    t: float,
    X: float,
    Y: float,
) -> Observation:
    """The observation of image point (X, Y) exposed at t, with the camera pose at t.

    Raises:
        OutOfHistoryError: t is outside the buffered joint-state history.
    """
    q = history.interpolate(t)
    R, c = kin.camera_pose(q)
    return Observation(
        t=float(t), c=np.asarray(c, np.float64), R=np.asarray(R, np.float64), s=(float(X), float(Y))
    )


def measured_radius(m: BallMeasurement, focal_px: float, margin_px: float = 1.0) -> float:
    """The measurement's apparent radius [-] in normalised image units, NaN where unusable.

    ``radius_px / focal_px`` (``focal_px`` the camera's focal length); NaN when the ball was
    not found or no radius measured, and when its disc (u, v, r) plus ``margin_px`` is not
    wholly inside the window it was found in (a ball cut by the window's edge looks smaller
    than it is, and so farther).
    """
    r = float(m.radius_px)
    if not (m.found and math.isfinite(r) and r > 0.0 and focal_px > 0.0):
        return math.nan
    roi, reach = m.roi, r + margin_px
    inside = (roi.x0 <= m.u - reach and m.u + reach <= roi.x0 + roi.w - 1
              and roi.y0 <= m.v - reach and m.v + reach <= roi.y0 + roi.h - 1)
    return r / focal_px if inside else math.nan


class RayBuffer:
    """The rays of the current throw, as arrays the fits use directly.

    Per sample: time t, camera origin c, second ray point r = c + R s~ (Eq. (8)), unit direction
    d, and an orthonormal basis U (2, 3) of the plane perpendicular to d whose first row is the
    camera's x axis made perpendicular to d (so the residuals are along image X and Y), and the
    apparent radius (normalised image units, NaN where not measured).
    """

    def __init__(self, capacity: int = 400) -> None:
        """Keep at most ``capacity`` rays (the oldest are dropped)."""
        self.capacity = capacity
        self._t = np.empty(2 * capacity)
        self._c = np.empty((2 * capacity, 3))
        self._r = np.empty((2 * capacity, 3))
        self._d = np.empty((2 * capacity, 3))
        self._u = np.empty((2 * capacity, 2, 3))
        self._rad = np.empty(2 * capacity)
        self._has_radius = False  # a ray with a measured radius was added since clear()
        self._a = 0
        self._b = 0

    @property
    def n(self) -> int:
        """Number of rays buffered."""
        return self._b - self._a

    def clear(self) -> None:
        """Forget every ray."""
        self._a = self._b = 0
        self._has_radius = False

    def append(self, obs: Observation) -> None:
        """Add one (finite) observation."""
        if self._b == 2 * self.capacity:
            keep = min(self.capacity - 1, self.n)  # dropped rays stay dropped
            for arr in (self._t, self._c, self._r, self._d, self._u, self._rad):
                arr[:keep] = arr[self._b - keep : self._b]
            self._a, self._b = 0, keep
        s_tilde = np.array([obs.s[0], obs.s[1], 1.0])
        ray = obs.R @ s_tilde  # [m] r - c, the paper's second point minus the origin
        d = ray / np.linalg.norm(ray)
        u1 = obs.R[:, 0] - d * float(obs.R[:, 0] @ d)
        u1 /= np.linalg.norm(u1)
        u2 = np.array(
            [d[1] * u1[2] - d[2] * u1[1], d[2] * u1[0] - d[0] * u1[2], d[0] * u1[1] - d[1] * u1[0]]
        )
        i = self._b
        self._t[i] = obs.t
        self._c[i] = obs.c
        self._r[i] = obs.c + ray
        self._d[i] = d
        self._u[i, 0] = u1
        self._u[i, 1] = u2
        rad = float(obs.radius)
        if math.isfinite(rad) and rad > 0.0:
            self._rad[i] = rad
            self._has_radius = True
        else:
            self._rad[i] = math.nan
        self._b += 1
        if self.n > self.capacity:
            self._a += 1

    @property
    def t(self) -> FloatArray:
        """Sample times [s] (n,)."""
        return self._t[self._a : self._b]

    @property
    def c(self) -> FloatArray:
        """Camera origins [m] (n, 3)."""
        return self._c[self._a : self._b]

    @property
    def r(self) -> FloatArray:
        """Second ray points r = c + R s~ [m] (n, 3)."""
        return self._r[self._a : self._b]

    @property
    def d(self) -> FloatArray:
        """Unit ray directions (n, 3)."""
        return self._d[self._a : self._b]

    @property
    def U(self) -> FloatArray:
        """Perpendicular bases (n, 2, 3)."""
        return self._u[self._a : self._b]

    @property
    def has_radius(self) -> bool:
        """Whether any ray since the last ``clear`` carried a measured radius (may be dropped)."""
        return self._has_radius

    @property
    def radius(self) -> FloatArray:
        """Apparent radii [-] (n,), normalised image units; NaN: not measured."""
        return self._rad[self._a : self._b]

    def drop_first(self, k: int) -> None:
        """Forget the ``k`` oldest rays (a prefix found not to be free flight)."""
        self._a = min(self._a + max(k, 0), self._b)

    def tail(self, i: int) -> RayBuffer:
        """A copy holding the rays from index ``i`` on (the newest ``n - i``)."""
        out = RayBuffer(self.capacity)
        m = self.n - i
        for src, dst in ((self._t, out._t), (self._c, out._c), (self._r, out._r),
                         (self._d, out._d), (self._u, out._u), (self._rad, out._rad)):
            dst[:m] = src[self._a + i : self._b]
        out._b = m
        out._has_radius = self._has_radius
        return out
