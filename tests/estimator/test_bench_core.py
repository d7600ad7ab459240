"""Smoke test of the estimator bench (numbers, not timings, are checked)."""

from __future__ import annotations

import math

from ballcatch.bench.estimator import run_estimator_bench


def test_bench_reports_every_key_with_sane_errors() -> None:
    """A 4-throw bench returns all keys; "best" is within a few cm at 200 ms before arrival."""
    out = run_estimator_bench(n_throws=4, seed=0, n_timing=1, n_flights=2)
    assert out["throws"] == 4
    for prefix in ("paper_", "best_"):
        for key in (
            "pos_err_m_p50_at_300ms",
            "pos_err_m_p50_at_200ms",
            "pos_err_m_p95_at_200ms",
            "pos_err_m_p50_at_100ms",
            "time_err_s_p50_at_200ms",
            "update_ms_p50_n50",
            "update_ms_p50_n120",
            "update_ms_p95_all",
            "update_cpu_ms_p95_all",
        ):
            assert prefix + key in out
    assert out["best_valid_frac_at_200ms"] == 1.0
    assert out["best_pos_err_m_p50_at_200ms"] < 0.05
    assert math.isfinite(out["best_update_ms_p50_n120"])
    assert 0.0 < out["best_update_cpu_ms_p50_all"] <= out["best_update_cpu_ms_p95_all"]
    for section in ("drag", "spin"):
        for key in ("valid_frac_at_200ms", "pos_err_m_p50_at_100ms", "cover2_at_100ms",
                    "update_ms_p95", "update_cpu_ms_p95"):
            assert f"flights_{section}_best_{key}" in out
    assert out["flights_drag_best_valid_frac_at_100ms"] == 1.0
