"""Campaigns under conditions: the flag, early closes and frame drops through the system.

The same results in one process, in worker processes and over Zenoh.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import pytest

from ballcatch.campaign import CampaignSpec, multi_process_results, run_campaign
from ballcatch.cli import main
from ballcatch.inprocess import InProcessBus
from ballcatch.report import write_report
from ballcatch.workers import build_handlers, close_handlers, make_bus, run_throw
from controller_service.handler import ControllerHandler
from schemas.keys import Keys
from schemas.robot import HandCommand
from services.handler import Emitter
from services.netutil import free_port
from services.world import WorldConfig
from sim_service.conditions import Conditions, load_conditions
from sim_service.config import SimConfig
from sim_service.driver import SimDriver

ROOT = Path(__file__).resolve().parents[2]
HARD = "{ light_scale: [0.5, 1.5], blur_px: [0.5, 1.5], frame_drop_prob: 0.2, " \
       "distance_m: [5.5, 7.0], ball_radius_m: [0.055, 0.065], pixel_noise: 4 }"


def _run(argv: list[str], capsys: pytest.CaptureFixture[str]) -> tuple[int, str]:
    try:
        rc = main(argv)
    except SystemExit as exc:
        rc = int(exc.code or 0)
    err = capsys.readouterr().err.strip()
    assert "Traceback" not in err
    return rc, err.splitlines()[-1] if err else ""


@pytest.mark.parametrize("cmd", ["campaign", "up"])
def test_a_bad_conditions_file_is_named_before_anything_runs(
        cmd: str, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """A typo in the file: one line naming the flag, the file and the field; exit 2."""
    f = tmp_path / "c.json5"
    f.write_text("{ light_scael: 2.0 }")
    runs, out = tmp_path / "runs", tmp_path / "out"
    argv = (["campaign", "--throws", "1", "--in-process", "--out", str(out)] if cmd == "campaign"
            else ["up", "--insecure", "--run-dir", str(runs), "--port", str(free_port())])
    rc, line = _run([*argv, "--conditions", str(f)], capsys)
    assert rc == 2, line
    assert line == (f"ballcatch: --conditions {f}: Conditions: light_scael: Extra inputs are "
                    "not permitted"), line
    assert not runs.exists() and not out.exists()


class EarlyClosingController(ControllerHandler):
    """The real controller, with the hand commanded closed for a while during the wind-up."""

    close_from, close_until = 0.10, 0.16  # [s] of the episode (the release is at 0.4 s)

    def on_tick(self, step: int, t: float, rnd: int, out: Emitter) -> None:
        """The controller's own step, then the forced hand command at its edges."""
        super().on_tick(step, t, rnd, out)
        for edge, close in ((self.close_from, True), (self.close_until, False)):
            if abs(t - edge) < 1e-6:
                out.emit(self.keys.hand_cmd, HandCommand, stamp=t, close=close,
                         reason="test: forced")


@pytest.fixture(scope="module")
def forced_episode() -> tuple[Any, dict[str, int]]:
    """One throw in process with frame drops and a controller that closes in the wind-up."""
    from sim_service.conditions import ConditionedThrows

    keys = Keys("smartsix")
    driver = SimDriver(SimConfig(), keys, WorldConfig())
    handlers = build_handlers(keys, "best")
    ctrl = next(h for h in handlers if isinstance(h, ControllerHandler))
    forced = EarlyClosingController(ctrl.cfg, keys, ctrl.kin, world=ctrl.world)
    handlers[handlers.index(ctrl)] = forced
    bus = InProcessBus(driver, handlers)
    bus.throws = ConditionedThrows(  # type: ignore[attr-defined]
        Conditions(frame_drop_prob=0.25), driver.cfg, world=WorldConfig())
    try:
        result = run_throw(bus, 0, 1003)
        vision = next(h for h in handlers if h.name == "vision")
        # the episode's drops: the result's (up to the decision) and the settling's after it
        return result, {**vision.counts, "episode_drops": driver.core.frames_dropped}
    finally:
        close_handlers(handlers)


def test_a_hand_closed_in_the_wind_up_is_an_early_close(forced_episode: Any) -> None:
    """The judge flags the throw whose hand closed before the release, in the result."""
    result, _ = forced_episode
    assert result.early_close


def test_dropped_frames_are_gaps_the_vision_service_sees(forced_episode: Any) -> None:
    """Frames the camera never delivered show in vision's count of missing frame numbers."""
    result, counts = forced_episode
    assert result.conditions is not None and result.conditions.frame_drop_prob == 0.25
    assert result.frames_dropped >= 10
    # drops before vision's first frame or after its last are not gaps it can see
    assert 0.8 * result.frames_dropped <= counts["dropped_frames"] <= counts["episode_drops"]


def test_standard_throws_close_no_hand_early() -> None:
    """The same seed with the controller as it is: no early close, nothing dropped."""
    bus = make_bus("best")
    try:
        r = run_throw(bus, 0, 1003)
    finally:
        close_handlers(bus.handlers)
    assert not r.early_close and r.frames_dropped == 0


def _lines(out: Path) -> list[dict[str, Any]]:
    return [json.loads(x) for x in (out / "results.jsonl").read_text().splitlines()]


def test_conditions_give_the_same_results_in_workers_and_over_zenoh(tmp_path: Path) -> None:
    """Per-throw conditions depend on the seed only: one process = two workers = Zenoh.

    Three throws on two workers (one worker runs two in a row), and the first of them
    through the multi-process system with the simulator reading the same file.
    """
    f = tmp_path / "hard.json5"
    f.write_text(HARD)
    runs = {}
    for workers in (1, 2):
        out = tmp_path / f"w{workers}"
        s = run_campaign(CampaignSpec(3, 21, out, "best", in_process=True, trace_throws=0,
                                      workers=workers, conditions=f), progress=lambda _: None)
        assert s["conditions"] == {"file": str(f), "values": json.loads(
            load_conditions(f).model_dump_json())}
        assert s["frames_dropped"] == sum(r["frames_dropped"] for r in _lines(out)) > 0
        runs[workers] = _lines(out)
    assert runs[1] == runs[2]
    report = write_report(tmp_path / "w2").read_text()  # the report says what ran
    assert f"Conditions file: `{f}`." in report and "| `pixel_noise` | 4.0 | 4 .. 4 |" in report
    assert f"Early closes (the hand commanded closed before the ball had left the pitcher's " \
        f"glove): {sum(r['early_close'] for r in runs[2])} of 3 throws" in report
    drawn = [r["conditions"] for r in runs[1]]
    assert len({c["light_scale"] for c in drawn}) == 3 and {c["pixel_noise"] for c in drawn} \
        == {4.0}
    (mp,) = multi_process_results([21], "best", None, tmp_path / "mp", conditions=f)
    a, b = runs[1][0], json.loads(json.dumps(_record(mp)))
    assert a == b


def _record(r: Any) -> dict[str, Any]:
    from ballcatch.campaign import result_record

    return result_record(r)
