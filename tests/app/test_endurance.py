"""The endurance monitor: memory samples of real processes and the summary's arithmetic."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path
from types import SimpleNamespace

import pytest

from ballcatch.endurance import EnduranceMonitor, rss_kib, summarise_samples


def _sample(i: int, rss: dict[str, int], queued: dict[str, int], wall: float = 10.0,
            outcome: str = "caught") -> dict[str, object]:
    return {"throw": i, "seed": i, "outcome": outcome, "wall_s": wall, "rss_kib": rss,
            "queued_max": queued}


def test_rss_of_this_process_and_of_a_gone_one() -> None:
    assert (rss_kib(os.getpid()) or 0) > 1024  # a Python interpreter holds more than 1 MiB
    p = subprocess.Popen([sys.executable, "-c", "pass"])
    p.wait()
    assert rss_kib(p.pid) is None


def test_summary_growth_backlog_and_slowdown() -> None:
    """RSS 100 MiB after warm-up, 112 MiB at the end: 12 % for that process, total weighted."""
    samples = []
    for i in range(20):
        a = 100 * 1024 if i < 10 else 112 * 1024
        samples.append(_sample(i, {"sim": a, "vision": 50 * 1024}, {"sim": i % 3, "vision": 1},
                               wall=10.0 if i < 10 else 15.0,
                               outcome="caught" if i % 5 else "missed"))
    s = summarise_samples(samples, warmup=2, window=5)
    assert s["memory"]["sim"]["growth_pct"] == pytest.approx(12.0)
    assert s["memory"]["vision"]["growth_pct"] == pytest.approx(0.0)
    assert s["memory_max_growth_pct"] == pytest.approx(12.0)
    assert s["memory_total_growth_pct"] == pytest.approx(100.0 * 12 / 150)
    assert s["queued_max"]["sim"]["all"] == 2
    assert s["wall_ratio_late_early"] == pytest.approx(1.5)
    assert s["outcomes"] == {"caught": 16, "missed": 4}


def test_too_few_throws_is_an_error_not_a_figure() -> None:
    s = summarise_samples([_sample(i, {"sim": 1}, {}) for i in range(5)], warmup=2, window=2)
    assert "error" in s and "memory" not in s


def test_monitor_samples_the_launched_processes(tmp_path: Path) -> None:
    """A real child process is sampled after a throw; health reports feed the backlog."""
    child = subprocess.Popen([sys.executable, "-c", "import time; print(1, flush=True); "
                              "time.sleep(30)"], stdout=subprocess.PIPE)
    try:
        assert child.stdout is not None and child.stdout.readline()  # the interpreter is up
        mon = EnduranceMonitor(tmp_path)
        mon._launch = SimpleNamespace(procs={"child": child})
        mon.on_result(SimpleNamespace(seed=3, outcome="caught"))  # type: ignore[arg-type]
        mon.close()
        assert mon.samples[0]["rss_kib"]["child"] > 1024
        assert (tmp_path / "endurance.jsonl").read_text().count("\n") == 1
    finally:
        child.kill()
        child.wait()
