"""Small network helpers."""

from __future__ import annotations

import socket


def free_port(host: str = "127.0.0.1") -> int:
    """A TCP port nobody listens on right now (for tests and benchmarks)."""
    with socket.socket() as s:
        s.bind((host, 0))
        return int(s.getsockname()[1])


def endpoint_host(endpoint: str) -> str:
    """The host of a Zenoh endpoint or locator, brackets off.

    ``tls/10.0.0.1:7447`` -> ``10.0.0.1``; ``tcp/[::1]:41000#iface=lo`` -> ``::1``;
    ``tcp/localhost:7447`` -> ``localhost``; a bare IPv6 address without a port stays whole.
    """
    body = endpoint.split("/", 1)[-1].split("#", 1)[0].split("?", 1)[0].strip()
    if body.startswith("[") and "]" in body:
        return body[1:body.index("]")]
    return body.rsplit(":", 1)[0] if body.count(":") == 1 else body
