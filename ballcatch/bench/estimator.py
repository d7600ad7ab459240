"""Estimator bench: both estimators on the seeded standard campaign, against ground truth.

For every throw of ``ThrowGenerator`` (docs/design.md section 7) the truth is integrated with drag
and observed by a simulated palm camera at 112 fps. The camera motion is a STAND-IN FOR THE
CONTROLLER (not the controller's law): the camera starts at the home pose (0.90, 0, 1.30) looking
along +x, at 0.15 s after release it starts a minimum-jerk move (10u^3 - 15u^4 + 6u^5) towards
(0.90, y_a, z_a) (the true arrival point 10 cm behind the goal plane) that ends 50 ms before
arrival, and it keeps its optical axis on the ball as seen 30 ms earlier (a tracking lag, so
the ball is slightly off-centre). Measurements: pinhole f = 500 px, Gaussian noise sigma 0.3 px
on u and v, and 1% outliers displaced 10-40 px. Both estimators ("paper" and "best") are fed
the same observations; the catch point and catch time of the newest estimate available 300,
200 and 100 ms before arrival are compared with the truth. Update times are wall-clock
(perf_counter) of ``TrajectoryEstimator.add`` at 50 and 120 samples, the latter on a separate
set of long (1.2 s) throws.
"""

from __future__ import annotations

import time
from typing import Literal

import numpy as np
import numpy.typing as npt

from ballcatch.bench.flights import run_flight_bench
from estimator_service.config import EstimatorConfig
from estimator_service.core import EstimateResult, TrajectoryEstimator
from estimator_service.paper import fit_paper
from estimator_service.ray_fit import linear_ray_fit
from estimator_service.rays import Observation
from services.ballistics import sample_trajectory
from services.world import WorldConfig
from sim_service.throws import ThrowGenerator, ThrowSpec

FloatArray = npt.NDArray[np.float64]

FPS = 112.0  # [Hz]
FOCAL_PX = 500.0  # [px]
HOME = np.array([0.90, 0.0, 1.30])  # [m] camera home position
MOVE_START_S = 0.15  # [s] after release
MOVE_END_BEFORE_S = 0.05  # [s] before arrival
LOOK_LAG_S = 0.03  # [s] the camera looks at where the ball was this long ago
HORIZONS_MS = (300, 200, 100)


def look_at(c: FloatArray, target: FloatArray) -> FloatArray:
    """World <- camera rotation with the optical axis (camera z) from c to target, x ~ world -y."""
    z = target - c
    z = z / np.linalg.norm(z)
    x = np.cross(z, np.array([0.0, 0.0, 1.0]))
    x = x / np.linalg.norm(x)
    y = np.cross(z, x)
    return np.column_stack((x, y, z))


def camera_position(t: float, spec: ThrowSpec) -> FloatArray:
    """The stand-in camera motion: minimum jerk from home towards the arrival point."""
    target = np.array([HOME[0], spec.arrival_point[1], spec.arrival_point[2]])
    dur = spec.flight_time - MOVE_END_BEFORE_S - MOVE_START_S
    u = float(np.clip((t - MOVE_START_S) / dur, 0.0, 1.0))
    s = u**3 * (10.0 - 15.0 * u + 6.0 * u * u)
    return np.asarray(HOME + s * (target - HOME), np.float64)


def simulate_observations(
    spec: ThrowSpec,
    rng: np.random.Generator,
    t_end: float,
    outlier_rate: float = 0.01,
    sigma_px: float = 0.3,
) -> list[Observation]:
    """Noisy observations of the throw from release (t = 0) up to ``t_end``."""
    g = WorldConfig().g
    phase = rng.uniform(0.0, 1.0 / FPS)
    times = np.arange(phase, t_end, 1.0 / FPS)
    look_times = np.maximum(times - LOOK_LAG_S, 0.0)
    uniq, inv = np.unique(np.concatenate((times, look_times)), return_inverse=True)
    P_u, _ = sample_trajectory(
        np.array(spec.release_pos), np.array(spec.release_vel), spec.drag_k, g, uniq
    )
    P = P_u[inv]
    P_now, P_look = P[: times.size], P[times.size :]
    obs = []
    for t, p, pl in zip(times, P_now, P_look, strict=True):
        c = camera_position(float(t), spec)
        R = look_at(c, pl)
        q = R.T @ (p - c)
        uv = FOCAL_PX * q[:2] / q[2] + rng.normal(0.0, sigma_px, 2)
        if rng.uniform() < outlier_rate:
            ang = rng.uniform(0.0, 2.0 * np.pi)
            uv = uv + rng.uniform(10.0, 40.0) * np.array([np.cos(ang), np.sin(ang)])
        X, Y = uv / FOCAL_PX
        obs.append(Observation(t=float(t), c=c, R=R, s=(float(X), float(Y))))
    return obs


def _pct(vals: list[float], q: float) -> float:
    arr = np.asarray([v for v in vals if np.isfinite(v)])
    return float(np.percentile(arr, q)) if arr.size else float("nan")


def _time_linear_fit(est: TrajectoryEstimator, method: str, reps: int = 20) -> float:
    """Time [ms] of the linear solve alone on the estimator's rays.

    Eq. (11) for "paper", the depth-normalised drag-free linear fit for "best".
    """
    buf, cfg = est._buf, est.cfg
    t_ref = float(buf.t[-1])
    g = est.world.g
    mask = np.ones(buf.n, dtype=bool)
    rho = np.full(buf.n, 3.0)
    t0 = time.perf_counter()
    for _ in range(reps):
        if method == "paper":
            fit_paper(buf.t, buf.c, buf.r, t_ref, cfg, g)
        else:
            linear_ray_fit(buf, t_ref, g, rho, mask, cfg.max_cond)
    return 1e3 * (time.perf_counter() - t0) / reps


def run_estimator_bench(
    n_throws: int = 200, seed: int = 0, n_timing: int = 10, n_flights: int = 60
) -> dict[str, float]:
    """Catch-point / catch-time errors and update times of "paper" and "best".

    Args:
        n_throws: throws of the standard campaign (seeds seed .. seed + n_throws - 1).
        seed: first throw seed (the noise seed is derived from it).
        n_timing: long throws used for the update time at 120 samples.
        n_flights: flights per section of :func:`bench_flights.run_flight_bench` (0: none).

    Returns:
        A flat dict: ``throws``, and per prefix ``paper_``/``best_``: ``pos_err_m_p50_at_{300,
        200,100}ms``, ``pos_err_m_p95_at_...``, ``time_err_s_p50_at_...``,
        ``time_err_s_p95_at_...``, ``valid_frac_at_...``, ``stable_frac_at_...``,
        ``update_ms_p50_n50``, ``update_ms_p50_n120``, ``update_ms_p95_n120`` (a whole
        ``add``), ``linear_fit_ms_p50_n120`` (the linear solve alone), ``update_ms_p50_all``,
        ``update_ms_p95_all`` (every ``add`` of the n_throws throws, wall time) and
        ``update_cpu_ms_p50_all``, ``update_cpu_ms_p95_all`` (the same, thread CPU time: what
        the update costs, without the waits of a shared machine); then the ``flights_...`` keys
        of the real-flight-like sections.
    """
    gen = ThrowGenerator(world=WorldConfig())
    methods: tuple[Literal["paper"], Literal["best"]] = ("paper", "best")
    cfgs = {m: EstimatorConfig(method=m) for m in methods}
    pos: dict[str, list[float]] = {f"{m}_{h}": [] for m in methods for h in HORIZONS_MS}
    tim: dict[str, list[float]] = {f"{m}_{h}": [] for m in methods for h in HORIZONS_MS}
    stab: dict[str, list[float]] = {f"{m}_{h}": [] for m in methods for h in HORIZONS_MS}
    upd: dict[str, list[float]] = {f"{m}_{n}": [] for m in methods for n in (50, 120)}
    every: dict[str, list[float]] = {m: [] for m in methods}  # [ms] every update, wall
    every_cpu: dict[str, list[float]] = {m: [] for m in methods}  # [ms] thread CPU time
    fits: dict[str, list[float]] = {m: [] for m in methods}
    for i in range(n_throws):
        spec = gen.sample(seed + i)
        rng = np.random.default_rng([seed, i, 7])
        obs = simulate_observations(spec, rng, spec.flight_time)
        arrival = np.array(spec.arrival_point)
        for m in methods:
            est = TrajectoryEstimator(cfgs[m], world=WorldConfig())
            results: list[EstimateResult] = []
            for o in obs:
                c0 = time.thread_time()
                t0 = time.perf_counter()
                results.append(est.add(o))
                dt = 1e3 * (time.perf_counter() - t0)
                every_cpu[m].append(1e3 * (time.thread_time() - c0))
                every[m].append(dt)
                if est.n_samples == 50:
                    upd[f"{m}_50"].append(dt)
            for h in HORIZONS_MS:
                t_cut = spec.flight_time - h / 1000.0
                avail = [r for r, o in zip(results, obs, strict=True) if o.t <= t_cut]
                r = avail[-1] if avail else None
                ok = r is not None and r.valid
                pos[f"{m}_{h}"].append(
                    float(np.linalg.norm(r.catch_point - arrival)) if ok and r else np.nan
                )
                tim[f"{m}_{h}"].append(abs(r.catch_time - spec.flight_time) if ok and r else np.nan)
                stab[f"{m}_{h}"].append(1.0 if ok and r and r.stable_paper else 0.0)
    for j in range(n_timing):
        spec = gen.explicit(9.0, 1.2, 0.2 * np.sin(j), 1.3 + 0.2 * np.cos(j), seed=j)
        obs = simulate_observations(spec, np.random.default_rng([seed, j, 11]), 1.2)
        for m in methods:
            est = TrajectoryEstimator(cfgs[m], world=WorldConfig())
            for o in obs:
                t0 = time.perf_counter()
                est.add(o)
                if est.n_samples == 120:
                    upd[f"{m}_120"].append(1e3 * (time.perf_counter() - t0))
                    fits[m].append(_time_linear_fit(est, m))
    out: dict[str, float] = {"throws": float(n_throws)}
    for m in methods:
        for h in HORIZONS_MS:
            key = f"{m}_{h}"
            out[f"{m}_pos_err_m_p50_at_{h}ms"] = _pct(pos[key], 50)
            out[f"{m}_pos_err_m_p95_at_{h}ms"] = _pct(pos[key], 95)
            out[f"{m}_time_err_s_p50_at_{h}ms"] = _pct(tim[key], 50)
            out[f"{m}_time_err_s_p95_at_{h}ms"] = _pct(tim[key], 95)
            out[f"{m}_valid_frac_at_{h}ms"] = float(np.mean(np.isfinite(pos[key])))
            out[f"{m}_stable_frac_at_{h}ms"] = float(np.mean(stab[key]))
        out[f"{m}_update_ms_p50_n50"] = _pct(upd[f"{m}_50"], 50)
        out[f"{m}_update_ms_p50_n120"] = _pct(upd[f"{m}_120"], 50)
        out[f"{m}_update_ms_p95_n120"] = _pct(upd[f"{m}_120"], 95)
        out[f"{m}_linear_fit_ms_p50_n120"] = _pct(fits[m], 50)
        out[f"{m}_update_ms_p50_all"] = _pct(every[m], 50)
        out[f"{m}_update_ms_p95_all"] = _pct(every[m], 95)
        out[f"{m}_update_cpu_ms_p50_all"] = _pct(every_cpu[m], 50)
        out[f"{m}_update_cpu_ms_p95_all"] = _pct(every_cpu[m], 95)
    if n_flights > 0:
        out.update(run_flight_bench(n_flights))
    return out


if __name__ == "__main__":
    for key, val in run_estimator_bench().items():
        print(f"{key:40s} {val:.4g}")
