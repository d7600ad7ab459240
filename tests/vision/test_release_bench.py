"""``ballcatch bench release``: the held / thrown figures of `bench vision` on any seeds."""

from __future__ import annotations

import json
import os

import pytest

os.environ.setdefault("MUJOCO_GL", "egl")
from ballcatch.cli import main


def test_bench_release_reports_both_phases_on_the_given_seeds(
        capsys: pytest.CaptureFixture[str]) -> None:
    """One simulated throw from seed 5, at the standard and at a random release phase."""
    assert main(["bench", "release", "--n", "1", "--first-seed", "5", "--json"]) == 0
    out = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert out["release_first_seed"] == 5
    for prefix in ("release_", "release_jitter_"):
        assert out[prefix + "throws"] == 1
        assert out[prefix + "early"] == 0
        assert 0.0 < out[prefix + "delay_frames_p50"] <= 3.0  # decided, after the release


def test_bench_release_workers_give_the_figures_of_one_process() -> None:
    """Seeds dealt out to two worker processes: the same figures as one process."""
    from ballcatch.bench.vision import release_delays

    one = release_delays(3, first_seed=5, workers=1)
    two = release_delays(3, first_seed=5, workers=2)
    assert one == two
    assert one["release_throws"] == 3 and one["release_within_3_frames_rate"] > 0.0
