"""A service started by ``ballcatch up`` stops when the launcher is killed outright.

The launcher (``ballcatch.launcher.Launch``) starts each process in its own session, so a
SIGKILL of the launcher reaches none of them; each watches that its launcher is still its
parent (``services.process.install_stop``) and stops as on SIGTERM when it is not.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

from services.netutil import free_port

LAUNCHER = """
import sys, time
from pathlib import Path
from ballcatch.launcher import Launch
launch = Launch(Path(sys.argv[1]))
launch.start("router", ["services.router", "--listen", "tcp/127.0.0.1:" + sys.argv[2]])
print(launch.procs["router"].pid, flush=True)
time.sleep(600)
"""


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    # a zombie waiting for a reaper counts as gone
    try:
        return Path(f"/proc/{pid}/stat").read_text().split()[2] != "Z"
    except FileNotFoundError:
        return False


def test_a_killed_launcher_leaves_no_process_running(tmp_path: Path) -> None:
    """SIGKILL the launcher: the router it started stops by itself (30 s hang guard)."""
    root = Path(__file__).resolve().parents[2]
    env = {**os.environ, "PYTHONPATH": str(root)}
    launcher = subprocess.Popen([sys.executable, "-c", LAUNCHER, str(tmp_path),
                                 str(free_port())], env=env, stdout=subprocess.PIPE, cwd=root)
    assert launcher.stdout is not None
    child = int(launcher.stdout.readline())
    try:
        assert _alive(child)
        launcher.send_signal(signal.SIGKILL)
        launcher.wait()
        deadline = time.monotonic() + 30.0
        while _alive(child) and time.monotonic() < deadline:
            time.sleep(0.1)
        assert not _alive(child), "the router outlived its launcher"
        assert "router stopped" in (tmp_path / "router.log").read_text()
    finally:
        if _alive(child):
            os.kill(child, signal.SIGKILL)
