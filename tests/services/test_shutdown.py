"""Services stop cleanly on SIGTERM.

How fast they stop is a figure of ``ballcatch bench shutdown`` (docs/benchmarks.md), not a
pass/fail bound here: the timeout below only guards against a service that hangs.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time

import pytest
import zenoh

from ballcatch.throw_client import wait_alive
from schemas.keys import Keys
from services.zenoh_config import ZenohArgs, build_config

HANG_S = 60.0  # [s] a service still running this long after SIGTERM hangs


@pytest.mark.parametrize("module", ["robot_bridge", "estimator_service", "vision_service",
                                    "controller_service"])
def test_service_exits_cleanly_on_sigterm(router, module):
    """A running service exits with code 0 on SIGTERM, its session closed, "stopped" logged."""
    name = {"robot_bridge": "bridge", "estimator_service": "estimator",
            "vision_service": "vision", "controller_service": "controller"}[module]
    proc = subprocess.Popen(
        [sys.executable, "-m", module, "--connect", router, "--robot", "shut"],
        env={**os.environ, "PYTHONPATH": os.getcwd()}, stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
    )
    try:
        with zenoh.open(build_config(ZenohArgs(mode="client", connect=(router,)))) as s:
            wait_alive(s, Keys("shut"), [name], timeout_s=60.0)
        t0 = time.monotonic()
        proc.send_signal(signal.SIGTERM)
        try:
            rc = proc.wait(timeout=HANG_S)
        except subprocess.TimeoutExpired:
            pytest.fail(f"{module} still running {HANG_S:g} s after SIGTERM")
        print(f"{module}: stopped {time.monotonic() - t0:.2f} s after SIGTERM (a figure, "
              "not a bound: `ballcatch bench shutdown`)")
    finally:
        if proc.poll() is None:
            proc.kill()
    out = proc.stdout.read().decode() if proc.stdout else ""
    assert rc == 0, out
    # logged once the session is closed (services.process.serve); not the error exit
    assert '"msg": "stopped"' in out, out
    assert '"msg": "stopped on error"' not in out, out


def test_bad_config_fails_at_start_naming_the_field(router):
    """A config value out of range stops the service at start with the field named."""
    proc = subprocess.run(
        [sys.executable, "-m", "robot_bridge", "--connect", router, "--set",
         "watchdog_cycles=0"],
        env={**os.environ, "PYTHONPATH": os.getcwd()}, capture_output=True, timeout=60,
    )
    assert proc.returncode == 2
    assert "watchdog_cycles" in proc.stderr.decode()
