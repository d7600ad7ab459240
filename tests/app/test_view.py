"""``ballcatch view``: the world's MJCF on disk and the viewer command (no display here)."""

from __future__ import annotations

import sys
from pathlib import Path

import mujoco

from ballcatch.cli import main
from ballcatch.view import has_display, viewer_command, write_world
from sim_service.world import BALL_GEOM


def test_the_written_world_loads_in_mujoco_with_the_overrides(tmp_path: Path):
    """The file is a complete MJCF (it compiles) and carries the world's and sim's values."""
    path = write_world(tmp_path / "w.xml", ["camera.fx=520"], world_set=["ball.radius_m=0.08"])
    model = mujoco.MjModel.from_xml_path(str(path))
    ball = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_GEOM, BALL_GEOM)
    assert ball >= 0 and model.geom_size[ball][0] == 0.08


def test_the_command_is_mujocos_viewer_on_that_file(tmp_path: Path):
    """``python -m mujoco.viewer --mjcf=FILE`` with this interpreter."""
    f = tmp_path / "w.xml"
    assert viewer_command(f) == [sys.executable, "-m", "mujoco.viewer", f"--mjcf={f}"]
    assert not has_display({}) or sys.platform in ("darwin", "win32")
    assert has_display({"DISPLAY": ":0"})


def test_write_only_prints_the_command(tmp_path: Path, capsys):
    """``--write-only`` writes the file and prints how to open it, running nothing."""
    out = tmp_path / "world.xml"
    assert main(["view", "--out", str(out), "--write-only"]) == 0
    printed = capsys.readouterr().out
    assert out.is_file() and f"-m mujoco.viewer --mjcf={out}" in printed


def test_a_bad_override_is_one_line_exit_2(tmp_path: Path, capsys):
    """A field that does not exist: the flag and the field named, exit code 2."""
    assert main(["view", "--out", str(tmp_path / "w.xml"), "--sim-set", "ball.radus=1"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "radus" in err[0]
