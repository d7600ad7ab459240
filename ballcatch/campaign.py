"""``ballcatch campaign``: N seeded throws through the whole system, results to a folder.

``--in-process`` runs the same handlers in one process (:mod:`ballcatch.inprocess`); without
it the services run as separate processes over Zenoh in lockstep (:mod:`ballcatch.launcher`).
Both give the same results for the same seed. Writes ``results.jsonl`` (one line per
throw) and ``summary.json`` into ``--out``.
"""

from __future__ import annotations

import json
import os
import statistics
import sys
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

from schemas.errors import BallCatchError
from schemas.keys import Keys
from schemas.throw import ThrowResult
from services.world import WorldConfig, load_world

if TYPE_CHECKING:
    from sim_service.conditions import Conditions


@dataclass(frozen=True)
class Overrides:
    """What a run changes beyond its profile: the world and each service's config.

    The same for every way a campaign runs: in process, in workers, on Ray (it is pickled)
    and as processes (it becomes the services' ``--world``, ``--service-config`` and ``--set``
    flags).
    """

    world_file: Path | None = None  # --world (None: the standard world)
    world_set: tuple[str, ...] = ()  # --world-set FIELD=VALUE
    configs: tuple[tuple[str, Path], ...] = ()  # --service-config NAME=FILE
    sets: tuple[tuple[str, str], ...] = ()  # --set NAME.FIELD=VALUE, as (NAME, FIELD=VALUE)

    def world(self) -> WorldConfig:
        """The world (raises ConfigError, naming the field, when it is bad)."""
        return load_world(self.world_file, list(self.world_set))

    def config(self, name: str, profile: str) -> Any:
        """Service ``name``'s config: the profile's base, its file, its ``--set`` items."""
        from ballcatch.builders import service_config

        path = dict(self.configs).get(name)
        return service_config(name, profile, path, [v for n, v in self.sets if n == name])

    def sim_sets(self) -> list[str]:
        """The ``--set`` items of the simulator."""
        return self.sets_by_service().get("sim", [])

    def sets_by_service(self) -> dict[str, list[str]]:
        """The ``--set`` items per service (each service's own ``--set FIELD=VALUE``)."""
        out: dict[str, list[str]] = {}
        for n, v in self.sets:
            out.setdefault(n, []).append(v)
        return out


def build_handlers(keys: Keys, profile: str, backend: str = "mujoco",
                   bridge_cfg: Any = None, overrides: Overrides | None = None) -> list[Any]:
    """The bridge, vision, estimator and controller handlers of one robot.

    ``backend="c4g"``: the bridge drives the robot through a C4G Open server on a free
    loopback UDP port, and a C4G emulator (backed by the simulator) comes first in the
    list, so that in process it sends each step's C4G packet before the bridge waits for
    it. Handlers with a ``close()`` hold sockets: call it when done (:func:`close_handlers`).
    ``bridge_cfg``: the bridge's :class:`~robot_bridge.config.BridgeConfig` (default: the
    overrides'). Every handler is made by its service's builder (:mod:`ballcatch.builders`)
    from the same config and world as ``python -m <service>`` would read.
    """
    from ballcatch.builders import builder
    from robot_bridge.mujoco_backend import MujocoBackend
    from services.robot.kinematics import RobotKinematics

    ov = overrides if overrides is not None else Overrides()
    world = ov.world()
    kin = RobotKinematics()
    bcfg = bridge_cfg if bridge_cfg is not None else ov.config("bridge", profile)
    front: list[Any] = []
    if backend == "mujoco":
        robot: Any = MujocoBackend(keys)
    elif backend == "c4g":
        from robot_bridge.c4g.backend import C4gBackend
        from robot_bridge.c4g.server import C4gServer

        server = C4gServer(bcfg.c4g.model_copy(
            update={"host": "127.0.0.1", "port": 0, "late_cycle_ms": None}))
        server.start()
        robot = C4gBackend(server, keys, cycle_timeout_s=bcfg.cycle_timeout_s)
        front.append(builder("c4g_emulator").build(
            world, ov.config("c4g_emulator", profile), keys, server.address,
            bcfg.c4g.track_m_per_rev))
    else:
        from schemas.errors import ConfigError

        raise ConfigError(f"backend {backend!r}: expected 'mujoco' or 'c4g'")
    return [
        *front,
        builder("bridge").build(world, bcfg, keys, backend=robot),
        builder("vision").build(world, ov.config("vision", profile), keys, kin=kin),
        builder("estimator").build(world, ov.config("estimator", profile), keys, kin=kin),
        builder("controller").build(world, ov.config("controller", profile), keys, kin=kin),
    ]


def close_handlers(handlers: list[Any]) -> None:
    """Close the handlers that hold a link (the C4G emulator's socket, the bridge's server)."""
    for h in handlers:
        close = getattr(h, "close", None)
        if close is not None:
            close()


Tap = Callable[[str, Any, bytes | None], None]


def in_process_results(seeds: list[int], profile: str, record: Path | None = None,
                       sim_set: list[str] | None = None,
                       taps: list[Tap] | None = None,
                       backend: str = "mujoco",
                       conditions: Conditions | None = None,
                       overrides: Overrides | None = None) -> Iterator[ThrowResult]:
    """Run the throws of ``seeds`` in one process; yields each result.

    ``taps`` are added to the bus's taps: each sees every message ``(key, msg, payload)``.
    ``backend``: the bridge's robot backend (``mujoco`` or ``c4g``, see :func:`build_handlers`).
    The i-th throw gets throw id i + 1 whatever ran before it in this process, so a throw's
    result depends on its seed and its place in the campaign only (:func:`parallel_results`).
    ``conditions``: what the throws and the scene are like (None: the standard campaign).
    """
    bus = make_bus(profile, sim_set, backend, conditions, overrides)
    try:
        yield from _run_in_process(bus, seeds, record, taps)
    finally:
        close_handlers(bus.handlers)


def make_bus(profile: str, sim_set: list[str] | None = None, backend: str = "mujoco",
             conditions: Conditions | None = None, overrides: Overrides | None = None) -> Any:
    """The simulator driver and every service handler on one in-process bus.

    The bus's ``throws`` draws each seed's throw and scene from ``conditions`` (None: the
    standard campaign), as the simulator service does.
    """
    from ballcatch.inprocess import InProcessBus
    from services.config_io import load_config
    from sim_service.conditions import ConditionedThrows
    from sim_service.config import SimConfig
    from sim_service.driver import SimDriver

    ov = overrides if overrides is not None else Overrides()
    world = ov.world()
    keys = Keys("smartsix")
    sim_path = dict(ov.configs).get("sim")
    driver = SimDriver(load_config(SimConfig, sim_path, [*(sim_set or []), *ov.sim_sets()]),
                       keys, world)
    bus = InProcessBus(driver, build_handlers(keys, profile, backend, overrides=ov))
    bus.throws = ConditionedThrows(conditions, driver.cfg, world)  # type: ignore[attr-defined]
    return bus


def run_throw(bus: Any, index: int, seed: int) -> ThrowResult:
    """Throw ``index`` (0-based) of a campaign, seeded ``seed``, on ``bus``: its result."""
    from sim_service.conditions import ConditionedThrows

    throws = getattr(bus, "throws", None) or ConditionedThrows(
        None, bus.driver.cfg, getattr(bus.driver, "world", None))
    bus.driver.throw_id = index  # begin() makes it index + 1
    return bus.run_episode(throws.sample(seed))  # type: ignore[no-any-return]


def _run_in_process(bus: Any, seeds: list[int], record: Path | None,
                    taps: list[Tap] | None) -> Iterator[ThrowResult]:
    keys = bus.driver.keys
    if record is not None:
        from ballcatch.dashboard import DashboardRecorder, open_recording

        recorder = DashboardRecorder(keys, open_recording(record))
        wanted = {s.key for s in recorder.subscriptions()}
        bus.taps.append(lambda k, m, p: recorder.on_message(k, m, p) if k in wanted else None)
    bus.taps.extend(taps or [])
    for i, seed in enumerate(seeds):
        yield run_throw(bus, i, seed)


def default_workers() -> int:
    """The machine's cores: worker processes of an in-process campaign by default."""
    return max(os.cpu_count() or 1, 1)


_WORKER: dict[str, Any] = {}  # the bus of this worker process (parallel_results)


def worker_init(profile: str, sim_set: list[str] | None, backend: str,
                conditions: Conditions | None = None,
                overrides: Overrides | None = None) -> None:
    """Build this worker process's simulator and handlers (a process pool's initializer)."""
    _WORKER["bus"] = make_bus(profile, sim_set, backend, conditions, overrides)


def worker_throw(task: tuple[int, int, bool]) -> tuple[str, str | None]:
    """One throw ``(index, seed, traced)`` in a worker: its result and its trace, as JSON.

    The trace is written by the campaign's own process (a worker may be another machine's).
    """
    import tempfile

    from ballcatch.traces import TraceRecorder

    index, seed, traced = task
    bus = _WORKER["bus"]
    with tempfile.TemporaryDirectory(prefix="ballcatch-trace-") as tmp:
        tracer = TraceRecorder(bus.driver.keys, Path(tmp), 1) if traced else None
        if tracer is not None:
            bus.taps.append(tracer)
        try:
            result = run_throw(bus, index, seed).model_dump_json()
        finally:
            if tracer is not None:
                bus.taps.remove(tracer)
        trace = tracer.written[0].read_text() if tracer is not None and tracer.written else None
    return result, trace


def parallel_results(seeds: list[int], profile: str, workers: int,
                     sim_set: list[str] | None = None, backend: str = "mujoco",
                     trace_out: Path | None = None,
                     trace_throws: int = 0,
                     conditions: Conditions | None = None,
                     overrides: Overrides | None = None) -> Iterator[ThrowResult]:
    """The throws of ``seeds`` in ``workers`` processes, yielded in campaign order.

    Each worker holds its own simulator and handlers (as :func:`in_process_results` does)
    and runs whole throws; a throw's result depends only on its seed and its index, so the
    results equal a one-process run's, line for line. The first ``trace_throws`` throws are
    traced into ``trace_out/traces/``.
    """
    import multiprocessing

    ctx = multiprocessing.get_context("spawn")  # a fresh interpreter: no GL context forked
    tasks = throw_tasks(seeds, trace_throws)
    with ctx.Pool(workers, initializer=worker_init,
                  initargs=(profile, sim_set, backend, conditions, overrides)) as pool:
        for result, trace in pool.imap(worker_throw, tasks, chunksize=1):
            yield keep_trace(result, trace, trace_out)


def throw_tasks(seeds: list[int], trace_throws: int) -> list[tuple[int, int, bool]]:
    """The campaign's throws as ``(index, seed, traced)`` tasks for workers."""
    return [(i, seed, i < trace_throws) for i, seed in enumerate(seeds)]


def keep_trace(result: str, trace: str | None, trace_out: Path | None) -> ThrowResult:
    """A worker's answer: write its trace (if any) under ``trace_out``; the result."""
    from ballcatch.traces import TRACES_DIR

    r = ThrowResult.model_validate_json(result)
    if trace is not None and trace_out is not None:
        folder = trace_out / TRACES_DIR
        folder.mkdir(parents=True, exist_ok=True)
        (folder / f"{r.throw_id}.json").write_text(trace)
    return r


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


def run_campaign(throws: int, seed: int, out: Path, profile: str, in_process: bool,
                 record: Path | None = None, progress: Callable[[str], None] | None = None,
                 sim_set: list[str] | None = None, trace_throws: int = 3,
                 on_result: Callable[[ThrowResult], None] | None = None,
                 backend: str = "mujoco",
                 on_start: Callable[[Any, Any], None] | None = None,
                 workers: int = 1, ray: str | None = None,
                 conditions: Path | None = None,
                 overrides: Overrides | None = None) -> dict[str, Any]:
    """Run the campaign and write ``results.jsonl`` and ``summary.json``.

    In process, the first ``trace_throws`` throws are also traced into ``out/traces/``
    (:mod:`ballcatch.traces`) for the report; ``on_result`` sees each result as it comes.
    ``backend``: the bridge's robot backend (``mujoco`` or ``c4g``). ``on_start(launch,
    session)``: multi-process only, called once the services are alive (monitors).
    ``workers`` > 1 (in process, no recording): the throws run in that many worker
    processes (:func:`parallel_results`), with the same results. ``ray``: a Ray cluster's
    address (``auto``, ``HOST:PORT``, or ``local`` for a private instance on this machine):
    the throws run as Ray actors (:func:`ballcatch.cluster.ray_results`), same results.
    ``conditions``: a conditions file (:mod:`sim_service.conditions`; None: the standard
    campaign); the summary records its content, each result the values its throw drew.
    ``overrides``: the world and the services' configs (:class:`Overrides`; None: the
    profile's configs in the standard world).
    """
    from ballcatch.traces import TraceRecorder
    from sim_service.conditions import load_conditions

    cond = load_conditions(conditions)  # a bad file fails before anything runs
    ov = overrides if overrides is not None else Overrides()
    world = ov.world()  # a bad world fails before anything runs too
    out.mkdir(parents=True, exist_ok=True)
    seeds = list(range(seed, seed + throws))
    say = progress or (lambda s: print(s, flush=True))
    tracer = TraceRecorder(Keys("smartsix"), out, trace_throws)  # also clears old traces
    parallel = in_process and (workers > 1 or ray is not None) and record is None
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
        ROLES,
        ServiceSpec,
        available,
        free_udp_port,
        start_system,
        with_backend,
    )
    from ballcatch.throw_client import request_throw, wait_alive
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
    from ballcatch.cli import check_conditions, overrides_from

    check_conditions(getattr(ns, "conditions", None))  # named, before anything runs
    overrides = overrides_from(ns, ns.profile)  # the world and the configs, checked here
    Path(ns.out).mkdir(parents=True, exist_ok=True)  # an unusable --out fails before a throw
    bar = ProgressBar(ns.throws)
    summary = run_campaign(ns.throws, ns.seed, Path(ns.out), ns.profile, ns.in_process,
                           ns.record, progress=bar.line, sim_set=ns.sim_set,
                           trace_throws=getattr(ns, "traces", 3), on_result=bar.update,
                           backend=getattr(ns, "backend", "mujoco"), workers=workers,
                           ray=ray, conditions=getattr(ns, "conditions", None),
                           overrides=overrides)
    bar.close()
    print(json.dumps(summary, indent=2))
    print(success_table(summary))
    print(f"report: {write_report(Path(ns.out))}", flush=True)
    return 0 if summary["throws"] == ns.throws else 1


if __name__ == "__main__":  # pragma: no cover
    sys.exit(0)
