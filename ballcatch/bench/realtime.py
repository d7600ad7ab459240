"""``ballcatch bench realtime``: the whole system on the wall clock, throws judged and timed.

Starts a router and the services of ``ballcatch up --clock wall`` (sim, bridge, vision,
estimator, controller; separate processes on this machine, loopback Zenoh) at one time
scale, runs ``throws`` seeded throws one after another (seeds ``seed`` .. ``seed + throws
- 1``), stops everything, then runs the same seeds in lockstep (in process, the campaign's
code) for ``lockstep_caught``. One JSON object:

- ``time_scale``: the scale the throws ran at. With ``auto`` it is searched first: a probe
  starts the system at a scale, runs one throw (seed ``PROBE_SEED``, not a measured one) and
  reads the simulator's health during it. The scale holds when the simulator kept at least
  ``PACE_AIM`` of its pace, fell at most ``LAG_AIM_MS`` behind the clock, and never skipped
  ahead. The pace alone is not enough: a simulator at 0.98 of its pace falls 40 ms behind
  over a 2 s throw, and the controller takes joint states more than 20 ms old for a robot
  that stopped answering (``joint_state_timeout``): it stops and returns home while the ball
  flies (seen at scales 0.35 and 0.5 here: 2 of 10 caught, every miss with its joint states
  up to 50 ms old). A probe that does not hold stops the system and the next probe takes the
  largest step of ``SCALE_LADDER`` at or below the scale its pace predicts (``scale *
  pace``, or ``LAG_STEP * scale`` when it was on pace but lagging); from one that holds, one
  step up is tried unless that step failed already. The largest scale that held is kept,
  and its system runs the measured throws. ``time_scale_probes`` lists each probe's
  ``scale``, ``pace``, ``pace_min``, ``lag_max_ms`` and ``resyncs``.
- ``sim_pace``: the simulator's pace during the measured throws, simulated seconds per
  clock second (1: it kept up): the mean of its once-a-second health figure
  ``rt_factor_permille`` over the reports that fall wholly inside a throw; ``sim_pace_min``
  the lowest such report; ``sim_lag_max_ms`` the most it fell behind the clock;
  ``sim_resyncs`` how often it fell 50 ms behind and skipped ahead.
- ``throws``, ``caught``, ``intercepted``, ``missed``, ``outcomes`` (seed: outcome),
  ``n_estimates`` (seed: valid estimates the throw received, the judge's count);
  ``lockstep_caught``, ``lockstep_outcomes`` the same seeds in lockstep, and ``differ``:
  the seeds whose outcome differs between the two.
- ``latency_ms``: p50 and p99 [ms of the common time base; wall ms are these divided by
  ``time_scale``] of each hop, from the messages' stamps and their arrival at this bench's
  own Zenoh session (a client of the same router as every service), during the throws only:

  - ``exposure_to_measurement``: a ball measurement's arrival minus its stamp (the frame's
    exposure time): rendering, the frame's transport, the vision service's work, and any lag
    of the simulator behind the clock;
  - ``measurement_to_estimate``: an estimate's arrival minus the arrival of the measurement
    it is stamped with (an estimate's stamp is the exposure time of its newest sample);
  - ``estimate_to_command``: from a valid estimate's arrival to the arrival of the first
    joint command stamped at or after it (the controller's first cycle that could use it);
  - ``command_to_servo``: from a joint command's arrival to the arrival of the next
    reference the bridge sends the simulated servo (``sim/joint_ref``); one bridge cycle of
    uncertainty.

- ``loop``: the controller's own loop figures (``compute_us_p50``, ``compute_us_p99``,
  ``late_cycles`` (started > 200 us late), ``max_late_us``, ``cycles_over_1ms_late``,
  ``cycles``), over the whole run; ``servo_cycles`` and ``compute_servo_us_p50/p99``: the
  cycles in INTERCEPT or CATCH alone (the heavy ones; a throw's other cycles only wait);
  ``part_{inputs,step,publish}_us_p50/p99`` and ``part_servo_...``: where a cycle's wall
  time went (its inputs taken, the core's step, its messages built and queued for the
  controller's sending thread), over every cycle and over the servo cycles.
- ``load``: the machine's 1-minute load average before the run; ``cpus``; ``logs``: the run
  folder with every service's log.

Nothing here is a pass/fail figure: on a machine too slow for the chosen scale the simulator
falls behind, the figures show it, and ``sim_pace`` says so.
"""

from __future__ import annotations

import contextlib
import json
import os
import tempfile
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

PACE_AIM = 0.98  # [-] the simulator's pace a usable time scale holds (auto)
LAG_AIM_MS = 10  # [ms] ... and its largest lag behind the clock during the probe's throw
LAG_STEP = 0.85  # [-] a probe on pace but lagging: the next tries this fraction of its scale
SCALE_LADDER = (1.0, 0.8, 0.7, 0.6, 0.5, 0.4, 0.35, 0.3, 0.25, 0.2, 0.17, 0.15, 0.12, 0.1,
                0.08, 0.06, 0.05, 0.04, 0.03, 0.02)
"""Time scales ``auto`` chooses among, largest first (none above 1)."""
MAX_PROBES = 5
PROBE_SEED = 999_983  # the probe's throw: a seed no bench or campaign measures
HEALTH_WINDOW_S = 1.0  # [s, wall] what one simulator health report covers
SERVICES = ("sim", "bridge", "vision", "estimator", "controller")


@dataclass
class _Taps:
    """What this bench's session saw: (wall arrival time, payload) per stream."""

    recording: bool = False
    ball: list[tuple[float, bytes]] = field(default_factory=list)
    estimate: list[tuple[float, bytes]] = field(default_factory=list)
    cmd: list[tuple[float, bytes]] = field(default_factory=list)
    ref: list[float] = field(default_factory=list)
    health: list[tuple[float, bytes]] = field(default_factory=list)

    def tap(self, into: list[Any], raw: bool = True) -> Any:
        def on_sample(sample: Any) -> None:
            if self.recording:
                t = time.time()
                into.append((t, sample.payload.to_bytes()) if raw else t)
        return on_sample


@dataclass
class _Throw:
    seed: int
    start: float  # [s, wall]
    end: float
    outcome: str
    n_estimates: int


class _WallSystem:
    """The multi-process system at one time scale, observed by one Zenoh client session."""

    def __init__(self, scale: float, profile: str) -> None:
        import zenoh

        from ballcatch.launcher import ServiceSpec, start_system
        from ballcatch.throw_client import wait_alive
        from schemas.keys import Keys
        from services.netutil import free_port
        from services.zenoh_config import ZenohArgs, build_config

        self.scale = scale
        self.dir = Path(tempfile.mkdtemp(prefix="bench-realtime-"))
        self.stats_file = self.dir / "loop.json"
        endpoint = f"tcp/127.0.0.1:{free_port()}"
        spec = ServiceSpec(endpoint, clock="wall", time_scale=scale, profile=profile,
                           extra={"controller": ["--stats-out", str(self.stats_file)]})
        self.keys = Keys("smartsix")
        self.taps = _Taps()
        self.throws: list[_Throw] = []
        self.launch = start_system(self.dir, spec, list(SERVICES))
        try:
            self.session = zenoh.open(build_config(ZenohArgs(mode="client",
                                                             connect=(endpoint,))))
            t = self.taps
            k = self.keys
            self._subs = [
                self.session.declare_subscriber(k.ball, t.tap(t.ball)),
                self.session.declare_subscriber(k.estimate, t.tap(t.estimate)),
                self.session.declare_subscriber(k.joint_cmd, t.tap(t.cmd)),
                self.session.declare_subscriber(k.sim_joint_ref, t.tap(t.ref, raw=False)),
                self.session.declare_subscriber(k.health("sim"), self._on_health),
            ]
            wait_alive(self.session, k, list(SERVICES), timeout_s=120.0, check=self._alive)
        except BaseException:
            self.close()
            raise

    def _alive(self) -> None:
        dead = self.launch.dead()
        if dead:
            raise RuntimeError(f"service(s) exited during start: {dead}; see {self.dir}")

    def _on_health(self, sample: Any) -> None:
        self.taps.health.append((time.time(), sample.payload.to_bytes()))

    def throw(self, seed: int, record: bool = True) -> _Throw:
        """One throw, judged by the simulator; observed while ``record``."""
        from ballcatch.throw_client import ThrowFailed, request_throw

        self.taps.recording = record
        start = time.time()
        outcome: str
        try:
            r = request_throw(self.session, self.keys, seed=seed,
                              timeout_s=20.0 + 20.0 / self.scale)
            outcome, n_est = r.outcome, r.n_estimates
        except ThrowFailed:
            outcome, n_est = "no-answer", 0
        end = time.time()
        self.taps.recording = False
        th = _Throw(seed, start, end, outcome, n_est)
        if record:
            self.throws.append(th)
        return th

    def sim_figures(self, throws: Sequence[_Throw]) -> dict[str, Any]:
        """The simulator's pace and lag during ``throws``, from its health reports.

        ``pace``, ``pace_min``: mean and lowest ``rt_factor_permille`` / 1000 over the reports
        wholly inside a throw; ``lag_max_ms``: the largest ``lag_max_ms`` of the reports that
        overlap one (how far the simulator's stamps fell behind the clock); ``resyncs``: how
        often it skipped ahead during them. None where no report says.
        """
        from schemas.health import ServiceHealth
        from services.codec import decode

        paces: list[float] = []
        lags: list[int] = []
        resync_before: int | None = None
        resync_last: int | None = None
        first = min((th.start for th in throws), default=0.0)
        for t_arr, payload in list(self.taps.health):
            try:
                c = decode(ServiceHealth, payload).counters
            except Exception:  # a report this bench cannot read is left out
                continue
            if "realtime_resync" in c or "rt_factor_permille" in c:
                n = c.get("realtime_resync", 0)
                if t_arr < first:
                    resync_before = n
                resync_last = n
            inside = any(th.start <= t_arr - HEALTH_WINDOW_S and t_arr <= th.end
                         for th in throws)
            overlaps = any(t_arr >= th.start and t_arr - HEALTH_WINDOW_S <= th.end
                           for th in throws)
            if inside and "rt_factor_permille" in c:
                paces.append(c["rt_factor_permille"] / 1000.0)
            if overlaps and "lag_max_ms" in c:
                lags.append(c["lag_max_ms"])
        return {
            "pace": round(float(np.mean(paces)), 3) if paces else None,
            "pace_min": round(float(np.min(paces)), 3) if paces else None,
            "lag_max_ms": max(lags) if lags else None,
            "resyncs": (resync_last or 0) - (resync_before or 0),
        }

    def close(self) -> dict[str, Any]:
        """Stop everything; the controller's loop figures (empty if it wrote none)."""
        sess = getattr(self, "session", None)
        if sess is not None:
            for s in getattr(self, "_subs", []):
                with contextlib.suppress(Exception):  # the session may already be closing
                    s.undeclare()
            sess.close()
            self._subs = []
            del self.session
        self.launch.stop(grace_s=10.0)
        if self.stats_file.is_file():
            return dict(json.loads(self.stats_file.read_text()))
        return {}


def _pct(vals: Sequence[float]) -> dict[str, float | int | None]:
    if not vals:
        return {"p50": None, "p99": None, "n": 0}
    a = np.asarray(vals, dtype=float)
    return {"p50": round(float(np.percentile(a, 50)), 3),
            "p99": round(float(np.percentile(a, 99)), 3), "n": int(a.size)}


def latencies(taps: _Taps, scale: float) -> dict[str, dict[str, float | int | None]]:
    """The four hops' latencies [ms of the common time base] from what ``taps`` saw.

    Arrival times are wall seconds; stamps are in the common time base ``scale * wall``
    (:class:`services.process.ScaledWallClock`), so an arrival in that base is
    ``scale * arrival``.
    """
    from schemas.estimate import TrajectoryEstimate
    from schemas.robot import JointCommand
    from schemas.vision import BallMeasurement
    from services.codec import decode

    def decoded(cls: Any, rows: list[tuple[float, bytes]]) -> list[tuple[float, Any]]:
        out = []
        for t, p in rows:
            try:
                out.append((t * scale, decode(cls, p)))
            except Exception:  # not a message of this stream: left out
                continue
        return out

    balls = [(t, m) for t, m in decoded(BallMeasurement, taps.ball) if m.found]
    ests = decoded(TrajectoryEstimate, taps.estimate)
    cmds = decoded(JointCommand, taps.cmd)
    ms = 1000.0
    exp_meas = [(t - m.stamp) * ms for t, m in balls]
    ball_arrival = {m.stamp: t for t, m in balls}
    meas_est = [(t - ball_arrival[e.stamp]) * ms for t, e in ests if e.stamp in ball_arrival]
    cmd_stamp = np.array([m.stamp for _, m in cmds])
    cmd_arr = np.array([t for t, _ in cmds])
    est_cmd = []
    if cmd_stamp.size:
        order = np.argsort(cmd_stamp, kind="stable")
        cmd_stamp, cmd_arr = cmd_stamp[order], cmd_arr[order]
        for t, e in ests:
            if not e.valid:
                continue
            i = int(np.searchsorted(cmd_stamp, t))
            if i < cmd_stamp.size:
                est_cmd.append((cmd_arr[i] - t) * ms)
    refs = np.sort(np.asarray(taps.ref, dtype=float) * scale)
    cmd_servo = []
    if refs.size:
        for t in cmd_arr:
            i = int(np.searchsorted(refs, t))
            if i < refs.size:
                cmd_servo.append((refs[i] - t) * ms)
    return {"exposure_to_measurement": _pct(exp_meas), "measurement_to_estimate":
            _pct(meas_est), "estimate_to_command": _pct(est_cmd),
            "command_to_servo": _pct(cmd_servo)}


def holds(fig: dict[str, Any]) -> bool:
    """Whether a probe's simulator kept up: its pace, its lag, no skip ahead."""
    return (fig["pace"] is not None and fig["pace"] >= PACE_AIM
            and fig["lag_max_ms"] is not None and fig["lag_max_ms"] <= LAG_AIM_MS
            and fig["resyncs"] == 0)


def _ladder_below(x: float) -> float:
    """The largest ladder scale at or below ``x`` (the smallest one if none is)."""
    return next((s for s in SCALE_LADDER if s <= x + 1e-9), SCALE_LADDER[-1])


def _ladder_above(x: float) -> float | None:
    """The smallest ladder scale above ``x`` (None above the largest)."""
    return next((s for s in reversed(SCALE_LADDER) if s > x + 1e-9), None)


def find_scale(profile: str, say: Any) -> tuple[_WallSystem, list[dict[str, Any]]]:
    """The running system at the largest ladder scale whose probe holds ``PACE_AIM``.

    Probes from 1 down to the scale the measured pace predicts, then one step up from a
    scale that held, until a step fails or is the one already known to fail; at most
    ``MAX_PROBES`` (then the smallest scale that held, or the last probed).
    """
    probes: list[dict[str, Any]] = []
    held: float | None = None  # the largest scale that held
    failed = float("inf")  # the smallest scale that did not
    scale: float | None = SCALE_LADDER[0]
    system: _WallSystem | None = None
    while scale is not None and len(probes) < MAX_PROBES:
        system = _WallSystem(scale, profile)
        th = system.throw(PROBE_SEED, record=False)
        fig = system.sim_figures([th])  # (its reports stay: the baseline of later skips)
        probes.append({"scale": scale, **fig})
        pace = fig["pace"]
        say(f"probe {len(probes)}: time scale {scale}: simulator pace "
            f"{'n/a' if pace is None else f'{pace:.3f}'}, lag up to {fig['lag_max_ms']} ms")
        if holds(fig):
            held = scale
            up = _ladder_above(scale)
            nxt = up if up is not None and up < failed else None
        else:
            failed = min(failed, scale)
            factor = pace if pace is not None and pace < PACE_AIM else LAG_STEP
            down = _ladder_below(scale * factor)
            nxt = down if down < scale and (held is None or down > held) else None
        if held == scale and (nxt is None or len(probes) >= MAX_PROBES):
            return system, probes  # this one held and nothing above it is left to try
        if held is None and nxt is None:
            return system, probes  # none held and nothing lower is left: the last probed
        system.close()
        system = None
        scale = nxt
    chosen = held if held is not None else probes[-1]["scale"]
    if system is None or system.scale != chosen:
        if system is not None:
            system.close()
        say(f"time scale {chosen}: restarting at it")
        system = _WallSystem(chosen, profile)
    return system, probes


def bench_realtime(throws: int = 10, seed: int = 7000, time_scale: float | str = "auto",
                   profile: str = "best", workers: int = 1,
                   say: Any = None) -> dict[str, Any]:
    """Run ``throws`` seeded throws on the wall clock and the same in lockstep; the figures."""
    from ballcatch.workers import in_process_results, parallel_results

    say = say or (lambda s: None)
    load = os.getloadavg()[0]
    seeds = list(range(seed, seed + throws))
    if time_scale == "auto":
        system, probes = find_scale(profile, say)
    else:
        system, probes = _WallSystem(float(time_scale), profile), []
    try:
        for s in seeds:
            th = system.throw(s)
            say(f"seed {s}: {th.outcome} ({th.n_estimates} estimates)")
        sim = system.sim_figures(system.throws)
        lat = latencies(system.taps, system.scale)
    finally:
        loop = system.close()
    say("lockstep: the same seeds")
    results = (parallel_results(seeds, profile, workers) if workers > 1
               else in_process_results(seeds, profile))
    lock = {r.seed: r.outcome for r in results}
    wall = {th.seed: th.outcome for th in system.throws}
    outcomes = list(wall.values())
    return {
        "time_scale": system.scale,
        "time_scale_probes": probes,
        "sim_pace": sim["pace"],
        "sim_pace_min": sim["pace_min"],
        "sim_lag_max_ms": sim["lag_max_ms"],
        "sim_resyncs": sim["resyncs"],
        "throws": len(system.throws),
        "caught": outcomes.count("caught"),
        "intercepted": outcomes.count("intercepted"),
        "missed": outcomes.count("missed"),
        "outcomes": {str(k): v for k, v in wall.items()},
        "n_estimates": {str(th.seed): th.n_estimates for th in system.throws},
        "lockstep_caught": list(lock.values()).count("caught"),
        "lockstep_outcomes": {str(k): v for k, v in lock.items()},
        "differ": [s for s in seeds if wall.get(s) != lock.get(s)],
        "latency_ms": lat,
        "loop": {
            "compute_us_p50": loop.get("compute_us_p50"),
            "compute_us_p99": loop.get("compute_us_p99"),
            "compute_cpu_us_p50": loop.get("compute_cpu_us_p50"),
            "compute_cpu_us_p99": loop.get("compute_cpu_us_p99"),
            "compute_wait_us_p99": loop.get("compute_wait_us_p99"),
            "late_cycles": loop.get("late_cycles"),
            "max_late_us": loop.get("period_err_us_max"),
            "cycles_over_1ms_late": loop.get("cycles_over_1ms_late"),
            "cycles": loop.get("cycles"),
            "servo_cycles": loop.get("servo_cycles"),
            "compute_servo_us_p50": loop.get("compute_servo_us_p50"),
            "compute_servo_us_p99": loop.get("compute_servo_us_p99"),
            # where a cycle's wall time went: inputs, the core's step, building and queueing
            # its messages (sent by a thread of their own), p50 / p99 of every cycle and of
            # the servo cycles
            **{k: v for k, v in loop.items() if k.startswith("part_")},
        },
        "profile": profile,
        "seed": seed,
        "load": round(load, 2),
        "cpus": os.cpu_count(),
        "logs": str(system.dir),
    }
