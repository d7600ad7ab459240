"""The campaign report and the per-throw traces: synthetic data and one real campaign."""

from __future__ import annotations

import argparse
import io
import json
import re
from pathlib import Path

import numpy as np
import pytest

from ballcatch.campaign import main_campaign, result_record, summarise
from ballcatch.report import ProgressBar, ReportError, write_report
from ballcatch.traces import TraceRecorder, load_traces
from schemas.estimate import TrajectoryEstimate
from schemas.keys import Keys
from schemas.throw import ThrowResult
from schemas.truth import GroundTruth

KEYS = Keys("smartsix")
PNG = b"\x89PNG\r\n\x1a\n"
FIGURES = ("outcomes.png", "estimates_3d.png", "estimates_planes.png", "estimates_fig4.png",
           "catch_error.png")
G = np.array([0.0, 0.0, -9.81])


def _result(throw_id: int, outcome: str, arrival_y: float, t_arr: float) -> ThrowResult:
    return ThrowResult(stamp=t_arr + 0.1, seq=throw_id, source="sim", throw_id=throw_id,
                       seed=throw_id, outcome=outcome, miss_distance=0.02 * throw_id,  # type: ignore[arg-type]
                       release_pos=(7.0, 0.0, 1.8), release_vel=(-7.0, 0.2, 3.0),
                       arrival_point=(1.0, arrival_y, 1.3), flight_time=0.8,
                       arrival_time=t_arr, catch_time_error=0.001 * throw_id,
                       catch_point_error=0.01 * throw_id, n_estimates=5)


def _feed_throw(tracer: TraceRecorder, result: ThrowResult) -> None:
    """Ground truth of a drag-free flight, five estimates of it, then the result."""
    p0, v0, t0 = np.array(result.release_pos), np.array(result.release_vel), 0.2
    for i in range(100):
        t = 0.01 * i
        dt = max(t - t0, 0.0)
        p = p0 + v0 * dt + 0.5 * G * dt * dt
        tracer(KEYS.truth, GroundTruth(
            stamp=t, seq=i, source="sim", ball_pos=tuple(p), ball_vel=tuple(v0 + G * dt),
            camera_pos=(0.9, 0.0, 1.3), camera_rot=((1, 0, 0), (0, 1, 0), (0, 0, 1)),
            glove_pos=(7.0, 0.0, 1.8), q=(0.0,) * 7, phase="flight" if t >= t0 else "windup",
            throw_id=result.throw_id), None)
    tracer(KEYS.estimate, TrajectoryEstimate(stamp=0.3, seq=0, source="estimator", valid=False,
                                             reason="too few samples",
                                             gravity=(0.0, 0.0, -9.81)), None)
    for j in range(5):
        err = 0.2 / (j + 1)  # [m] shrinking catch-point error
        tracer(KEYS.estimate, TrajectoryEstimate(
            stamp=0.4 + 0.1 * j, seq=j + 1, source="estimator", valid=True,
            method="paper" if j % 2 else "best", n_samples=50 + 10 * j, t_ref=t0,
            p0=tuple(p0), v0=tuple(v0), catch_point=(1.0, result.arrival_point[1] + err, 1.3),
            catch_time=result.arrival_time, gravity=(0.0, 0.0, -9.81)), None)
    tracer(KEYS.throw_result, result, None)


@pytest.fixture()
def synthetic(tmp_path: Path) -> Path:
    """A campaign folder written by hand: 4 throws, traces for the first 3."""
    results = [_result(1, "caught", 0.1, 1.05), _result(2, "intercepted", -0.3, 1.0),
               _result(3, "missed", 0.4, 1.1), _result(4, "missed", 0.0, 1.0)]
    tracer = TraceRecorder(KEYS, tmp_path, max_throws=3)
    for r in results:
        _feed_throw(tracer, r)
    (tmp_path / "results.jsonl").write_text(
        "".join(json.dumps(result_record(r)) + "\n" for r in results))
    summary = summarise(results, "best", 1) | {"wall_s": 1.0, "mode": "in-process"}
    (tmp_path / "summary.json").write_text(json.dumps(summary))
    return tmp_path


def _table(report: str) -> dict[str, str]:
    """The rows of the success table: name -> this campaign's cell."""
    return {m.group(1): m.group(2) for m in
            re.finditer(r"^\| ([a-z ]+) \| ([^|]+?) \|.*\|$", report, re.MULTILINE)}


def _check_report(out: Path, figures: tuple[str, ...]) -> None:
    summary = json.loads((out / "summary.json").read_text())
    report = (out / "report.md").read_text()
    table = _table(report)
    assert int(table["throws"]) == summary["throws"]
    assert int(table["intercepted"]) == summary["intercepted"]
    assert int(table["caught"]) == summary["caught"]
    assert table["interception rate"] == f"{100 * summary['interception_rate']:.0f}%"
    assert table["catch rate"] == f"{100 * summary['catch_rate']:.0f}%"
    assert "| interception rate |" in report and "| 80% |" in report and "| 50% |" in report
    for name in figures:
        png = out / "figures" / name
        assert png.read_bytes()[:8] == PNG, name
        assert f"figures/{name}" in report


def test_traces_keep_first_throws_only(synthetic: Path) -> None:
    """The tracer writes one file per throw for the first max_throws, valid estimates only."""
    traces = load_traces(synthetic)
    assert [t.throw_id for t in traces] == [1, 2, 3]
    assert not (synthetic / "traces" / "4.json").exists()
    t = traces[0]
    assert len(t.truth) == 100 and len(t.estimates) == 5 and t.invalid_estimates == 1
    assert {e.method for e in t.estimates} == {"paper", "best"}
    assert t.result.outcome == "caught"


def test_report_from_synthetic_campaign(synthetic: Path) -> None:
    """report.md and its four figures are written; the table equals summary.json."""
    path = write_report(synthetic)
    assert path == synthetic / "report.md"
    _check_report(synthetic, FIGURES)
    report = path.read_text()
    assert "Throw 1: 5 valid estimates, 1 invalid updates." in report
    assert report.count("| missed |") == 2


def test_report_without_traces(synthetic: Path) -> None:
    """Without traces the report still has the table and the outcome map."""
    for p in (synthetic / "traces").iterdir():
        p.unlink()
    write_report(synthetic)
    _check_report(synthetic, ("outcomes.png",))
    assert "figures of the estimates skipped" in (synthetic / "report.md").read_text()


def test_report_needs_a_campaign_folder(tmp_path: Path) -> None:
    """A folder without results raises ReportError naming the missing file."""
    with pytest.raises(ReportError, match=r"summary\.json"):
        write_report(tmp_path)


def test_progress_bar_counts_outcomes() -> None:
    """The bar shows done/total and the count of each outcome."""
    out = io.StringIO()
    bar = ProgressBar(4, stream=out)
    bar.update(_result(1, "caught", 0.0, 1.0))
    bar.update(_result(2, "missed", 0.0, 1.0))
    assert "2/4 caught 1 intercepted 0 missed 1" in bar.render()
    bar.close()
    assert out.getvalue().count("\n") == 3  # not a terminal: one line per redraw


def test_real_campaign_report(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """``ballcatch campaign`` (2 throws in process) writes traces, report.md and the figures."""
    ns = argparse.Namespace(throws=2, seed=0, out=str(tmp_path), profile="best", in_process=True,
                            record=None, sim_set=[], traces=2)
    assert main_campaign(ns) == 0
    captured = capsys.readouterr()
    assert f"report: {tmp_path / 'report.md'}" in captured.out
    assert "| interception rate |" in captured.out
    assert "2/2" in captured.err
    assert len(load_traces(tmp_path)) == 2
    with_estimates = any(t.estimates for t in load_traces(tmp_path))
    _check_report(tmp_path, FIGURES if with_estimates else ("outcomes.png",))


def test_new_tracer_clears_old_traces(synthetic: Path) -> None:
    """A new campaign in the same folder starts without the previous campaign's traces."""
    assert load_traces(synthetic)
    TraceRecorder(KEYS, synthetic, max_throws=0)
    assert load_traces(synthetic) == []


@pytest.mark.parametrize(("k", "n", "lo", "hi"), [
    (0, 5, 0.0, 0.4345), (5, 5, 0.5655, 1.0), (40, 50, 0.6696, 0.8876), (25, 50, 0.3664, 0.6336),
    (193, 200, 0.9295, 0.9829),
])
def test_wilson_interval_against_published_values(k: int, n: int, lo: float, hi: float) -> None:
    """The 95 % Wilson score interval (values from the closed form, 4 decimals)."""
    from ballcatch.report import wilson_interval

    got = wilson_interval(k, n)
    assert got == pytest.approx((lo, hi), abs=1e-4)


def test_success_table_gives_intervals(synthetic: Path) -> None:
    """Rates come with their 95 % interval, the paper's 50 throws too; errors in mm."""
    write_report(synthetic)
    report = (synthetic / "report.md").read_text()
    assert "| interception rate | 50% | 15-85% | 80% | 67-89% |" in report
    assert "| catch rate | 25% | 5-70% | 50% | 37-63% |" in report
    assert "| catch-point error |" in report and " mm |" in report


def test_multi_process_campaign_report_has_the_same_figures(tmp_path: Path) -> None:
    """One throw through the services as processes: traces over Zenoh, the same figures."""
    from ballcatch.campaign import CampaignSpec, run_campaign
    from ballcatch.report import write_report as write

    summary = run_campaign(CampaignSpec(1, 3, tmp_path, "best", in_process=False,
                                        trace_throws=1), progress=lambda s: None)
    assert summary["mode"] == "multi-process" and summary["throws"] == 1
    traces = load_traces(tmp_path)
    assert [t.throw_id for t in traces] == [1] and traces[0].truth
    write(tmp_path)
    _check_report(tmp_path, FIGURES if traces[0].estimates else ("outcomes.png",))
