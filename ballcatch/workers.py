"""The in-process system that runs a campaign's throws: one bus, or worker processes.

:func:`make_bus` puts the simulator driver and every service handler on one in-process bus
(:mod:`ballcatch.inprocess`); :func:`in_process_results` runs throws on it in this process,
:func:`parallel_results` in worker processes (:func:`worker_init`, :func:`worker_throw`, also
the Ray actors' of :mod:`ballcatch.cluster`). A throw's result depends only on its seed and
its index in the campaign, so every way gives the same results.
"""

from __future__ import annotations

import os
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import TYPE_CHECKING, Any

from ballcatch.overrides import Overrides
from schemas.keys import Keys
from schemas.throw import ThrowResult

if TYPE_CHECKING:
    from sim_service.conditions import Conditions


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
    kin = RobotKinematics(world.robot)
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
    bus.throws = ConditionedThrows(conditions, driver.cfg, world=world)  # type: ignore[attr-defined]
    return bus


def run_throw(bus: Any, index: int, seed: int) -> ThrowResult:
    """Throw ``index`` (0-based) of a campaign, seeded ``seed``, on ``bus``: its result."""
    from sim_service.conditions import ConditionedThrows

    throws = getattr(bus, "throws", None) or ConditionedThrows(
        None, bus.driver.cfg, world=bus.driver.world)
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
