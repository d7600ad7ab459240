"""Shared fixtures (a Zenoh router on a free loopback port) and the test levels.

Every test gets one of two markers, from what its module imports (followed through the
project's own modules, lazy imports included, by :mod:`tests.levels`):

- ``unit``: pure cores: nothing of Zenoh or MuJoCo is imported, no process is started
  (``pytest -m unit``);
- ``system``: services over real Zenoh, the simulator, processes, the whole system.

``slow`` is set by hand on the longest tests (``pytest -m "not slow"`` skips them). With
``-m unit`` the other modules are not even imported, so the unit level runs where Zenoh and
MuJoCo are not installed.

``realtime`` is set by hand on the tests whose outcome depends on the wall clock or on this
machine's speed (a deadline of the system under test, not a guard against a hang); they run
after all the others, in any order among themselves (also under ``-p random_order``), so
that a shared, loaded machine meets them last and nothing else waits behind them.

The environment every test needs is set here, before any test module is imported: MuJoCo
renders offscreen through EGL (``MUJOCO_GL=egl``, read when ``mujoco`` is imported), so a
test file runs alone exactly as in the whole suite. Ports come from
:func:`services.netutil.free_port`, folders from ``tmp_path``.
"""

from __future__ import annotations

import logging
import os
from collections.abc import Iterator
from pathlib import Path

import pytest

from tests.levels import is_unit_module

os.environ.setdefault("MUJOCO_GL", "egl")  # before any test module imports mujoco


def pytest_ignore_collect(collection_path: Path, config: pytest.Config) -> bool | None:
    """With ``-m unit`` exactly, do not import the system modules at all."""
    if config.getoption("markexpr", "").strip() != "unit":
        return None
    p = Path(collection_path)
    if p.suffix == ".py" and p.name.startswith("test_"):
        return not is_unit_module(p)
    return None


def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    """Mark each test ``unit`` or ``system`` by its module's imports."""
    for item in items:
        unit = is_unit_module(Path(str(item.fspath)))
        item.add_marker(pytest.mark.unit if unit else pytest.mark.system)


class _RealtimeLast:
    """Moves the ``realtime`` tests behind all the others (after any shuffling)."""

    @pytest.hookimpl(trylast=True)
    def pytest_collection_modifyitems(self, items: list[pytest.Item]) -> None:
        """A stable partition: the rest in their order, then the realtime tests in theirs."""
        items[:] = ([i for i in items if i.get_closest_marker("realtime") is None]
                    + [i for i in items if i.get_closest_marker("realtime") is not None])


def pytest_configure(config: pytest.Config) -> None:
    """Register the ordering of the realtime tests (it must run after random_order's)."""
    config.pluginmanager.register(_RealtimeLast(), "ballcatch-realtime-last")


@pytest.fixture()
def router() -> Iterator[str]:
    """A Zenoh router in this process; yields its endpoint."""
    import zenoh

    from services.netutil import free_port
    from services.zenoh_config import ZenohArgs, build_config

    endpoint = f"tcp/127.0.0.1:{free_port()}"
    session = zenoh.open(build_config(ZenohArgs(mode="router", listen=(endpoint,))))
    yield endpoint
    session.close()


@pytest.fixture()
def make_node(router: str) -> Iterator[object]:
    """Factory of ZenohNodes connected to the router; closes them at the end."""
    from schemas.keys import Keys
    from services.node import ZenohNode
    from services.zenoh_config import ZenohArgs

    nodes: list[ZenohNode] = []

    def make(name: str, robot: str = "test") -> ZenohNode:
        node = ZenohNode(name, ZenohArgs(mode="client", connect=(router,)), Keys(robot),
                         logging.getLogger(name))
        nodes.append(node)
        return node

    yield make
    for n in nodes:
        n.close()
