"""``ballcatch bench realtime``: the scale search, the hop latencies, and the JSON it prints.

The search and the latencies are checked on test doubles of the running system and of what
its Zenoh session saw (hand-made stamps and arrival times); one real run of the whole
multi-process system on the wall clock checks the command's JSON keys, not its figures.
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path
from typing import Any

import pytest

from ballcatch.bench import realtime as rt
from schemas.camera import Roi
from schemas.estimate import TrajectoryEstimate
from schemas.robot import JointCommand
from schemas.vision import BallMeasurement
from services.codec import encode

ROOT = Path(__file__).resolve().parents[2]


class _FakeSystem:
    """A system whose simulator holds ``capacity / scale`` of its pace (at most 1)."""

    capacity = 0.23
    lag_capacity = 1.0  # scales above this keep the pace but lag more than the aim
    started: list[float] = []
    closed: list[float] = []

    def __init__(self, scale: float, profile: str) -> None:
        self.scale = scale
        self.taps = rt._Taps()
        _FakeSystem.started.append(scale)

    def throw(self, seed: int, record: bool = True) -> rt._Throw:
        return rt._Throw(seed, 0.0, 1.0, "caught", 50)

    def sim_figures(self, throws: Any) -> dict[str, Any]:
        p = min(1.0, self.capacity / self.scale)
        lag = 2 if p >= 1.0 else 60
        if p >= 1.0 and self.scale > self.lag_capacity:  # on pace, but it lags
            lag = 30
        return {"pace": p, "pace_min": p, "lag_max_ms": lag, "resyncs": 0}

    def close(self) -> dict[str, Any]:
        _FakeSystem.closed.append(self.scale)
        return {}


@pytest.fixture
def fake(monkeypatch: pytest.MonkeyPatch) -> type[_FakeSystem]:
    monkeypatch.setattr(rt, "_WallSystem", _FakeSystem)
    _FakeSystem.started, _FakeSystem.closed = [], []
    monkeypatch.setattr(_FakeSystem, "capacity", 0.23)
    monkeypatch.setattr(_FakeSystem, "lag_capacity", 1.0)
    return _FakeSystem


def test_auto_scale_goes_down_to_the_prediction_then_one_step_up(fake: Any) -> None:
    # pace 0.23 at scale 1 predicts 0.23: the ladder's 0.2 holds, 0.25 (pace 0.92) does not
    system, probes = rt.find_scale("best", lambda s: None)
    assert [p["scale"] for p in probes] == [1.0, 0.2, 0.25]
    assert system.scale == 0.2  # restarted at the largest scale that held
    assert fake.started == [1.0, 0.2, 0.25, 0.2] and fake.closed == [1.0, 0.2, 0.25]


def test_auto_scale_keeps_a_scale_that_holds_when_the_next_step_failed_before(fake: Any) -> None:
    fake.capacity = 0.27  # 1 -> 0.25 holds (pace 1), 0.3 fails (0.9): back to 0.25
    system, probes = rt.find_scale("best", lambda s: None)
    assert [p["scale"] for p in probes] == [1.0, 0.25, 0.3]
    assert system.scale == 0.25


def test_auto_scale_goes_below_a_scale_on_pace_that_lags(fake: Any) -> None:
    # pace 1 from 0.23 down, but lagging above 0.2: 1 -> 0.2 holds; 0.25 is on pace and
    # lags: back to 0.2
    fake.lag_capacity = 0.2
    system, probes = rt.find_scale("best", lambda s: None)
    assert [p["scale"] for p in probes] == [1.0, 0.2, 0.25]
    assert probes[2]["pace"] == 0.92 and system.scale == 0.2
    fake.capacity, fake.lag_capacity = 0.5, 0.3  # 1 -> 0.5, 0.4 lag; 0.3 holds; 0.35 lags
    system, probes = rt.find_scale("best", lambda s: None)
    assert [p["scale"] for p in probes] == [1.0, 0.5, 0.4, 0.3, 0.35]
    assert system.scale == 0.3


def test_auto_scale_stays_at_one_when_it_holds(fake: Any) -> None:
    fake.capacity = 5.0
    system, probes = rt.find_scale("best", lambda s: None)
    assert [p["scale"] for p in probes] == [1.0] and system.scale == 1.0
    assert fake.closed == []


def _ball(stamp: float, seq: int, found: bool = True) -> bytes:
    return encode(BallMeasurement(stamp=stamp, seq=seq, source="vision", frame_number=seq,
                                  found=found, roi=Roi(x0=0, y0=0, w=150, h=150)))


def _estimate(stamp: float, seq: int, valid: bool = True) -> bytes:
    return encode(TrajectoryEstimate(stamp=stamp, seq=seq, source="estimator", valid=valid,
                                     gravity=(0.0, 0.0, -9.81)))


def _cmd(stamp: float, seq: int) -> bytes:
    z = (0.0,) * 7
    return encode(JointCommand(stamp=stamp, seq=seq, source="controller", step=seq, q_ref=z,
                               qd_ref=z))


def test_latencies_from_stamps_and_arrivals_at_half_scale() -> None:
    # arrivals are wall seconds; the time base is 0.5 * wall: every figure below is in it
    scale = 0.5
    taps = rt._Taps()
    # exposures at 10.000 and 10.010 s arrive at 10.004 and 10.016 (wall 20.008, 20.032)
    taps.ball = [(20.008, _ball(10.000, 1)), (20.032, _ball(10.010, 2)),
                 (20.040, _ball(10.015, 3, found=False))]
    # the estimate of exposure 10.010 arrives 2 ms after its measurement (10.018)
    taps.estimate = [(20.036, _estimate(10.010, 1)), (20.050, _estimate(10.300, 2))]
    # commands stamped 10.017 and 10.019: the first at or after 10.018 is the second,
    # arriving at 10.0195
    taps.cmd = [(20.0345, _cmd(10.017, 1)), (20.039, _cmd(10.019, 2))]
    # the servo references after each command: 10.0180 and 10.0200
    taps.ref = [20.030, 20.036, 20.040]
    lat = rt.latencies(taps, scale)
    assert lat["exposure_to_measurement"]["n"] == 2  # the frame without the ball is left out
    assert lat["exposure_to_measurement"]["p50"] == pytest.approx(5.0)
    assert lat["measurement_to_estimate"] == {"p50": pytest.approx(2.0),
                                              "p99": pytest.approx(2.0), "n": 1}
    assert lat["estimate_to_command"]["n"] == 1  # the second has no command after it
    assert lat["estimate_to_command"]["p50"] == pytest.approx(1.5)
    assert lat["command_to_servo"]["n"] == 2
    assert lat["command_to_servo"]["p50"] == pytest.approx(0.5 * (0.75 + 0.5))


def test_latencies_leave_out_what_they_cannot_read() -> None:
    taps = rt._Taps()
    taps.ball = [(1.0, b"not json"), (1.1, _ball(1.09, 1))]
    taps.estimate = [(1.2, b"{}")]
    lat = rt.latencies(taps, 1.0)
    assert lat["exposure_to_measurement"]["n"] == 1
    assert lat["measurement_to_estimate"] == {"p50": None, "p99": None, "n": 0}
    assert lat["command_to_servo"]["n"] == 0


KEYS = {"time_scale", "time_scale_probes", "sim_pace", "sim_pace_min", "sim_lag_max_ms",
        "sim_resyncs", "throws",
        "caught", "intercepted", "missed", "outcomes", "n_estimates", "lockstep_caught",
        "lockstep_outcomes", "differ", "latency_ms", "loop", "load", "cpus", "logs"}
HOPS = {"exposure_to_measurement", "measurement_to_estimate", "estimate_to_command",
        "command_to_servo"}
LOOP = {"compute_us_p50", "compute_us_p99", "compute_cpu_us_p50", "compute_cpu_us_p99",
        "compute_wait_us_p99", "late_cycles", "max_late_us",
        "cycles_over_1ms_late", "cycles", "servo_cycles", "compute_servo_us_p50",
        "compute_servo_us_p99"} | {
        f"part_{servo}{part}_us_{p}" for servo in ("", "servo_")
        for part in ("inputs", "step", "publish") for p in ("p50", "p99")}


@pytest.mark.slow
def test_bench_realtime_prints_its_keys_from_a_real_wall_clock_run() -> None:
    """One throw of the whole multi-process system at a fifth of real time, and in lockstep.

    Outcomes and figures depend on this machine's speed: only their presence and types are
    asserted (a throw's result is one of the judge's outcomes).
    """
    out = subprocess.run(
        [sys.executable, "-m", "ballcatch.cli", "bench", "realtime", "--throws", "1",
         "--seed", "7000", "--time-scale", "0.2", "--workers", "1", "--json"],
        cwd=ROOT, capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stderr[-2000:]
    fig = json.loads(out.stdout)
    assert fig.keys() >= KEYS
    assert fig["time_scale"] == 0.2 and fig["time_scale_probes"] == []
    assert fig["throws"] == 1 and set(fig["outcomes"]) == {"7000"}
    assert fig["outcomes"]["7000"] in ("caught", "intercepted", "missed", "aborted")
    assert fig["lockstep_outcomes"]["7000"] in ("caught", "intercepted", "missed", "aborted")
    assert fig["caught"] + fig["intercepted"] + fig["missed"] <= 1
    assert set(fig["latency_ms"]) == HOPS
    for hop in HOPS:
        assert set(fig["latency_ms"][hop]) == {"p50", "p99", "n"}
    assert fig["latency_ms"]["command_to_servo"]["n"] > 0  # commands flow during any throw
    assert set(fig["loop"]) == LOOP and fig["loop"]["cycles"] > 0
    assert isinstance(fig["sim_pace"], float)


def test_time_scale_flag_is_checked() -> None:
    from ballcatch.cli import build_parser

    p = build_parser()
    assert p.parse_args(["bench", "realtime", "--time-scale", "auto"]).time_scale == "auto"
    assert p.parse_args(["bench", "realtime", "--time-scale", "0.5"]).time_scale == 0.5
    for bad in ("fast", "0", "1.5"):
        with pytest.raises(SystemExit):
            p.parse_args(["bench", "realtime", "--time-scale", bad])
