"""``ballcatch estimate`` on a recorded synthetic flight, and its answers to bad input."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from ballcatch.cli import main
from tests.estimator.flights import Flight, make_flight


def _record(f: Flight, path: Path, missing: tuple[int, ...] = ()) -> None:
    """Write the flight as the command's input: one frame a line, some without the ball."""
    with path.open("w") as fh:
        for i, (t, c, R, uv) in enumerate(
            zip(f.times, f.cameras, f.rotations, f.pixels, strict=True)
        ):
            pix = None if i in missing else [float(uv[0]), float(uv[1])]
            fh.write(json.dumps({"t": float(t), "camera_position": c.tolist(),
                                 "camera_rotation": R.tolist(), "pixel": pix}) + "\n")


def _args(f: Flight, path: Path, *extra: str) -> list[str]:
    gp, gn = f.goal_point, f.goal_normal
    return [
        "estimate", "--observations", str(path),
        "--goal-point", ",".join(f"{x:.17g}" for x in gp),
        "--goal-normal", ",".join(f"{x:.17g}" for x in gn),
        "--focal-px", str(f.focal_px),
        "--principal-point", f"{f.principal[0]},{f.principal[1]}", "--json", *extra,
    ]


def test_recorded_flight_gives_one_line_per_frame_and_the_catch(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """Every frame gets a line; frames without the ball repeat; 100 ms out it is within 3 cm."""
    f = make_flight(7, 0.6, 0.15, spin_accel=2.0, heading=2.0)
    path = tmp_path / "flight.jsonl"
    missing = (5, 30, 31, 60)
    _record(f, path, missing)
    assert main(_args(f, path)) == 0
    lines = [json.loads(x) for x in capsys.readouterr().out.splitlines()]
    assert len(lines) == f.times.size
    for rec in lines:
        for key in ("t", "valid", "catch_point", "catch_time", "catch_point_sigma_m"):
            assert key in rec
    assert [i for i, r in enumerate(lines) if not r["ball_found"]] == list(missing)
    assert lines[31] | {"t": 0, "ball_found": 0} == lines[29] | {"t": 0, "ball_found": 0}
    last = [r for r in lines if r["t"] <= f.catch_time - 0.1][-1]
    assert last["valid"]
    err = np.linalg.norm(np.array(last["catch_point"]) - f.catch_point)
    assert err < 0.03 and err < 3.0 * last["catch_point_sigma_m"] + 0.005
    assert abs(last["catch_time"] - f.catch_time) < 0.02
    first = lines[0]
    assert not first["valid"] and first["catch_point"] is None and first["catch_time"] is None


def test_paper_method_and_release_time(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """--method paper runs Eq. (8)-(11); frames before --release-time are not fitted."""
    f = make_flight(8, 0.8, 0.02, heading=np.pi)
    path = tmp_path / "flight.jsonl"
    _record(f, path)
    assert main(_args(f, path, "--method", "paper", "--release-time", "0.1")) == 0
    lines = [json.loads(x) for x in capsys.readouterr().out.splitlines()]
    assert all(r["reason"] == "before release" for r in lines if r["t"] < 0.1)
    fitted = [r for r in lines if r["method"] is not None]
    assert fitted and all(r["method"] == "paper" for r in fitted)
    assert fitted[0]["n_samples"] == 1


BAD_LINES = [
    ("{not json", "line 2: not JSON"),
    ('{"t": 1.0, "camera_rotation": [[1,0,0],[0,1,0],[0,0,1]], "pixel": null}',
     "line 2: field 'camera_position' is missing"),
    ('{"t": 1.0, "camera_position": [0, 0], "camera_rotation": [[1,0,0],[0,1,0],[0,0,1]],'
     ' "pixel": null}', "line 2: field 'camera_position': expected a list of 3 numbers"),
    ('{"t": 1.0, "camera_position": [0, 0, 0], "camera_rotation": [[2,0,0],[0,1,0],[0,0,1]],'
     ' "pixel": [1, 2]}', "line 2: field 'camera_rotation': not a rotation"),
    ('{"t": 0.0, "camera_position": [0, 0, 0], "camera_rotation": [[1,0,0],[0,1,0],[0,0,1]],'
     ' "pixel": [1, 2]}', "line 2: field 't': 0.0 is not after"),
    ('{"t": 1.0, "camera_position": [0, 0, 0], "camera_rotation": [[1,0,0],[0,1,0],[0,0,1]],'
     ' "pixel": ["a", 2]}', "line 2: field 'pixel'[0]: expected a finite number"),
    ('[1, 2, 3]', "line 2: expected a JSON object"),
    ('{"t": 1.0, "camera_position": [0, 0, 0], "camera_rotation": [[1,0,0],[0,1,0],[0,0,1]],'
     ' "pixel": [1, 2], "radius_px": -3.0}',
     "line 2: field 'radius_px': expected a finite number > 0 or null, got -3.0"),
    ('{"t": 1.0, "camera_position": [0, 0, 0], "camera_rotation": [[1,0,0],[0,1,0],[0,0,1]],'
     ' "pixel": [1, 2], "radius_px": 0}', "line 2: field 'radius_px': expected a finite"),
    ('{"t": 1.0, "camera_position": [0, 0, 0], "camera_rotation": [[1,0,0],[0,1,0],[0,0,1]],'
     ' "pixel": [1, 2], "radius_px": "5"}', "line 2: field 'radius_px': expected a finite"),
    ('{"t": 1.0, "camera_position": [0, 0, 0], "camera_rotation": [[1,0,0],[0,1,0],[0,0,1]],'
     ' "pixel": null, "radius_px": true}', "line 2: field 'radius_px': expected a finite"),
    ('{"t": 1.0, "camera_position": [0, 0, 0], "camera_rotation": [[1,0,0],[0,1,0],[0,0,1]],'
     ' "pixel": [1, 2], "radius_px": Infinity}', "line 2: field 'radius_px': expected a finite"),
]


@pytest.mark.parametrize(("line", "message"), BAD_LINES)
def test_bad_input_names_the_line_and_the_field(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], line: str, message: str
) -> None:
    """A bad line stops the command with exit status 2 and a message, no traceback."""
    good = {"t": 0.0, "camera_position": [0, 0, 0],
            "camera_rotation": [[1, 0, 0], [0, 1, 0], [0, 0, 1]], "pixel": [300.0, 200.0]}
    path = tmp_path / "bad.jsonl"
    path.write_text(json.dumps(good) + "\n" + line + "\n")
    argv = ["estimate", "--observations", str(path), "--goal-point", "1,0,0", "--goal-normal",
            "1,0,0", "--focal-px", "600", "--principal-point", "300,200", "--json"]
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert message in err and "Traceback" not in err


def test_bad_options_and_missing_file_exit_cleanly(tmp_path: Path) -> None:
    """A real process: bad numbers in an option and a missing file give one line, status 2."""
    base = [sys.executable, "-m", "ballcatch.cli", "estimate", "--focal-px", "600",
            "--principal-point", "300,200", "--goal-point", "1,0,0"]
    bad_normal = subprocess.run(
        [*base, "--observations", str(tmp_path / "x.jsonl"), "--goal-normal", "1,zero,0"],
        capture_output=True, text=True, check=False,
    )
    assert bad_normal.returncode == 2 and "--goal-normal" in bad_normal.stderr
    missing = subprocess.run(
        [*base, "--observations", str(tmp_path / "none.jsonl"), "--goal-normal", "1,0,0"],
        capture_output=True, text=True, check=False,
    )
    assert missing.returncode == 2 and "cannot read" in missing.stderr
    assert "Traceback" not in bad_normal.stderr + missing.stderr


def test_goal_normal_of_either_sign_gives_the_same_catch(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """--goal-normal pointing away from the incoming ball is turned round: same output."""
    f = make_flight(9, 0.5, 0.1, heading=-1.0)
    path = tmp_path / "flight.jsonl"
    _record(f, path)
    assert main(_args(f, path)) == 0
    facing = capsys.readouterr().out
    argv = _args(f, path)
    k = argv.index("--goal-normal") + 1
    argv[k] = ",".join(f"{-x:.17g}" for x in f.goal_normal)
    assert main(argv) == 0
    assert capsys.readouterr().out == facing
    assert json.loads(facing.splitlines()[-1])["valid"]


def test_every_flag_says_what_it_does_and_its_default() -> None:
    """Each option of ``ballcatch estimate`` has help naming its default where it has one."""
    import argparse

    from estimator_service.offline import add_arguments

    p = argparse.ArgumentParser()
    add_arguments(p)
    for a in p._actions:
        if a.dest == "help":
            continue
        assert a.help, a.dest
        if a.default not in (None, False) and a.option_strings:
            assert "default" in a.help, a.dest


def _record_radius(f: Flight, path: Path, radius_m: float, every: int = 1) -> None:
    """The flight with ``radius_px`` = f R / |p - c| on every ``every``-th line, null on others."""
    with path.open("w") as fh:
        for i, (t, p, c, R, uv) in enumerate(
            zip(f.times, f.positions, f.cameras, f.rotations, f.pixels, strict=True)
        ):
            r_px = f.focal_px * radius_m / float(np.linalg.norm(p - c))
            rec = {"t": float(t), "camera_position": c.tolist(), "camera_rotation": R.tolist(),
                   "pixel": [float(uv[0]), float(uv[1])]}
            if i % every == 0:
                rec["radius_px"] = r_px
            elif i % 2:
                rec["radius_px"] = None  # null and absent both mean "not measured"
            fh.write(json.dumps(rec) + "\n")


def test_radius_px_is_read_and_null_or_absent_means_not_measured(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """radius_px changes "best" (a depth measurement), not the keys; "paper" ignores it.

    With none measured (null or absent) the output is that of a file without the field.
    """
    f = make_flight(7, 0.6, 0.15, spin_accel=2.0, heading=2.0)
    plain, none, with_r = (tmp_path / n for n in ("plain.jsonl", "none.jsonl", "r.jsonl"))
    _record(f, plain)
    _record_radius(f, none, 0.06, every=10**6)  # only line 0 has one ...
    lines = none.read_text().splitlines()
    first = json.loads(lines[0])
    first["radius_px"] = None  # ... made null: no line has a radius
    none.write_text("\n".join([json.dumps(first), *lines[1:]]) + "\n")
    _record_radius(f, with_r, 0.06)
    outs = []
    for path, extra in ((plain, ()), (none, ()), (with_r, ()), (with_r, ("--ball-radius", "0.02"))):
        assert main(_args(f, path, *extra)) == 0
        outs.append(capsys.readouterr().out)
    assert outs[0] == outs[1]
    assert outs[2] != outs[0] and outs[3] != outs[2]  # the radius and the ball's size count
    recs = [json.loads(x) for x in outs[2].splitlines()]
    assert set(recs[-1]) == set(json.loads(outs[0].splitlines()[-1]))
    last = [r for r in recs if r["t"] <= f.catch_time - 0.1][-1]
    assert last["valid"]
    assert np.linalg.norm(np.array(last["catch_point"]) - f.catch_point) < 0.03
    paper = []
    for path in (plain, with_r):
        assert main(_args(f, path, "--method", "paper")) == 0
        paper.append(capsys.readouterr().out)
    assert paper[0] == paper[1]


def test_ball_radius_defaults_to_the_standard_ball_and_is_checked(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """--ball-radius: the standard world's ball by default (its one definition), bad: status 2."""
    import argparse

    from estimator_service.offline import add_arguments
    from services.world import Ball

    f = make_flight(9, 0.5, 0.1, heading=-1.0)
    path = tmp_path / "flight.jsonl"
    _record_radius(f, path, Ball().radius_m)
    assert main(_args(f, path)) == 0
    default = capsys.readouterr().out
    assert main(_args(f, path, "--ball-radius", repr(Ball().radius_m))) == 0
    assert capsys.readouterr().out == default
    p = argparse.ArgumentParser()
    add_arguments(p)
    text = next(a.help for a in p._actions if a.dest == "ball_radius")
    assert text is not None and f"{Ball().radius_m:g} m" in text
    for bad in ("0", "-0.02", "nan", "0.6"):
        assert main(_args(f, path, "--ball-radius", bad)) == 2
        assert "--ball-radius" in capsys.readouterr().err
