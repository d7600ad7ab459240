"""A campaign on a tilted goal plane (normal (1, 0, 0.2)): aimed at it, judged on it.

The throws aim at the tilted plane's points, the estimator's catch points are on it (the
catch-point error is measured from the throw's arrival point), and the robot catches there.
``ballcatch campaign --world-set 'goal.point=[1.0, 0.0, 1.3]' --world-set 'goal.normal=[1.0,
0.0, 0.2]'`` runs the same (20 of 20 caught from seed 1000, each catch point within 1 mm).
"""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from ballcatch.campaign import CampaignSpec, run_campaign
from ballcatch.overrides import Overrides
from services.world import load_world

TILTED = ("goal.point=[1.0, 0.0, 1.3]", "goal.normal=[1.0, 0.0, 0.2]")


@pytest.mark.slow
def test_a_tilted_plane_campaign_is_aimed_estimated_and_caught_on_it(tmp_path: Path) -> None:
    world = load_world(None, list(TILTED))
    summary = run_campaign(CampaignSpec(2, 1000, tmp_path, "best", in_process=True,
                                        trace_throws=0, overrides=Overrides(world_set=TILTED)),
                           progress=lambda _: None)
    assert summary["world"]["set"] == list(TILTED)
    rows = [json.loads(line) for line in (tmp_path / "results.jsonl").read_text().splitlines()]
    assert [r["outcome"] for r in rows] == ["caught", "caught"]
    for r in rows:
        assert abs(world.goal.distance(r["arrival_point"])) < 1e-12
        assert r["arrival_point"][0] != pytest.approx(1.0, abs=0.02)  # not the x = 1 plane
        assert r["catch_point_error_m"] < 2e-3
        assert r["miss_distance_m"] < 0.05
