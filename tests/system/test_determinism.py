"""The whole system in lockstep: same seed, same result, in one process or many."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from ballcatch.campaign import multi_process_results
from ballcatch.inprocess import InProcessBus
from ballcatch.workers import build_handlers
from schemas.keys import Keys
from schemas.truth import GroundTruth
from services.world import WorldConfig
from sim_service.conditions import ConditionedThrows
from sim_service.config import SimConfig
from sim_service.driver import SimDriver

SEED = 4


def _in_process(seed: int):
    keys = Keys("smartsix")
    bus = InProcessBus(SimDriver(SimConfig(), keys, WorldConfig()), build_handlers(keys, "best"))
    truth: list[tuple[float, tuple[float, float, float]]] = []
    bus.taps.append(lambda k, m, p: truth.append((m.stamp, m.ball_pos))
                    if isinstance(m, GroundTruth) else None)
    # the standard conditions, drawn and recorded as the simulator service does
    result = bus.run_episode(ConditionedThrows(world=WorldConfig()).sample(seed))
    return result, truth


def _key_fields(r):
    d = r.model_dump()
    for volatile in ("stamp", "seq", "source", "session"):
        d.pop(volatile)
    return d


@pytest.mark.slow
def test_two_lockstep_runs_give_identical_ground_truth():
    """Two in-process runs of the same seeded throw produce bit-identical truth and results."""
    r1, t1 = _in_process(SEED)
    r2, t2 = _in_process(SEED)
    assert len(t1) > 100
    assert t1 == t2
    assert _key_fields(r1) == _key_fields(r2)


@pytest.mark.slow
def test_multi_process_runs_equal_in_process_runs(tmp_path: Path):
    """Separate processes over Zenoh (lockstep) give the in-process results, throw after throw.

    Each throw also equals the same seed thrown alone.
    """
    seeds = [SEED, 1]
    r_mp = list(multi_process_results(seeds, "best", None, tmp_path))
    for seed, mp in zip(seeds, r_mp, strict=True):
        r_in, _ = _in_process(seed)
        a, b = _key_fields(r_in), _key_fields(mp)
        a.pop("throw_id"), b.pop("throw_id")
        assert a == b, f"seed {seed}"
        assert np.isfinite(mp.miss_distance)


@pytest.mark.slow
def test_worker_processes_give_the_one_process_results(tmp_path: Path):
    """``campaign --workers 2``: results.jsonl and the traces equal a one-process run's.

    Three throws on two workers: one worker runs two of them one after the other, so a
    throw's result must not depend on what its process ran before.
    """
    from ballcatch.campaign import CampaignSpec, run_campaign

    runs = {}
    for workers in (1, 2):
        out = tmp_path / f"w{workers}"
        summary = run_campaign(CampaignSpec(3, 11, out, "best", in_process=True,
                                            trace_throws=2, workers=workers),
                               progress=lambda s: None)
        assert summary["workers"] == workers
        names = sorted(p.name for p in (out / "traces").glob("*.json"))
        traces = [json.loads((out / "traces" / n).read_text()) for n in names]
        for t in traces:  # the bus's message counter and session, not part of the throw
            t["result"].pop("seq")
            t["result"].pop("session")
        runs[workers] = ((out / "results.jsonl").read_text().splitlines(), names, traces)
    assert len(runs[1][0]) == 3
    assert runs[1][0] == runs[2][0]
    assert runs[1][1] == runs[2][1] == ["1.json", "2.json"]
    assert runs[1][2] == runs[2][2]


@pytest.mark.slow
def test_a_local_ray_instance_gives_the_one_process_results(tmp_path: Path):
    """``campaign --ray local``: two throws as Ray actors equal the one-process run's."""
    pytest.importorskip("ray", reason="the cluster extra: BALLCATCH_EXTRAS=cluster bootstrap")
    from ballcatch.campaign import CampaignSpec, run_campaign

    lines = {}
    for name, kw in (("one", {"workers": 1}), ("ray", {"workers": 2, "ray": "local"})):
        out = tmp_path / name
        summary = run_campaign(CampaignSpec(2, 21, out, "best", in_process=True,
                                            trace_throws=1, **kw), progress=lambda s: None)
        lines[name] = (out / "results.jsonl").read_text().splitlines()
        assert [p.name for p in (out / "traces").glob("*.json")] == ["1.json"]
    assert summary["ray"] == "local"
    assert len(lines["one"]) == 2 and lines["one"] == lines["ray"]


# another CPU's kernels, emulated on this one: OpenBLAS's SSE3 kernels (Prescott) instead of
# the AVX2/AVX-512 ones it picks here, and LLVM code for a generic x86-64 (no FMA) for the
# estimator's Numba loops, compiled into the test's own cache
OTHER_CPU = {"OPENBLAS_CORETYPE": "Prescott", "NUMBA_CPU_NAME": "generic"}
MISS_MARGIN_M = 0.005  # [m] two machines' miss distances of one throw differ by less
CROSS_SEEDS = (1000, 2)  # campaign seed, throws: seeds 1000 and 1001


@pytest.mark.slow
def test_another_cpus_kernels_change_the_last_bits_not_the_outcomes(tmp_path: Path):
    """Across machines a throw is the same only statistically: last bits differ, outcomes not.

    The same campaign, here and in a process that computes with another CPU's BLAS and LLVM
    kernels, gives results that are not bit-identical (the floating-point sums run in
    another order), yet each throw has the same outcome, about the same number of estimates
    (the same, measured; within 2 asserted), and miss
    distances within ``MISS_MARGIN_M`` (measured: 0.2 mm at most, seeds 1000-1007). A throw on
    the edge of the hand's reach could still flip between machines; this is why a test of
    one throw's outcome needs margin.
    """
    import os
    import subprocess
    import sys

    from ballcatch.campaign import CampaignSpec, run_campaign

    seed, n = CROSS_SEEDS
    run_campaign(CampaignSpec(n, seed, tmp_path / "here", "best", in_process=True, workers=1),
                 progress=lambda s: None)
    env = {**os.environ, **OTHER_CPU, "NUMBA_CACHE_DIR": str(tmp_path / "numba")}
    proc = subprocess.run(
        [sys.executable, "-c", "from ballcatch.cli import main; raise SystemExit(main())",
         "campaign", "--throws", str(n), "--seed", str(seed), "--in-process", "--workers", "1",
         "--out", str(tmp_path / "other")],
        env=env, capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr[-2000:]
    here, other = ([json.loads(line) for line in (tmp_path / d / "results.jsonl").read_text()
                    .splitlines()] for d in ("here", "other"))
    assert len(here) == len(other) == n
    assert here != other, "the other kernels gave the same bits: no other machine emulated"
    for a, b in zip(here, other, strict=True):
        assert (a["seed"], a["outcome"], a["fault"]) == (b["seed"], b["outcome"], b["fault"])
        assert abs(a["estimates"] - b["estimates"]) <= 2, (a, b)
        assert abs(a["miss_distance_m"] - b["miss_distance_m"]) < MISS_MARGIN_M, (a, b)
