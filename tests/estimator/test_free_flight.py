"""The free flight in the estimator's own samples: a glove-bound prefix is found and dropped."""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from estimator_service.config import EstimatorConfig
from estimator_service.core import TrajectoryEstimator, vacuum_crossing
from estimator_service.free_flight import find_start, prefix_end, tail_starts
from estimator_service.rays import RayBuffer
from services.world import WorldConfig
from tests.estimator.synth import G, observe

FPS = 112.0
P_REL = np.array([7.15, 0.1, 1.8])  # [m] release point
V_REL = np.array([-8.2, -0.1, 3.35])  # [m/s] release velocity
A_HAND = np.array([40.0, 0.0, -95.0])  # [m/s^2] the hand's (centripetal) acceleration
T_REL = 0.30  # [s]
CFG = EstimatorConfig(method="best", drag="off")


def held_then_flight(t_rel: float) -> Callable[[float], np.ndarray]:
    """The ball in the hand (accelerated by it) until ``t_rel``, then Eq. (9).

    Position and velocity are continuous at the release; only the acceleration jumps
    (from the hand's to gravity), as at a real release.
    """

    def traj(t: float) -> np.ndarray:
        tau = t - t_rel
        acc = A_HAND if tau < 0.0 else G
        return P_REL + V_REL * tau + 0.5 * acc * tau * tau

    return traj


def _run(times: np.ndarray, t_rel: float, sigma_px: float = 0.1) -> TrajectoryEstimator:
    est = TrajectoryEstimator(CFG, world=WorldConfig())
    for o in observe(held_then_flight(t_rel), times, sigma=sigma_px / 500.0, seed=3):
        res = est.add(o)
    assert res.valid
    return est


def test_a_glove_bound_prefix_is_found_and_dropped() -> None:
    """A release declared 0.25 s early: the fit ends on the free flight, from the release."""
    times = np.arange(round(0.05 * FPS), round(0.75 * FPS)) / FPS  # declared at 0.05 s
    est = TrajectoryEstimator(CFG, world=WorldConfig())
    results = [est.add(o) for o in observe(held_then_flight(T_REL), times, sigma=0.1 / 500.0,
                                           seed=3)]
    last = results[-1]
    n_held = int(np.sum(times < T_REL))
    # the last held frames differ from the arc by (a_hand - g) dt^2 / 2, under the gate
    assert 0 <= n_held - est.n_dropped <= 3, (est.n_dropped, n_held)
    assert last.valid and last.free_flight
    assert -3.0 / FPS <= last.t_free - T_REL <= 0.0, (last.t_free - T_REL) * FPS
    truth = vacuum_crossing(np.concatenate((P_REL, V_REL)), G, np.array([1.0, 0.0, 0.0]),
                            np.array([1.0, 0.0, 0.0]))
    assert np.linalg.norm(last.catch_point - truth.point) < 0.01
    # while the prefix was in the fit, no estimate was marked free flight and stable
    assert not any(r.free_flight and r.stable_cov and r.t_free < T_REL - 3.0 / FPS
                   for r in results)


def test_a_flight_from_its_release_keeps_every_sample() -> None:
    """Declared at the release: nothing is dropped, the first sample is the start."""
    times = np.arange(round(T_REL * FPS) + 1, round(0.75 * FPS)) / FPS
    est = _run(times, T_REL)
    assert est.n_dropped == 0
    assert est.n_samples == times.size


def test_find_start_on_a_buffer_with_a_held_prefix() -> None:
    """The start found is the first flight sample, within three frames before it."""
    times = np.arange(round(0.1 * FPS), round(0.6 * FPS)) / FPS
    buf = RayBuffer(400)
    for o in observe(held_then_flight(T_REL), times, sigma=0.1 / 500.0, seed=5):
        buf.append(o)
    found = find_start(buf, CFG, TrajectoryEstimator(CFG, world=WorldConfig()).world)
    assert found is not None
    assert -3.0 / FPS <= found.t_start - T_REL <= 0.0, (found.t_start - T_REL) * FPS


def test_a_held_ball_alone_is_not_free_flight_before_the_span() -> None:
    """A ball held all along is not marked free flight on its rays alone, before the span.

    Over a short window one monocular arc can pass near the rays of a ball the hand
    accelerates (the depth and velocity absorb it): consistency alone cannot tell, so an
    estimate counts as free flight only once the vision service saw the ball leave the
    glove, or after ``free_flight_min_span_s`` of consistent samples.
    """
    times = np.arange(0, round(0.3 * FPS)) / FPS
    obs = observe(held_then_flight(0.5), times, sigma=0.1 / 500.0, seed=5)
    est = TrajectoryEstimator(CFG, world=WorldConfig())
    assert not any(est.add(o).free_flight for o in obs)
    est = TrajectoryEstimator(CFG, world=WorldConfig())
    est.set_separated(True)  # the vision's word, not the rays'; and a span of 0.2 s
    free = [o.t for o in obs if est.add(o).free_flight]
    assert free and free[0] >= times[0] + CFG.free_flight_min_span_separated_s


def test_prefix_end_skips_a_single_stray_sample() -> None:
    """Two unexplained samples in a row end the prefix; one alone is the outlier gate's."""
    ok = np.array([False, False, True, True, False, True, True, True])
    assert prefix_end(ok, 6) == 2
    assert prefix_end(np.ones(8, dtype=bool), 6) == 0
    assert tail_starts(40, 16) == [20, 24]
    assert tail_starts(20, 16) == [4]
