r"""Every ``ballcatch`` line of the README runs as written, with small sizes.

The commands are read from README.md itself (the lines of its ``bash`` blocks that run
``ballcatch`` or ``deploy/local.sh``, a trailing ``\\`` joining lines, ``# ...`` comments
dropped), so a command edited there is tested as edited, and a new one with no check here
fails :func:`test_every_readme_command_has_a_check`. Each runs in a shell from the
repository root, exits 0 and leaves what it says it does.

Sizes and places are changed by these rules only (:func:`small`), never by rewriting a
command:

- ``--throws N`` becomes ``--throws 2`` (the smallest run that has a throw after a throw);
  ``endurance`` gets ``--throws 3 --warmup 1 --window 1``: its memory bound compares two
  windows after a warm-up, and it refuses fewer throws than warmup + 2 x window;
- a path under ``runs/`` goes to this test's temporary folder (same name);
- the system the clients talk to is ``bash deploy/local.sh`` (the README's own line) on a
  free port: ``--port P`` is appended to it, ``tcp/127.0.0.1:7447`` becomes that port, and
  the clients that rely on the default router (``topics``, ``record``) get ``--connect``;
  the README's first line (``--throws 5 --record``) runs on a port of its own;
- ``obs.jsonl`` (``ballcatch estimate``'s input) is written here: a ballistic flight seen
  by the default palm camera from the goal plane the command names;
- ``record`` runs until Ctrl-C: it is stopped with SIGINT once it has recorded a throw
  (``throw --seed 7``), and ``replay`` replays that file;
- ``view`` runs without a display (it then writes the world and prints the viewer's
  command).

Not run, with the reason: :data:`SKIPPED`. Each command's wall time is printed (pytest
``-s``) and written to ``readme_times.json`` in the temporary folder: figures, not bounds.
"""

from __future__ import annotations

import json
import os
import re
import shlex
import signal
import subprocess
import threading
import time
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pytest

from services.netutil import free_port
from tests.procs import ctrl_c_default

ROOT = Path(__file__).resolve().parents[2]
README = ROOT / "README.md"
SKIPPED = {
    "bash scripts/test.sh": "the test command itself (this test is part of it)",
    "--ray auto": "needs a running Ray cluster of lab machines (docs/benchmarks.md); the "
                  "same campaign on a private local Ray instance is "
                  "tests/system/test_determinism.py",
}
"""README commands not run here (matched by substring), and why."""
GUARD_S = 1800.0  # [s] a command that hangs fails instead of blocking the suite (no bound)


def readme_commands(text: str | None = None) -> list[str]:
    """The shell lines of the README's ``bash`` blocks that run ballcatch or deploy/local.sh."""
    text = README.read_text() if text is None else text
    out: list[str] = []
    for block in re.findall(r"```bash\n(.*?)```", text, flags=re.S):
        joined = re.sub(r"\\\n\s*", " ", block)
        for line in joined.splitlines():
            cmd = re.sub(r"\s+#.*$", "", line).strip()
            if cmd and ("ballcatch" in cmd or "deploy/local.sh" in cmd
                        or cmd.startswith("bash ")):
                out.append(re.sub(r"\s+", " ", cmd))
    return out


def skip_reason(cmd: str) -> str | None:
    """Why ``cmd`` is not run here, or None."""
    return next((why for what, why in SKIPPED.items() if what in cmd), None)


def small(cmd: str, tmp: Path, port: int) -> str:
    """``cmd`` with the size and place rules of this module's docstring applied."""
    words = shlex.split(cmd)
    out: list[str] = []
    sub = _subcommand(words)
    for i, w in enumerate(words):
        if i > 0 and words[i - 1] == "--throws":
            w = "3" if sub == "endurance" else "2"
        elif w.startswith("runs/"):
            w = str(tmp / w)
        elif w == "obs.jsonl":
            w = str(tmp / "obs.jsonl")
        w = w.replace("tcp/127.0.0.1:7447", f"tcp/127.0.0.1:{port}")
        out.append(w)
    if sub == "endurance":
        out += ["--warmup", "1", "--window", "1"]
    if sub in ("topics", "record") and "--connect" not in out:
        out += ["--connect", f"tcp/127.0.0.1:{port}"]
    if sub == "local.sh":
        out += ["--port", str(port)]
    return shlex.join(out)


def _subcommand(words: list[str]) -> str:
    for i, w in enumerate(words):
        if w.endswith("deploy/local.sh"):
            return "local.sh"
        if w.endswith("/ballcatch") and i + 1 < len(words):
            return words[i + 1]
    return ""


def _env() -> dict[str, str]:
    return {**os.environ, "MUJOCO_GL": os.environ.get("MUJOCO_GL", "egl"),
            "PYTHONPATH": str(ROOT)}


@dataclass
class Background:
    """A command left running, its output read line by line as it comes."""

    proc: subprocess.Popen[str]
    lines: list[str] = field(default_factory=list)
    cond: threading.Condition = field(default_factory=threading.Condition)

    @classmethod
    def start(cls, cmd: str, env: dict[str, str] | None = None) -> Background:
        proc = subprocess.Popen(f"exec {cmd}", shell=True, cwd=ROOT, env=env or _env(),
                                text=True,
                                stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                                start_new_session=True, preexec_fn=ctrl_c_default)
        bg = cls(proc)
        threading.Thread(target=bg._read, daemon=True).start()
        return bg

    def _read(self) -> None:
        assert self.proc.stdout is not None
        for line in self.proc.stdout:
            with self.cond:
                self.lines.append(line.rstrip("\n"))
                self.cond.notify_all()
        with self.cond:
            self.cond.notify_all()

    def wait_for(self, pattern: str) -> str:
        """The first output line matching ``pattern`` (fails if the command ends first)."""
        rx = re.compile(pattern)
        with self.cond:
            while True:
                hit = next((ln for ln in self.lines if rx.search(ln)), None)
                if hit is not None:
                    return hit
                assert self.proc.poll() is None or not self._reading(), \
                    f"ended without {pattern!r}:\n" + "\n".join(self.lines[-20:])
                self.cond.wait(5.0)

    def _reading(self) -> bool:
        return self.proc.stdout is not None and not self.proc.stdout.closed

    def interrupt(self) -> int:
        """Ctrl-C (SIGINT to its process group), then its exit code."""
        os.killpg(self.proc.pid, signal.SIGINT)
        return self.proc.wait(timeout=120)


@dataclass
class Ctx:
    """What the commands share: the temporary folder, the system, the timings."""

    tmp: Path
    port: int
    system: Background | None = None
    system_cmd: str = ""
    times: dict[str, float] = field(default_factory=dict)
    recorded: Path | None = None  # the record line's MCAP file, for the replay line

    def run(self, readme_cmd: str, cmd: str) -> subprocess.CompletedProcess[str]:
        t0 = time.monotonic()
        done = subprocess.run(cmd, shell=True, cwd=ROOT, env=_env(), text=True,
                              capture_output=True, timeout=GUARD_S)
        self.times[readme_cmd] = round(time.monotonic() - t0, 1)
        print(f"[{self.times[readme_cmd]:7.1f} s] {cmd}")
        assert done.returncode == 0, f"{cmd}: exit {done.returncode}\n{done.stdout[-3000:]}" \
            f"\n{done.stderr[-3000:]}"
        assert "Traceback" not in done.stderr, done.stderr[-3000:]
        return done


COMMANDS = readme_commands()


@pytest.fixture(scope="module")
def ctx(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Ctx]:
    """The temporary folder and port; at the end the system is stopped, times written."""
    c = Ctx(tmp_path_factory.mktemp("readme"), free_port())
    (c.tmp / "runs").mkdir()
    yield c
    if c.system is not None and c.system.proc.poll() is None:
        c.system.interrupt()
    (c.tmp / "readme_times.json").write_text(json.dumps(c.times, indent=2) + "\n")
    print(json.dumps(c.times, indent=2))


def _system(c: Ctx) -> None:
    """The README's running system (``bash deploy/local.sh``), up and every service alive."""
    if c.system is not None:
        return
    line = next(x for x in COMMANDS if _subcommand(shlex.split(x)) == "local.sh"
                and "--throws" not in x)
    c.system_cmd = small(line, c.tmp, c.port)
    t0 = time.monotonic()
    c.system = Background.start(c.system_cmd)
    c.system.wait_for(r"^running; Ctrl-C stops everything")
    _wait_alive(c.port)
    c.times[line] = round(time.monotonic() - t0, 1)  # until the system is ready
    print(f"[{c.times[line]:7.1f} s] {c.system_cmd} (until ready)")


def _wait_alive(port: int) -> None:
    """Block until the five services' liveliness tokens are seen (the throw needs them)."""
    import zenoh

    from ballcatch.throw_client import wait_alive
    from schemas.keys import Keys
    from services.zenoh_config import ZenohArgs, build_config

    local = ROOT / "runs/secrets/all/operator.json5"
    for conf in ([local] if local.is_file() else []) + [None]:
        try:
            session = zenoh.open(build_config(ZenohArgs(
                mode="client", connect=(f"tcp/127.0.0.1:{port}",), config=conf)))
        except zenoh.ZError:
            continue
        with session:
            wait_alive(session, Keys("smartsix"),
                       ["sim", "bridge", "vision", "estimator", "controller"], timeout_s=300.0)
        return
    raise AssertionError("cannot open a session to the README's system")


def _write_observations(path: Path, readme_cmd: str) -> tuple[np.ndarray, float]:
    """A ballistic flight seen from the goal plane by the default camera, as obs.jsonl.

    Returns the true crossing of the plane (``--goal-point``, ``--goal-normal``) and its time.
    """
    from services.world import WorldConfig

    words = shlex.split(readme_cmd)
    goal = np.array([float(v) for v in words[words.index("--goal-point") + 1].split(",")])
    focal = float(words[words.index("--focal-px") + 1])
    cu, cv = (float(v) for v in words[words.index("--principal-point") + 1].split(","))
    g = np.array(WorldConfig().gravity)
    p0, flight = np.array([goal[0] + 6.0, 0.15, 1.7]), 0.8
    target = np.array([goal[0], -0.1, 1.4])
    v0 = (target - p0 - 0.5 * g * flight**2) / flight
    cam = np.array([goal[0] - 0.1, 0.0, 1.3])
    # world <- OpenCV camera, looking at the pitcher: x right = world -y, y down = world -z,
    # the optical axis = world +x
    rot = np.column_stack([[0.0, -1.0, 0.0], [0.0, 0.0, -1.0], [1.0, 0.0, 0.0]])
    rng = np.random.default_rng(17)
    with path.open("w") as fh:
        for t in np.arange(0.0, 0.65, 1.0 / 112.0):
            p = p0 + v0 * t + 0.5 * g * t * t
            x, y, z = rot.T @ (p - cam)
            uv = [focal * x / z + cu + rng.normal(0, 0.3), focal * y / z + cv + rng.normal(0, 0.3)]
            fh.write(json.dumps({"t": float(t), "camera_position": cam.tolist(),
                                 "camera_rotation": rot.tolist(), "pixel": uv}) + "\n")
    return target, flight


def test_every_readme_command_has_a_check() -> None:
    """The README has ballcatch lines, and each is run below or skipped with a reason."""
    assert len(COMMANDS) >= 10
    for cmd in COMMANDS:
        sub = _subcommand(shlex.split(cmd))
        assert skip_reason(cmd) or sub in CHECKS, f"no check for the README command {cmd!r}"


def _id(cmd: str) -> str:
    return re.sub(r"[^\w.=-]+", "_", cmd.replace(".venv/bin/", ""))[:70]


@pytest.mark.slow  # the whole README: about 8 min on 2 cores with other work
@pytest.mark.parametrize("readme_cmd", COMMANDS, ids=[_id(c) for c in COMMANDS])
def test_readme_command(readme_cmd: str, ctx: Ctx) -> None:
    """Run one README line with the small sizes; it exits 0 and does what it says."""
    why = skip_reason(readme_cmd)
    if why:
        pytest.skip(why)
    sub = _subcommand(shlex.split(readme_cmd))
    CHECKS[sub](ctx, readme_cmd)


# ------------------------------------------------------------------------- the checks
def _local_sh(c: Ctx, readme_cmd: str) -> None:
    if "--throws" not in readme_cmd:  # the running system the clients below talk to
        _system(c)
        assert c.system is not None and c.system.proc.poll() is None
        return
    own = free_port()  # the main job, on a port of its own
    done = c.run(readme_cmd, small(readme_cmd, c.tmp, own))
    assert re.search(r"^2 throws: \d caught", done.stdout, flags=re.M), done.stdout[-2000:]
    rrd = Path(shlex.split(small(readme_cmd, c.tmp, own))[-3])
    assert rrd.suffix == ".rrd" and rrd.stat().st_size > 10_000


def _throw(c: Ctx, readme_cmd: str) -> None:
    _system(c)
    done = c.run(readme_cmd, small(readme_cmd, c.tmp, c.port))
    if "--json" in readme_cmd:
        result = json.loads(done.stdout.strip().splitlines()[-1])
        assert result["outcome"] in ("caught", "intercepted", "missed")
    else:
        assert re.search(r"seed=7 +(caught|intercepted|missed)", done.stdout), done.stdout


def _campaign(c: Ctx, readme_cmd: str) -> None:
    cmd = small(readme_cmd, c.tmp, c.port)
    c.run(readme_cmd, cmd)
    words = shlex.split(cmd)
    out = Path(words[words.index("--out") + 1])
    assert len((out / "results.jsonl").read_text().splitlines()) == 2
    summary = json.loads((out / "summary.json").read_text())
    assert summary
    report = (out / "report.md").read_text()
    assert "paper" in report.lower() and list((out / "figures").glob("*.png"))


def _bench(c: Ctx, readme_cmd: str) -> None:
    done = c.run(readme_cmd, small(readme_cmd, c.tmp, c.port))
    result = json.loads(done.stdout)
    assert isinstance(result, dict) and result


def _topics(c: Ctx, readme_cmd: str) -> None:
    _system(c)
    done = c.run(readme_cmd, small(readme_cmd, c.tmp, c.port))
    assert "health/sim" in done.stdout, done.stdout[-2000:]


def _record(c: Ctx, readme_cmd: str) -> None:
    _system(c)
    cmd = small(readme_cmd, c.tmp, c.port)
    t0 = time.monotonic()
    rec = Background.start(cmd)
    rec.wait_for(r"^recording to ")
    throw = next(x for x in COMMANDS if "throw --seed 7" in x)
    c.run("(a throw while recording)", small(throw, c.tmp, c.port))
    assert rec.interrupt() == 0, "\n".join(rec.lines[-20:])
    c.times[readme_cmd] = round(time.monotonic() - t0, 1)
    said = rec.wait_for(r"messages in ")
    assert int(said.split()[0]) > 100, said
    mcap = Path(shlex.split(cmd)[shlex.split(cmd).index("record") + 1])
    assert mcap.read_bytes()[:8] == b"\x89MCAP0\r\n"
    c.recorded = mcap


def _replay(c: Ctx, readme_cmd: str) -> None:
    if c.recorded is None:
        pytest.skip("replays the file of the record line, which did not run")
    cmd = small(readme_cmd, c.tmp, c.port)
    assert str(c.recorded) in cmd, "replay should read what record wrote"
    done = c.run(readme_cmd, cmd)
    assert re.search(r"estimates", done.stdout), done.stdout[-2000:]


def _estimate(c: Ctx, readme_cmd: str) -> None:
    truth, flight = _write_observations(c.tmp / "obs.jsonl", readme_cmd)
    done = c.run(readme_cmd, small(readme_cmd, c.tmp, c.port))
    lines = [json.loads(x) for x in done.stdout.splitlines()]
    assert len(lines) == len((c.tmp / "obs.jsonl").read_text().splitlines())
    last = lines[-1]
    assert last["valid"]
    assert np.linalg.norm(np.array(last["catch_point"]) - truth) < 0.05
    assert abs(last["catch_time"] - flight) < 0.02


def _view(c: Ctx, readme_cmd: str) -> None:
    cmd = "env -u DISPLAY -u WAYLAND_DISPLAY " + small(readme_cmd, c.tmp, c.port)
    done = c.run(readme_cmd, cmd)
    world = next(ln for ln in done.stdout.splitlines() if ln.startswith("world: "))
    assert "<mujoco" in Path(world.split(": ", 1)[1]).read_text()[:2000]
    assert "mujoco.viewer" in done.stdout


def _endurance(c: Ctx, readme_cmd: str) -> None:
    done = c.run(readme_cmd, small(readme_cmd, c.tmp, c.port))
    assert "endurance: OK" in done.stdout, done.stdout[-2000:]


CHECKS = {"local.sh": _local_sh, "throw": _throw, "campaign": _campaign, "bench": _bench,
          "topics": _topics, "record": _record, "replay": _replay, "estimate": _estimate,
          "view": _view, "endurance": _endurance}
"""What each README command must leave, by its (sub)command."""
