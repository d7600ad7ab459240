"""``ballcatch campaign``: N seeded throws through the whole system, results to a folder.

``--in-process`` runs the same handlers in one process (:mod:`ballcatch.workers`); without
it the services run as separate processes over Zenoh in lockstep (:mod:`ballcatch.launcher`).
Both give the same results for the same seed. Writes ``results.jsonl`` (one line per
throw) and ``summary.json`` into ``--out``.
"""

from __future__ import annotations

import json
import statistics
import sys
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from ballcatch.overrides import Overrides, check_conditions, overrides_from
from ballcatch.workers import Tap, default_workers, in_process_results, parallel_results
from schemas.errors import BallCatchError
from schemas.keys import Keys
from schemas.throw import ThrowResult


def summarise(results: list[ThrowResult], profile: str, seed: int) -> dict[str, Any]:
    """The campaign's summary (keys fixed by the issue)."""
    n = len(results)
    caught = sum(r.outcome == "caught" for r in results)
    intercepted = caught + sum(r.outcome == "intercepted" for r in results)

    def med(xs: list[float]) -> float | None:
        return statistics.median(xs) if xs else None

    return {
        "throws": n, "intercepted": intercepted, "caught": caught,
        "interception_rate": intercepted / n if n else 0.0,
        "catch_rate": caught / n if n else 0.0,
        "profile": profile, "seed": seed,
        "median_miss_distance_m": med([r.miss_distance for r in results]),
        "median_abs_catch_time_error_s": med([abs(r.catch_time_error) for r in results
                                              if r.catch_time_error is not None]),
        "median_catch_point_error_m": med([r.catch_point_error for r in results
                                           if r.catch_point_error is not None]),
        "joint_limit_violations": sum(r.joint_limit_violations for r in results),
        # throws where the hand was commanded closed before the ball left the glove
        "early_closes": sum(r.early_close for r in results),
        "frames_dropped": sum(r.frames_dropped for r in results),
    }


def result_record(r: ThrowResult) -> dict[str, Any]:
    """One line of results.jsonl."""
    return {
        "throw_id": r.throw_id, "seed": r.seed, "outcome": r.outcome,
        "miss_distance_m": r.miss_distance, "catch_time_error_s": r.catch_time_error,
        "catch_point_error_m": r.catch_point_error, "estimates": r.n_estimates,
        "release_pos": r.release_pos, "release_vel": r.release_vel,
        "arrival_point": r.arrival_point, "flight_time_s": r.flight_time,
        "joint_limit_violations": r.joint_limit_violations,
        "fault": r.fault,
        "early_close": r.early_close, "frames_dropped": r.frames_dropped,
        "conditions": None if r.conditions is None else r.conditions.model_dump(),
    }


@dataclass(frozen=True)
class CampaignSpec:
    """What a campaign runs: its throws, its system and where its results go.

    ``throws`` seeded throws from ``seed`` (throw i gets ``seed + i``), results into
    ``out``. ``in_process``: the handlers in this process (:mod:`ballcatch.workers`); else
    the services as processes over Zenoh in lockstep (:func:`multi_process_results`). The
    first ``trace_throws`` throws are also traced into ``out/traces/``
    (:mod:`ballcatch.traces`) for the report. ``backend``: the bridge's robot backend
    (``mujoco`` or ``c4g``). ``workers`` > 1 (in process, no recording): the throws run in
    that many worker processes (:func:`~ballcatch.workers.parallel_results`), with the same
    results. ``ray``: a Ray cluster's address (``auto``, ``HOST:PORT``, or ``local`` for a
    private instance on this machine): the throws run as Ray actors
    (:func:`ballcatch.cluster.ray_results`), same results. ``conditions``: a conditions file
    (:mod:`sim_service.conditions`; None: the standard campaign); the summary records its
    content, each result the values its throw drew. ``overrides``: the world and the
    services' configs (:class:`~ballcatch.overrides.Overrides`; default: the profile's
    configs in the standard world).
    """

    throws: int
    seed: int
    out: Path
    profile: str = "best"
    in_process: bool = True
    record: Path | None = None  # a Rerun recording (None: none)
    sim_set: tuple[str, ...] = ()  # --sim-set FIELD=VALUE
    trace_throws: int = 3
    backend: str = "mujoco"
    workers: int = 1
    ray: str | None = None
    conditions: Path | None = None
    overrides: Overrides = field(default_factory=Overrides)

    @property
    def seeds(self) -> list[int]:
        """The seed of each throw, in campaign order."""
        return list(range(self.seed, self.seed + self.throws))

    @property
    def parallel(self) -> bool:
        """True when the throws run in worker processes or on Ray."""
        return self.in_process and (self.workers > 1 or self.ray is not None) \
            and self.record is None


def run_campaign(spec: CampaignSpec, progress: Callable[[str], None] | None = None,
                 on_result: Callable[[ThrowResult], None] | None = None,
                 on_start: Callable[[Any, Any], None] | None = None) -> dict[str, Any]:
    """Run the campaign of ``spec`` and write ``results.jsonl`` and ``summary.json``.

    ``progress`` gets one line per throw (default: printed); ``on_result`` sees each result
    as it comes. ``on_start(launch, session)``: multi-process only, called once the services
    are alive (monitors).
    """
    from ballcatch.traces import TraceRecorder
    from sim_service.conditions import load_conditions

    throws, seed, out, profile = spec.throws, spec.seed, spec.out, spec.profile
    in_process, record, trace_throws = spec.in_process, spec.record, spec.trace_throws
    backend, workers, ray, conditions = spec.backend, spec.workers, spec.ray, spec.conditions
    sim_set = list(spec.sim_set)
    cond = load_conditions(conditions)  # a bad file fails before anything runs
    ov = spec.overrides
    world = ov.world()  # a bad world fails before anything runs too
    out.mkdir(parents=True, exist_ok=True)
    seeds = spec.seeds
    say = progress or (lambda s: print(s, flush=True))
    tracer = TraceRecorder(Keys("smartsix"), out, trace_throws)  # also clears old traces
    parallel = spec.parallel
    if parallel and ray is not None:
        from ballcatch.cluster import ray_results

        source = ray_results(seeds, profile, ray, workers if workers > 1 else None, sim_set,
                             backend, out, trace_throws, cond, ov)
    elif parallel:
        source = parallel_results(seeds, profile, workers, sim_set, backend, out, trace_throws,
                                  cond, ov)
    elif in_process:
        source = in_process_results(seeds, profile, record, sim_set,
                                    [tracer] if trace_throws > 0 else None, backend, cond, ov)
    else:
        source = multi_process_results(seeds, profile, record, out, sim_set, backend, on_start,
                                       tracer if trace_throws > 0 else None, conditions, ov)
    results: list[ThrowResult] = []
    t0 = time.monotonic()
    from ballcatch.throw_client import result_line

    with open(out / "results.jsonl", "w") as f:
        for r in source:
            results.append(r)
            f.write(json.dumps(result_record(r)) + "\n")
            f.flush()
            say(f"[{len(results)}/{throws}] {result_line(r)}")
            if on_result is not None:
                on_result(r)
    summary = summarise(results, profile, seed)
    summary["wall_s"] = time.monotonic() - t0
    summary["mode"] = "in-process" if in_process else "multi-process"
    summary["workers"] = workers if parallel else 1
    if ray is not None:
        summary["ray"] = ray
    if backend != "mujoco":
        summary["backend"] = backend
    summary["conditions"] = {"file": None if conditions is None else str(conditions),
                             "values": cond.model_dump(mode="json")}
    summary["world"] = {"file": None if ov.world_file is None else str(ov.world_file),
                        "set": list(ov.world_set), "identity": world.identity()}
    if ov.configs or ov.sets:
        summary["service_configs"] = {n: str(p) for n, p in ov.configs}
        summary["service_sets"] = [f"{n}.{v}" for n, v in ov.sets]
    (out / "summary.json").write_text(json.dumps(summary, indent=2) + "\n")
    return summary


def multi_process_results(seeds: list[int], profile: str, record: Path | None, out: Path,
                          sim_set: list[str] | None = None,
                          backend: str = "mujoco",
                          on_start: Callable[[Any, Any], None] | None = None,
                          tap: Tap | None = None,
                          conditions: Path | None = None,
                          overrides: Overrides | None = None) -> Iterator[ThrowResult]:
    """Start router + services as processes (lockstep) and inject the throws.

    ``backend="c4g"`` also starts the C4G emulator and links it to the bridge's C4G Open
    server on a free loopback UDP port. ``on_start(launch, session)`` runs once every
    service is alive (the client session stays open for the whole campaign). ``tap`` (the
    report's :class:`~ballcatch.traces.TraceRecorder`) sees the ground truth, the estimates
    and the results as they come over Zenoh, so the report has the same figures as an
    in-process campaign's. ``conditions``: the simulator's conditions file (None: standard).
    """
    import zenoh

    from ballcatch.launcher import (
        ServiceSpec,
        available,
        free_udp_port,
        start_system,
        with_backend,
    )
    from ballcatch.throw_client import request_throw, wait_alive
    from ballcatch.topology import ROLES
    from services.netutil import free_port
    from services.zenoh_config import ZenohArgs, build_config

    keys = Keys("smartsix")
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    run_dir = out / "logs"
    run_dir.mkdir(parents=True, exist_ok=True)
    services = with_backend(
        [s for s in ROLES["all"] if available(s) and (s != "dashboard" or record)], backend)
    ov = overrides if overrides is not None else Overrides()
    spec = ServiceSpec(endpoint, backend=backend, profile=profile, sim_set=sim_set or (),
                       record=record,
                       c4g_port=free_udp_port() if backend == "c4g" else None,
                       conditions=conditions, world=ov.world_file, world_set=ov.world_set,
                       service_configs=dict(ov.configs), service_sets=ov.sets_by_service())
    launch = start_system(run_dir, spec, services)
    try:
        with zenoh.open(build_config(ZenohArgs(mode="client", connect=(endpoint,)))) as s:
            wait_alive(s, keys, [n for n in services if n != "dashboard"], timeout_s=120.0)
            subs = [] if tap is None else _tap_bus(s, keys, tap)
            if on_start is not None:
                on_start(launch, s)
            for seed in seeds:
                dead = launch.dead()
                if dead:
                    raise RuntimeError(f"service(s) exited: {dead}; see {run_dir}")
                yield request_throw(s, keys, seed=seed)
            for sub in subs:
                sub.undeclare()
    finally:
        launch.stop()


def _tap_bus(session: Any, keys: Keys, tap: Tap) -> list[Any]:
    """Subscribe ``tap`` to the truth, estimates and results of a running system."""
    import threading

    from schemas.estimate import TrajectoryEstimate
    from schemas.truth import GroundTruth
    from services.codec import decode

    lock = threading.Lock()  # zenoh calls back from its own threads

    def on(cls: type) -> Callable[[Any], None]:
        def cb(sample: Any) -> None:
            try:
                msg: Any = decode(cls, sample.payload.to_bytes())
            except BallCatchError:  # not for the report: the services count their own
                return
            with lock:
                tap(str(sample.key_expr), msg, None)
        return cb

    return [session.declare_subscriber(key, on(cls)) for key, cls in (
        (keys.truth, GroundTruth), (keys.estimate, TrajectoryEstimate),
        (keys.throw_result, ThrowResult))]


def main_campaign(ns: Any) -> int:
    """CLI glue: progress bar on stderr, then the summary, the table and the report's path."""
    from ballcatch.report import ProgressBar, success_table, write_report

    workers = getattr(ns, "workers", None)
    ray = getattr(ns, "ray", None)
    if ray is not None and (not ns.in_process or ns.record is not None):
        from schemas.errors import ConfigError

        raise ConfigError("--ray runs the in-process system's throws on a cluster: add "
                          "--in-process, without --record")
    if workers is None:
        workers = default_workers() if ns.in_process and ns.record is None and ray is None \
            else 1
    if workers < 1:
        from schemas.errors import ConfigError

        raise ConfigError(f"--workers {workers}: expected 1 or more")
    if workers > 1 and not ns.in_process:
        from schemas.errors import ConfigError

        raise ConfigError("--workers runs throws in worker processes of the in-process "
                          "system: add --in-process (the multi-process system is one)")
    if workers > 1 and ns.record is not None:
        from schemas.errors import ConfigError

        raise ConfigError("--record writes one Rerun recording from one process: use "
                          "--workers 1 with it")
    check_conditions(getattr(ns, "conditions", None))  # named, before anything runs
    overrides = overrides_from(ns, ns.profile)  # the world and the configs, checked here
    Path(ns.out).mkdir(parents=True, exist_ok=True)  # an unusable --out fails before a throw
    bar = ProgressBar(ns.throws)
    spec = CampaignSpec(ns.throws, ns.seed, Path(ns.out), ns.profile, ns.in_process,
                        record=ns.record, sim_set=tuple(ns.sim_set or ()),
                        trace_throws=getattr(ns, "traces", 3),
                        backend=getattr(ns, "backend", "mujoco"), workers=workers, ray=ray,
                        conditions=getattr(ns, "conditions", None), overrides=overrides)
    summary = run_campaign(spec, progress=bar.line, on_result=bar.update)
    bar.close()
    print(json.dumps(summary, indent=2))
    print(success_table(summary))
    print(f"report: {write_report(Path(ns.out))}", flush=True)
    return 0 if summary["throws"] == ns.throws else 1


if __name__ == "__main__":  # pragma: no cover
    sys.exit(0)
