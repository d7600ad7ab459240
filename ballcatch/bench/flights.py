"""Estimator bench on real-flight-like data: drag 0.01-0.25 1/m, spin, a catcher's camera.

Each flight lasts 0.35-0.9 s; its drag constant is uniform in 0.01-0.25 1/m (a handball is
about 0.02, a table-tennis ball about 0.18); the "spin" section adds a Magnus acceleration
w x v of 1.5-4.5 m/s^2 at release (w perpendicular to the release velocity). The physics is
SciPy's DOP853 on a = g - k |v| v + w x v, not the estimator's propagators. The camera sits
where a catcher would be, 0.3-0.6 m beyond the end of the flight, moves 0.2-0.4 m sideways
during it and looks at the ball (146 Hz, 600 px, 0.2 px noise): it looks back along the
flight, the monocular geometry at its weakest. The goal plane goes through the end of the
flight, against its horizontal velocity. Estimates 200 and 100 ms before the plane are
compared with the truth: valid fraction, catch-point and catch-time errors, and the 2-sigma
coverage (the fraction of the in-plane catch-point error components within twice their
standard deviation; 0.95 for an honest covariance).

"best" runs as ``ballcatch estimate`` did before issue 27 (drag estimated with a 0.2 1/m
prior, spin by its F-test, 0.3 px assumed noise; not the command's ``BEST_SETTINGS`` for short
real flights, which ``ballcatch bench estimator --flights`` measures); "paper" is Eq.
(8)-(11). The seeds (20000 on) are not those the estimator was tuned or tested on.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Literal

import numpy as np
import numpy.typing as npt
from scipy.integrate import solve_ivp

from estimator_service.config import EstimatorConfig
from estimator_service.core import EstimateResult, TrajectoryEstimator
from estimator_service.rays import Observation
from services.world import GoalPlane, WorldConfig

FloatArray = npt.NDArray[np.float64]
WORLD = WorldConfig()
G = WORLD.g
FPS = 146.0  # [Hz]
FOCAL_PX = 600.0  # [px]
SIGMA_PX = 0.2  # [px]
FIRST_SEED = 20000
HORIZONS_MS = (200, 100)


@dataclass(frozen=True)
class BenchFlight:
    """Observations of one flight and the truth at the goal plane."""

    obs: list[Observation]
    goal_point: FloatArray
    goal_normal: FloatArray
    catch_time: float  # [s]


def _integrate(p0: FloatArray, v0: FloatArray, k: float, w: FloatArray,
               times: FloatArray) -> tuple[FloatArray, FloatArray]:
    def rhs(_t: float, y: FloatArray) -> FloatArray:
        v = y[3:]
        return np.concatenate((v, G - k * np.linalg.norm(v) * v + np.cross(w, v)))

    sol = solve_ivp(rhs, (0.0, float(times[-1])), np.concatenate((p0, v0)), method="DOP853",
                    t_eval=times, rtol=1e-10, atol=1e-10)
    return sol.y[:3].T, sol.y[3:].T


def _look_at(c: FloatArray, target: FloatArray) -> FloatArray:
    z = (target - c) / np.linalg.norm(target - c)
    x = np.cross(z, np.array([0.0, 0.0, 1.0]))
    x /= np.linalg.norm(x)
    return np.column_stack((x, np.cross(z, x), z))


def make_bench_flight(seed: int, spin: bool) -> BenchFlight:
    """One seeded flight of the bench (see the module doc)."""
    rng = np.random.default_rng([seed, 19])
    duration = rng.uniform(0.35, 0.9)
    k = rng.uniform(0.01, 0.25)
    hd = rng.uniform(-np.pi, np.pi)
    u = np.array([np.cos(hd), np.sin(hd), 0.0])
    p0 = np.array([rng.uniform(-1, 1), rng.uniform(-1, 1), rng.uniform(0.9, 1.4)])
    v0 = (rng.uniform(2.5, 6.0) / duration) * u
    v0[2] = (rng.uniform(-0.4, 0.3) + 0.5 * -G[2] * duration**2) / duration
    w = np.zeros(3)
    if spin:
        a = rng.normal(size=3)
        a -= v0 * (a @ v0) / (v0 @ v0)
        w = a / np.linalg.norm(a) * rng.uniform(1.5, 4.5) / np.linalg.norm(v0)
    times = (np.arange(int(duration * FPS) + 1) + rng.uniform(0, 1)) / FPS
    times = times[times < duration]
    P, V = _integrate(p0, v0, k, w, np.append(times, duration))
    uh = V[-1] * np.array([1.0, 1.0, 0.0])
    uh /= np.linalg.norm(uh)
    side = np.cross(np.array([0.0, 0.0, 1.0]), uh)
    c_end = P[-1] + rng.uniform(0.3, 0.6) * uh + rng.uniform(-0.15, 0.15) * side
    c_end[2] += rng.uniform(-0.15, 0.15)
    move = rng.uniform(0.2, 0.4) * (side * rng.choice([-1.0, 1.0]) + 0.3 * rng.normal(size=3))
    obs = []
    for t, p in zip(times, P[:-1], strict=True):
        s = t / duration
        c = c_end - move * (1.0 - s * s * (3.0 - 2.0 * s))
        R = _look_at(c, p + 0.03 * rng.normal(size=3))
        q = R.T @ (p - c)
        X, Y = q[:2] / q[2] + rng.normal(0.0, SIGMA_PX / FOCAL_PX, 2)
        obs.append(Observation(t=float(t), c=c, R=R, s=(float(X), float(Y))))
    return BenchFlight(obs, P[-1], -uh, float(duration))


def _config(f: BenchFlight, method: Literal["paper", "best"]) -> EstimatorConfig:
    return EstimatorConfig(
        method=method, focal_px=FOCAL_PX, pixel_sigma_px=0.3, drag="estimate", drag_k_prior_std=0.2,
        spin="auto",
    )


def _world(f: BenchFlight) -> WorldConfig:
    return WorldConfig(goal=GoalPlane(point=tuple(f.goal_point), normal=tuple(f.goal_normal)))


def _inside_2_sigma(f: BenchFlight, r: EstimateResult) -> list[float]:
    n = f.goal_normal
    a1 = np.cross(n, np.array([0.0, 0.0, 1.0]))
    a1 /= np.linalg.norm(a1)
    e = r.catch_point - f.goal_point
    return [float(abs(e @ a) <= 2.0 * np.sqrt(a @ r.catch_cov @ a)) for a in (a1, np.cross(n, a1))]


def _pct(vals: list[float], q: float) -> float:
    arr = np.asarray([v for v in vals if np.isfinite(v)])
    return float(np.percentile(arr, q)) if arr.size else float("nan")


def run_flight_bench(n_flights: int = 60) -> dict[str, float]:
    """The real-flight-like sections: ``flights_{drag,spin}_{paper,best}_...`` keys.

    Per section and method: ``valid_frac_at_{200,100}ms``, ``pos_err_m_p50_at_...``,
    ``pos_err_m_p95_at_...``, ``time_err_s_p50_at_...``, ``cover2_at_...`` (2-sigma coverage
    of the valid estimates), ``update_ms_p50``, ``update_ms_p95`` (every ``add``, wall time),
    ``update_cpu_ms_p50``, ``update_cpu_ms_p95`` (the same in thread CPU time), and
    ``flights`` (the count).
    """
    out: dict[str, float] = {"flights": float(n_flights)}
    methods: tuple[Literal["paper"], Literal["best"]] = ("paper", "best")
    for section in ("drag", "spin"):
        flights = [make_bench_flight(FIRST_SEED + i, section == "spin") for i in range(n_flights)]
        for m in methods:
            pos: dict[int, list[float]] = {h: [] for h in HORIZONS_MS}
            tim: dict[int, list[float]] = {h: [] for h in HORIZONS_MS}
            cov: dict[int, list[float]] = {h: [] for h in HORIZONS_MS}
            upd: list[float] = []
            upd_cpu: list[float] = []
            for f in flights:
                est = TrajectoryEstimator(_config(f, m), world=_world(f))
                res = []
                for o in f.obs:
                    c0 = time.thread_time()
                    t0 = time.perf_counter()
                    res.append(est.add(o))
                    upd.append(1e3 * (time.perf_counter() - t0))
                    upd_cpu.append(1e3 * (time.thread_time() - c0))
                for h in HORIZONS_MS:
                    t_cut = f.catch_time - h / 1000.0
                    avail = [r for r, o in zip(res, f.obs, strict=True) if o.t <= t_cut]
                    r = avail[-1] if avail else None
                    if r is None or not r.valid:
                        pos[h].append(np.nan)
                        tim[h].append(np.nan)
                        continue
                    pos[h].append(float(np.linalg.norm(r.catch_point - f.goal_point)))
                    tim[h].append(abs(r.catch_time - f.catch_time))
                    cov[h] += _inside_2_sigma(f, r)
            pre = f"flights_{section}_{m}_"
            for h in HORIZONS_MS:
                out[f"{pre}valid_frac_at_{h}ms"] = float(np.mean(np.isfinite(pos[h])))
                out[f"{pre}pos_err_m_p50_at_{h}ms"] = _pct(pos[h], 50)
                out[f"{pre}pos_err_m_p95_at_{h}ms"] = _pct(pos[h], 95)
                out[f"{pre}time_err_s_p50_at_{h}ms"] = _pct(tim[h], 50)
                out[f"{pre}cover2_at_{h}ms"] = float(np.mean(cov[h])) if cov[h] else np.nan
            out[f"{pre}update_ms_p50"] = _pct(upd, 50)
            out[f"{pre}update_ms_p95"] = _pct(upd, 95)
            out[f"{pre}update_cpu_ms_p50"] = _pct(upd_cpu, 50)
            out[f"{pre}update_cpu_ms_p95"] = _pct(upd_cpu, 95)
    return out
