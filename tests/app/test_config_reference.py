"""``docs/config.md`` is generated from the config models and kept current."""

from __future__ import annotations

from functools import cache
from pathlib import Path

from ballcatch.config_reference import SERVICES, comment_of, config_models, render, rows
from sim_service.config import SimConfig

DOC = Path(__file__).resolve().parents[2] / "docs" / "config.md"


@cache
def _rendered() -> str:
    """The reference, rendered once for this module (2 s: it reads every model's source)."""
    return render()


def test_docs_config_md_is_current():
    """The committed file equals a fresh generation (regenerate with the command it names)."""
    assert DOC.read_text() == _rendered(), (
        "docs/config.md is stale: run `python -m ballcatch.config_reference > docs/config.md`")


def test_rows_carry_default_range_and_the_source_comment():
    """A field's row: dotted name, default, bounds, the unit from its comment."""
    by = {r[0]: r for r in rows(SimConfig)}
    _, typ, default, rng, comment = by["camera.fps"]
    assert (typ, default, rng) == ("float", "112", "> 0, <= 2000")
    assert comment.startswith("[1/s]")
    assert comment_of(SimConfig, "timestep") == "[s] physics substep"


def test_every_service_config_is_documented():
    """One section per service model, every field of each listed."""
    text = _rendered()
    for service, module, model, _ in SERVICES:
        assert f"## {service}: `{module}.{model}`" in text


def test_every_model_is_the_one_its_row_names():
    """The models imported for the reference are the modules and classes of the table."""
    models = config_models()
    assert sorted(models) == sorted(service for service, *_ in SERVICES)
    for service, module, model, _ in SERVICES:
        assert (models[service].__module__, models[service].__name__) == (module, model)


def test_comments_below_their_fields_stay_with_them():
    """A class that comments below its fields: each field gets its own block, not the next's."""
    from robot_bridge.c4g.config import C4gConfig

    assert comment_of(C4gConfig, "realtime_priority").startswith("SCHED_FIFO priority")
    assert comment_of(C4gConfig, "peer_timeout_s").startswith("[s] while the running link")
    assert comment_of(C4gConfig, "sample_speed_factor").startswith("an actual velocity")
    by = {r[0]: r for r in rows(C4gConfig)}
    assert by["late_cycle_ms"][3] == "> 0, <= 10000"  # the bounds of an optional field
    assert by["tx_rate"][3] == "len >= 7, len <= 7, each > 0, each <= 10000"
