"""``ballcatch up`` stops on SIGINT as on SIGTERM, however it was started.

A launcher started as a background job of a script inherits SIGINT ignored (and an ignored
signal stays ignored across exec): ``kill -INT`` used to do nothing there, and a script's
SIGKILL after its timeout left the bridge holding the C4G's UDP port.
"""

from __future__ import annotations

import json
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from services.log import read_events
from services.netutil import free_port


def _ignore_sigint() -> None:
    """In the child: SIGINT ignored, as a background job of a non-interactive shell has it."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM])
def test_up_started_with_sigint_ignored_stops_on_either_signal(
        tmp_path: Path, sig: signal.Signals) -> None:
    cfg = tmp_path / "bridge.json5"
    with __import__("socket").socket(2, 2) as s:  # a free UDP port for the C4G link
        s.bind(("127.0.0.1", 0))
        udp = s.getsockname()[1]
    cfg.write_text(json.dumps({"backend": "c4g", "c4g": {"host": "127.0.0.1", "port": udp}}))
    runs = tmp_path / "runs"
    proc = subprocess.Popen(
        [sys.executable, "-m", "ballcatch.cli", "up", "--role", "control-pc-nosim", "--clock",
         "wall", "--backend", "c4g-robot", "--service-config", f"bridge={cfg}", "--port",
         str(free_port()), "--run-dir", str(runs)],
        stdout=subprocess.PIPE, stderr=subprocess.STDOUT, preexec_fn=_ignore_sigint, text=True)
    try:
        assert proc.stdout is not None
        deadline = time.monotonic() + 120.0
        for line in proc.stdout:  # bounded by the deadline and the process's end
            if line.startswith("running") or time.monotonic() > deadline:
                break
        assert proc.poll() is None, "up ended before it ran"

        def bridge_started() -> bool:
            logs = sorted(runs.glob("*/bridge.log"))
            return bool(logs) and any(e.get("msg") == "started" for e in read_events(logs[-1]))

        while not bridge_started():  # the bridge serving its C4G port (bounded)
            assert time.monotonic() < deadline and proc.poll() is None, "no bridge started"
            time.sleep(0.1)  # bounded polling
        proc.send_signal(sig)
        rc = proc.wait(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert rc == 0
    logs = sorted(runs.glob("*/bridge.log"))
    assert logs and any(e.get("msg") == "stopped" for e in read_events(logs[-1]))
    with __import__("socket").socket(2, 2) as s:  # the port is free again at once
        s.bind(("127.0.0.1", udp))
