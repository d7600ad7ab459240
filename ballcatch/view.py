"""``ballcatch view``: the simulated world in MuJoCo's own viewer.

Writes the world's MJCF (:func:`sim_service.world.build_world_mjcf`, with the simulator's
config and ``--sim-set`` overrides) to a file and runs ``python -m mujoco.viewer
--mjcf=FILE`` on it: the robot at its model's zero pose, the ball, the pitcher's glove and
the background, to look at and to drag about with MuJoCo's perturbation tools. It needs a
display (the viewer is an OpenGL window); without one it says so and leaves the file.
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile
from pathlib import Path


def write_world(out: Path | None, sim_set: list[str], config: Path | None = None,
                world_file: Path | None = None, world_set: list[str] | None = None) -> Path:
    """Write the world's MJCF to ``out`` (None: a new temporary file); returns its path.

    ``world_file`` / ``world_set``: the :class:`~services.world.WorldConfig` (gravity, the
    ball's radius and mass) as every service reads it (``--world``, ``--world-set``).

    Raises:
        ConfigError: a bad ``--sim-set``, world or config file (the field named).
    """
    from services.config_io import load_config
    from services.world import load_world
    from sim_service.config import SimConfig
    from sim_service.world import build_world_mjcf

    cfg = load_config(SimConfig, config, sim_set)
    text = build_world_mjcf(cfg, load_world(world_file, world_set or []))
    if out is None:
        fd, name = tempfile.mkstemp(prefix="ballcatch-world-", suffix=".xml")
        os.close(fd)
        out = Path(name)
    out.write_text(text)
    return out


def viewer_command(mjcf: Path, python: str = sys.executable) -> list[str]:
    """The command that opens ``mjcf`` in MuJoCo's viewer."""
    return [python, "-m", "mujoco.viewer", f"--mjcf={mjcf}"]


def has_display(env: dict[str, str] | None = None) -> bool:
    """Whether a window can be opened (X11 or Wayland; macOS and Windows always)."""
    env = dict(os.environ) if env is None else env
    return sys.platform in ("darwin", "win32") or bool(env.get("DISPLAY")
                                                        or env.get("WAYLAND_DISPLAY"))


def main_view(ns: argparse.Namespace) -> int:
    """``ballcatch view``: write the MJCF, then run the viewer on it (unless ``--write-only``)."""
    path = write_world(ns.out, ns.sim_set, ns.sim_config, ns.world, ns.world_set)
    cmd = viewer_command(path)
    print(f"world: {path}")
    if ns.write_only or not has_display():
        if not ns.write_only:
            print("no display (DISPLAY / WAYLAND_DISPLAY unset): open it on a machine with "
                  "one with:")
        print(" ".join(cmd))
        return 0
    env = {k: v for k, v in os.environ.items() if k != "MUJOCO_GL"}  # the viewer needs GLFW
    return subprocess.call(cmd, env=env)


def add_arguments(p: argparse.ArgumentParser) -> None:
    """Flags of ``ballcatch view``."""
    from services.world import add_world_flags

    add_world_flags(p)
    p.add_argument("--out", type=Path, default=None, metavar="FILE.xml",
                   help="write the MJCF here (default: a new file in the temporary folder)")
    p.add_argument("--sim-set", action="append", default=[], metavar="FIELD=VALUE",
                   help="simulator config override, as for `up` (see docs/config.md)")
    p.add_argument("--sim-config", type=Path, default=None, metavar="FILE",
                   help="the simulator's JSON5 config (default: the built-in one)")
    p.add_argument("--write-only", action="store_true",
                   help="write the file and print the viewer command, do not run it")
