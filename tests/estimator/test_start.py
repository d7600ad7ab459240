"""The "best" fit's start cannot diverge: linear start, barrier, warm start only while it fits."""

from __future__ import annotations

import numpy as np
import pytest

from estimator_service.config import EstimatorConfig
from estimator_service.core import EstimateResult, TrajectoryEstimator
from services.world import ThrowPrior, WorldConfig
from tests.estimator.flights import Flight, make_flight

# With the old start (the App. B throw moved onto the newest ray, commit b980501) seeds 2-8 of
# these flights, 7 of 10, had no estimate 100 ms before the plane: "fit diverged (ball behind
# the camera)" with known drag, "non-finite fit" with the drag estimated as here.
BACK_LOOKING = [(s, 0.4 + 0.04 * s, 0.01 + 0.025 * s) for s in range(10)]


def _cfg(f: Flight, **kw: object) -> EstimatorConfig:
    return EstimatorConfig(
        focal_px=f.focal_px,
        pixel_sigma_px=0.2, drag="estimate", drag_k_prior_std=0.2, **kw,
    )


def _run(f: Flight, cfg: EstimatorConfig, world: WorldConfig | None = None) -> list[EstimateResult]:
    est = TrajectoryEstimator(cfg, world=world if world is not None else f.world())
    return [est.add(o) for o in f.observations()]


def _at(f: Flight, results: list[EstimateResult], before_s: float) -> EstimateResult:
    return [r for t, r in zip(f.times, results, strict=True) if t <= f.catch_time - before_s][-1]


@pytest.mark.parametrize(("seed", "duration", "k"), BACK_LOOKING)
def test_back_looking_drag_flights_converge(seed: int, duration: float, k: float) -> None:
    """Drag flights (k 0.01-0.24 1/m), a catcher's camera: valid, within 3 cm, 100 ms before.

    The flights come towards -x like the campaign's throws, so the old fixed start (the mean
    handball throw) was pointed the right way; 7 of 10 still failed with it.
    """
    f = make_flight(seed, duration, k, heading=np.pi)
    res = _run(f, _cfg(f))
    assert not any("diverged" in r.reason for r in res[40:])
    r = _at(f, res, 0.1)
    assert r.valid, r.reason
    assert np.linalg.norm(r.catch_point - f.catch_point) < 0.03
    assert abs(r.catch_time - f.catch_time) < min(0.03, 3.0 * r.catch_time_std + 1e-3)


def test_flights_in_any_direction_converge() -> None:
    """Headings all round the compass (Eq. (8)'s planes degenerate for rays along world y)."""
    for seed, heading in enumerate(np.linspace(-np.pi, np.pi, 6, endpoint=False)):
        f = make_flight(100 + seed, 0.6, 0.1, heading=float(heading))
        r = _at(f, _run(f, _cfg(f)), 0.1)
        assert r.valid, (heading, r.reason)
        assert np.linalg.norm(r.catch_point - f.catch_point) < 0.03


def test_the_fit_does_not_start_from_the_prior() -> None:
    """An absurd App. B prior changes nothing: the start is the linear solve of the data."""
    f = make_flight(3, 0.6, 0.05, heading=np.pi)
    good = _run(f, _cfg(f))
    odd_prior = ThrowPrior(release_pos=(-20.0, 30.0, 9.0), release_vel=(9, 9, 9))
    odd = _run(f, _cfg(f), f.world().model_copy(update={"prior": odd_prior}))
    for a, b in zip(good[20:], odd[20:], strict=True):
        assert a.valid == b.valid
        if a.valid:
            np.testing.assert_array_equal(a.catch_point, b.catch_point)


def test_a_warm_start_that_stops_fitting_is_dropped() -> None:
    """A warm solution put behind the camera is rejected and the linear start recovers."""
    f = make_flight(4, 0.7, 0.1, heading=np.pi)
    obs = f.observations()
    est = TrajectoryEstimator(_cfg(f), world=f.world())
    for o in obs[:60]:
        est.add(o)
    fitter = est._fitter
    assert fitter._theta is not None
    rejected = fitter.n_warm_rejected
    fitter._theta = fitter._theta.copy()
    fitter._theta[:3] = obs[59].c - 2.0 * obs[59].direction()  # 2 m behind the camera
    r = est.add(obs[60])
    assert fitter.n_warm_rejected == rejected + 1
    assert r.valid
    for o in obs[61:]:
        r = est.add(o)
    assert np.linalg.norm(r.catch_point - f.catch_point) < 0.03
