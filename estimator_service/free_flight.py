"""Where the ball's free flight begins in the estimator's own samples.

The vision service declares the release from the ball's image offset against the pitcher's
glove (a sub-pixel test, ``vision_service.pitcher``). When it fires early (bright light or
blur changing the blobs, a glove lunging through a short throw's wind-up) the first samples
the estimator gets are of the ball still in the hand: accelerated by the arm (40-150 m/s^2,
``sim_service.core.GlovePath``), not by gravity and drag alone, so no one arc of the flight
model (Eq. (9), or with drag) passes through all their rays. The fit on them is poor (its
residuals, in units of the configured image noise, well above 1 per degree of freedom) or
fails.

:func:`find_start` then looks for the free flight in the samples: a fit of a tail of them
alone (the newest half, else the newest ``free_flight_min_samples``) that is consistent
(``rss / dof <= free_flight_chi2``), extended backwards over every older sample that the
same arc explains (its ray-perpendicular residual, Eq. (8)'s ray against the arc's position,
within ``free_flight_gate_sigma`` times the noise). The older samples up to the last two in a
row that it does not explain are the glove-bound prefix; the free flight starts after them
(a single stray sample is left to the fit's outlier gate). A held sample differs from the arc
by (a_hand - g) dt^2 / 2, about 1.2 px two frames before the release at 6.5 m, 2.8 px three
frames before: the start found is within about two frames of the real release.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from estimator_service.config import EstimatorConfig
from estimator_service.fitter import BestFitter, RayFit
from estimator_service.ray_fit import ray_residuals
from estimator_service.rays import RayBuffer
from services.ballistics import model_positions, vacuum_positions
from services.world import WorldConfig

FloatArray = npt.NDArray[np.float64]


@dataclass(frozen=True)
class FreeFlightStart:
    """Outcome of :func:`find_start`: the index of the first free-flight sample."""

    start: int  # index into the buffer searched (0: every sample is free flight)
    t_start: float  # [s] that sample's exposure time
    tail_rss_per_dof: float  # [-] the consistent tail fit's rss / dof, noise units


def consistent(fit: RayFit, cfg: EstimatorConfig) -> bool:
    """A fit that explains its samples as one arc: residuals within the noise (rss / dof)."""
    return bool(fit.ok and fit.dof > 0 and fit.rss <= cfg.free_flight_chi2 * fit.dof)


def tail_starts(n: int, min_tail: int) -> list[int]:
    """Indices where the tails tried begin: the newest half, then the newest ``min_tail``."""
    out: list[int] = []
    for i in (n // 2, n - min_tail):
        if 0 < i <= n - min_tail and i not in out:
            out.append(i)
    return out


def explained(buf: RayBuffer, fit: RayFit, cfg: EstimatorConfig,
              world: WorldConfig) -> npt.NDArray[np.bool_]:
    """Which samples of ``buf`` the arc of ``fit`` (state at the newest sample) explains.

    A sample is explained when its residual e = U (p - c) / rho (``ray_fit``) is within
    ``free_flight_gate_sigma`` times the configured noise and the arc lies in front of
    the camera there.
    """
    g = world.g
    tau = buf.t - float(buf.t[-1])
    if fit.k > 0.0:
        P, _ = model_positions(fit.x, fit.k, None, g, tau, cfg.rk4_step_s, False, False)
    else:
        P = vacuum_positions(fit.x, g, tau)
    e, _ = ray_residuals(buf, P)
    depth = np.einsum("ni,ni->n", buf.d, P - buf.c)  # [m] unclipped
    z = np.sqrt(np.sum(e * e, axis=1)) / cfg.sigma_norm
    return np.asarray((z <= cfg.free_flight_gate_sigma) & (depth >= cfg.min_depth_m), np.bool_)


def prefix_end(ok: npt.NDArray[np.bool_], i: int) -> int:
    """The first index after the last two consecutive unexplained samples before ``i``."""
    for j in range(i - 1, 0, -1):
        if not ok[j] and not ok[j - 1]:
            return j + 1
    return 0


def find_start(buf: RayBuffer, cfg: EstimatorConfig, world: WorldConfig,
               max_rounds: int = 3) -> FreeFlightStart | None:
    """The free flight in ``buf`` (see the module doc); None when no tail is one arc.

    The arc of a short tail, extrapolated backwards, drifts from a real flight's older
    samples too; so the segment found is fitted again and extended again (up to
    ``max_rounds`` fits) until its start stays put: a flight extends to its first sample,
    a glove-bound prefix stays out.
    """
    n = buf.n
    for i in tail_starts(n, cfg.free_flight_min_samples):
        fit = BestFitter(cfg, world).update(buf.tail(i))
        if not consistent(fit, cfg):
            continue
        start = prefix_end(explained(buf, fit, cfg, world), i)
        for _ in range(max_rounds - 1):
            if start == 0:
                break
            longer = BestFitter(cfg, world).update(buf.tail(start))
            if not consistent(longer, cfg):
                break
            fit = longer
            new = prefix_end(explained(buf, fit, cfg, world), start)
            if new == start:
                break
            start = new
        return FreeFlightStart(start, float(buf.t[start]), fit.rss / fit.dof)
    return None
