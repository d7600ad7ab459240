"""Shared fixtures: a Zenoh router on a free loopback port, scouting off."""

from __future__ import annotations

import logging
from collections.abc import Iterator

import pytest
import zenoh

from schemas.keys import Keys
from services.netutil import free_port
from services.node import ZenohNode
from services.zenoh_config import ZenohArgs, build_config


@pytest.fixture()
def router() -> Iterator[str]:
    """A Zenoh router in this process; yields its endpoint."""
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    session = zenoh.open(build_config(ZenohArgs(mode="router", listen=(endpoint,))))
    yield endpoint
    session.close()


@pytest.fixture()
def make_node(router: str) -> Iterator[object]:
    """Factory of ZenohNodes connected to the router; closes them at the end."""
    nodes: list[ZenohNode] = []

    def make(name: str, robot: str = "test") -> ZenohNode:
        node = ZenohNode(name, ZenohArgs(mode="client", connect=(router,)), Keys(robot),
                         logging.getLogger(name))
        nodes.append(node)
        return node

    yield make
    for n in nodes:
        n.close()
