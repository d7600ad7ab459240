"""``ballcatch bench estimator --flights``: real flights through ``ballcatch estimate``."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest

from ballcatch.bench.real_flights import HORIZONS_MS, run_real_flight_bench, view_segment
from ballcatch.bench.real_flights import load_segments as load
from ballcatch.cli import main
from tests.estimator.flights import integrate

DEV_FLIGHTS = Path(__file__).resolve().parents[2] / ".." / "shared" / "data" / "flights" / (
    "spindoe-dev.json")


def _segment(seed: int, k: float = 0.12, spin: float = 0.6) -> dict[str, object]:
    """A table-tennis-like free flight over a table, 150 Hz with 1 ms time stamps, 0.35 s."""
    rng = np.random.default_rng(seed)
    p0 = np.array([rng.uniform(-0.4, 0.4), rng.uniform(0.5, 1.0), rng.uniform(0.02, 0.3)])
    v0 = np.array([rng.uniform(-1.0, 1.0), -rng.uniform(4.5, 6.5), rng.uniform(0.0, 2.0)])
    w = spin * np.array([1.0, rng.uniform(-0.3, 0.3), rng.uniform(-0.3, 0.3)])  # [1/s]
    t = np.round(np.arange(0.0, 0.35, 1.0 / 150.0), 3)
    P, _ = integrate(p0, v0, k, w, t)
    P = P + rng.normal(0.0, 0.001, P.shape)  # the stereo rig's noise
    return {"name": f"synthetic_{seed}", "t": t.tolist(), "p": P.tolist(),
            "spin_rad_s": [0.0, 0.0, 0.0]}


def _write(path: Path, n: int) -> Path:
    path.write_text(json.dumps({"source": "test", "frame": "table",
                                "segments": [_segment(s) for s in range(n)]}))
    return path


def test_flights_bench_reports_every_key_per_split_and_horizon(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """Three segments: tune (0, 2) and eval (1); every documented key, sane values, one line."""
    flights = _write(tmp_path / "flights.json", 3)
    assert main(["bench", "estimator", "--flights", str(flights), "--json"]) == 0
    out_lines = capsys.readouterr().out.splitlines()
    assert len(out_lines) == 1
    out = json.loads(out_lines[0])
    assert out["segments_tune"] == ["synthetic_0", "synthetic_2"]
    assert out["segments_eval"] == ["synthetic_1"] and out["tuned_on"] == "tune"
    for split, n in (("tune", 2), ("eval", 1), ("all", 3)):
        assert out[f"{split}_segments"] == n
        for h in HORIZONS_MS:
            p = f"{split}_h{h}_"
            for key in ("valid", "catch_point_err_m_p50", "catch_point_err_m_p90",
                        "catch_time_err_s_p50", "catch_time_err_s_p90", "cover2"):
                assert p + key in out
            assert 0.0 <= out[p + "valid"] <= 1.0
        for key in ("violation3_rate", "cover2_updates", "valid_updates", "update_cpu_ms_p50",
                    "update_cpu_ms_p95", "frame_cpu_ms_p50", "frame_cpu_ms_p95"):
            assert f"{split}_{key}" in out
        assert 0.0 < out[f"{split}_update_cpu_ms_p50"] <= out[f"{split}_update_cpu_ms_p95"]
    assert out["all_h100_valid"] == 1.0
    assert out["all_h100_catch_point_err_m_p50"] < 0.05
    assert out["all_h100_catch_time_err_s_p50"] < 0.02


def test_camera_is_seeded_and_looks_back_along_the_flight(tmp_path: Path) -> None:
    """The camera draw is seeded, 1-2 m beyond the end, 0.1-0.4 m above; r is about f R / d.

    The same segment and index give the same lines, another index others.
    """
    seg = load(_write(tmp_path / "f.json", 1))[0]
    assert not isinstance(seg, str)
    a, b = view_segment(seg, 4), view_segment(seg, 4)
    assert a.lines == b.lines and view_segment(seg, 5).lines != a.lines
    c_end = np.array(a.lines[-1]["camera_position"])
    ahead = float((c_end - a.goal_point) @ -a.goal_normal)
    assert 1.0 <= ahead <= 2.0 + 0.1
    assert 0.1 <= c_end[2] - a.goal_point[2] <= 0.4
    dist = float(np.linalg.norm(c_end - a.goal_point))
    assert a.lines[-1]["radius_px"] == pytest.approx(600.0 * 0.02 / dist, rel=0.1)
    assert math.isclose(a.catch_time, float(seg.t[-1]))


def test_unusable_segments_are_skipped_and_keep_their_half(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """Unusable segments are named as skipped; the others keep the halves of their indices.

    A short, a motionless and a malformed segment; repeated and non-finite samples left out.
    """
    segs = [_segment(0), {"name": "short", "t": [0.0, 0.01], "p": [[0, 0, 0], [0, 1, 0]]},
            _segment(2), {"name": "bad", "t": "x"},
            {"name": "still", "t": [0.01 * i for i in range(10)], "p": [[0, 0, 1]] * 10}]
    dup = _segment(5)
    t, p = list(dup["t"]), list(dup["p"])  # type: ignore[call-overload]
    # a repeated time stamp (the second sample left out), a non-finite sample at the end
    dup["t"] = [t[0], t[0], *t[1:], t[-1] + 0.007]
    dup["p"] = [p[0], [5.0, 5.0, 5.0], *p[1:], [math.nan, 0.0, 0.0]]
    segs.append(dup)
    flights = tmp_path / "flights.json"
    flights.write_text(json.dumps({"segments": segs}))
    assert main(["bench", "estimator", "--flights", str(flights), "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["segments_tune"] == ["synthetic_0", "synthetic_2"]
    assert out["segments_eval"] == ["synthetic_5"]
    assert [s.split(":")[0] for s in out["segments_skipped"]] == ["short", "bad", "still"]
    assert out["eval_h100_valid"] == 1.0


def test_the_validity_rule_holds_on_smooth_flights(tmp_path: Path) -> None:
    """Eight synthetic flights: no more than 1 % of the valid updates off by more than 3 sigma."""
    out = run_real_flight_bench(_write(tmp_path / "flights.json", 8), replays=1)
    assert out["all_valid_updates"] > 200
    assert out["all_violation3_rate"] <= 0.01
    # every valid update within 3 sigma but a violation is also outside 2 sigma
    assert 1.0 - out["all_violation3_rate"] >= out["all_cover2_updates"] > 0.5


def test_cover2_updates_counts_every_valid_update() -> None:
    """cover2_updates: the share of all valid updates within twice their sigma (not horizons)."""
    from ballcatch.bench.real_flights import ViewedSegment, _figures, _Tally, _tally

    v = ViewedSegment("s", [], np.zeros(3), np.array([-1.0, 0.0, 0.0]), 1.0)
    def rec(t: float, err: float, sig: float | None, valid: bool = True) -> dict[str, object]:
        return {"t": t, "valid": valid, "catch_point": [0.0, err, 0.0], "catch_time": 1.0,
                "catch_point_sigma_m": sig}
    recs = [rec(0.1, 0.01, 0.01), rec(0.2, 0.025, 0.01), rec(0.3, 0.05, 0.01),
            rec(0.4, 0.5, 0.01, valid=False), rec(0.95, 0.0, 0.01)]
    t = _Tally()
    _tally(t, v, recs, [1.0] * 5, [1.0] * 5)
    out = _figures("all", t)
    assert out["all_valid_updates"] == 4
    assert out["all_cover2_updates"] == pytest.approx(0.5)  # 0.01 and 0.0 within 2 sigma
    assert out["all_violation3_rate"] == pytest.approx(0.25)  # 0.05 beyond 3 sigma


@pytest.mark.skipif(not DEV_FLIGHTS.is_file(), reason="../shared/data/flights not present")
def test_the_validity_rule_holds_on_the_real_dev_flights() -> None:
    """The recorded flights' held-out half: valid at 100 ms, 3-sigma misses on <= 1 % updates."""
    out = run_real_flight_bench(DEV_FLIGHTS, only="eval", replays=1)
    assert out["eval_h100_valid"] >= 0.9
    assert out["eval_violation3_rate"] <= 0.01
