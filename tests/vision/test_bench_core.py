"""Tests of the benchmark core (with a fake clock: no wall-clock assertions)."""

from __future__ import annotations

import itertools

from ballcatch.bench.vision_core import baseline_detect, bench_vision, synthetic_frames

KEYS = {
    "roi_ms_p50",
    "roi_ms_p99",
    "full_ms_p50",
    "full_ms_p99",
    "baseline_full_ms_p50",
    "centroid_err_px_p50",
    "centroid_err_px_p95",
    "detection_rate",
    "false_positive_rate",
}


def test_bench_reports_all_keys_with_fake_clock() -> None:
    """bench_vision returns every documented key; timings come from the injected clock."""
    ticks = itertools.count(0.0, 0.001)  # every clock read advances 1 ms
    frames = synthetic_frames(12, seed=2)
    out = bench_vision(frames, repeats=1, clock=lambda: next(ticks))
    assert out.keys() >= KEYS
    assert abs(out["roi_ms_p50"] - 1.0) < 1e-9 and abs(out["full_ms_p50"] - 1.0) < 1e-9
    assert out["n_timed_frames"] == 12


def test_accuracy_on_synthetic_frames() -> None:
    """On the synthetic set the detector finds every ball within 3 px with no false positive."""
    out = bench_vision(synthetic_frames(40, seed=4), repeats=1)
    assert out["detection_rate"] == 1.0
    assert out["false_positive_rate"] == 0.0
    assert out["centroid_err_px_p95"] < 0.5


def test_baseline_finds_plain_ball() -> None:
    """The plain HSV baseline finds a ball alone on the frame."""
    frames = [f for f in synthetic_frames(10, seed=5) if f.centre is not None]
    assert baseline_detect(frames[0].image) is not None


def test_accuracy_reports_the_apparent_radius_error() -> None:
    """The radius keys: |r - r_true| p50 <= p95, relative errors, the mean signed error."""
    from ballcatch.bench.vision_core import accuracy

    out = accuracy(synthetic_frames(20, seed=4))
    assert 0.0 <= out["radius_err_px_p50"] <= out["radius_err_px_p95"] < 2.0
    assert 0.0 <= out["radius_rel_err_p50"] <= out["radius_rel_err_p95"] < 0.2
    assert abs(out["radius_bias_px"]) <= out["radius_err_px_p95"]
