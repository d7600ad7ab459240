"""A campaign's throws on a Ray cluster (``ballcatch campaign --in-process --ray ADDRESS``).

Each Ray actor is one worker of :func:`ballcatch.workers.parallel_results`: it builds its
own simulator and handlers once and runs whole throws; a throw's result depends only on its
seed and its index in the campaign, so a cluster run gives the results of a one-process
run, line for line. Traces come back with the results and are written by the campaign's
process. Ray is an optional extra (``pip install '.[cluster]'``, versions in
``requirements-cluster.lock``); how to start a head and workers on lab machines, and what
every node needs: docs/benchmarks.md, "Campaigns on a Ray cluster".

Every node runs the project from the same path (``PYTHONPATH`` is handed to the actors) with
the same locked environment, and can render offscreen (MuJoCo's EGL libraries:
``bash scripts/bootstrap.sh`` installs them).
"""

from __future__ import annotations

import os
from collections.abc import Iterator
from pathlib import Path
from typing import Any

from schemas.errors import ConfigError
from schemas.throw import ThrowResult

PROJECT_ROOT = Path(__file__).resolve().parents[1]


class _Runner:
    """One worker on a Ray node: a simulator and the handlers, whole throws."""

    def __init__(self, profile: str, sim_set: list[str] | None, backend: str,
                 conditions: Any = None, overrides: Any = None) -> None:
        from ballcatch.workers import worker_init

        worker_init(profile, sim_set, backend, conditions, overrides)

    def run(self, task: tuple[int, int, bool]) -> tuple[str, str | None]:
        """One throw ``(index, seed, traced)``: result and trace as JSON."""
        from ballcatch.workers import worker_throw

        return worker_throw(task)


def connect(address: str) -> Any:
    """Join the Ray cluster at ``address`` (``local``: start a private instance here).

    Raises:
        ConfigError: Ray is not installed, or the cluster cannot be reached.
    """
    try:
        import ray
    except ImportError as exc:
        raise ConfigError("--ray needs Ray: pip install '.[cluster]' (or BALLCATCH_EXTRAS="
                          "cluster bash scripts/bootstrap.sh)") from exc
    env = {"PYTHONPATH": os.pathsep.join([str(PROJECT_ROOT),
                                          os.environ.get("PYTHONPATH", "")]).rstrip(os.pathsep),
           "MUJOCO_GL": os.environ.get("MUJOCO_GL", "egl")}
    try:
        ray.init(address=None if address == "local" else address, include_dashboard=False,
                 log_to_driver=False, runtime_env={"env_vars": env})
    except (ConnectionError, RuntimeError, ValueError) as exc:
        raise ConfigError(f"--ray {address}: cannot join the Ray cluster: {exc}") from exc
    return ray


def ray_results(seeds: list[int], profile: str, address: str, actors: int | None = None,
                sim_set: list[str] | None = None, backend: str = "mujoco",
                trace_out: Path | None = None, trace_throws: int = 0,
                conditions: Any = None, overrides: Any = None) -> Iterator[ThrowResult]:
    """The throws of ``seeds`` on ``actors`` Ray actors (default: the cluster's CPUs).

    Yields the results in campaign order (as :func:`ballcatch.workers.parallel_results`).
    ``conditions``: the campaign's :class:`~sim_service.conditions.Conditions` (None: standard).
    """
    from ballcatch.workers import keep_trace, throw_tasks

    ray = connect(address)
    try:
        from ray.util import ActorPool

        n = actors or max(int(ray.cluster_resources().get("CPU", 1)), 1)
        runner = ray.remote(num_cpus=1)(_Runner)
        pool = ActorPool([runner.remote(profile, sim_set, backend, conditions, overrides)
                          for _ in range(n)])
        tasks = throw_tasks(seeds, trace_throws)
        for result, trace in pool.map(lambda a, t: a.run.remote(t), tasks):
            yield keep_trace(result, trace, trace_out)
    finally:
        ray.shutdown()
