"""Everyday mistakes at the console: one line naming the flag or field, exit code 2.

Each case is what a new user typed (issue 17); none may print a traceback or start
anything it then leaves running.
"""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from ballcatch.cli import main
from services.netutil import free_port

ROOT = Path(__file__).resolve().parents[2]


def _run(argv: list[str], capsys: pytest.CaptureFixture[str]) -> tuple[int, str]:
    try:
        rc = main(argv)
    except SystemExit as exc:  # argparse's own errors
        rc = int(exc.code or 0)
    err = capsys.readouterr().err.strip()
    assert "Traceback" not in err
    return rc, err.splitlines()[-1] if err else ""


@pytest.mark.parametrize(("argv", "says"), [
    (["throw", "--distance", "50"], "--distance 50.0: expected 2 to 15"),
    (["throw", "--arrival-z", "9"], "--arrival-z 9.0: expected 0.2 to 2.5"),
    (["throw", "--distance", "15", "--flight-time", "0.3"], "release speed 58.9 m/s"),
    (["throw", "--seed", "3", "--distance", "6"], "cannot be combined with --distance"),
    (["throw", "--seed", "3", "--connect", "tcp/127.0.0.1:99999"], "port in 1..65535"),
    (["throw", "--seed", "3", "--connect", "127.0.0.1:7447"], "an endpoint looks like"),
    (["throw", "--seed", "3", "--timeout", "0"], "argument --timeout: 0: expected a positive"),
    (["campaign", "--throws", "0"], "argument --throws: 0: expected 1 or more"),
    (["campaign", "--throws", "-3"], "argument --throws: -3: expected 1 or more"),
    (["campaign", "--throws", "1", "--in-process", "--out", "/proc/nope"],
     "cannot use /proc/nope"),
    (["campaign", "--throws", "1", "--workers", "2"], "--workers runs throws in worker"),
    (["up", "--insecure", "--clock", "lockstep", "--time-scale", "0.2"],
     "--time-scale slows the wall clock"),
    (["up", "--insecure", "--sim-set", "foo=1"], "--sim-set: SimConfig: foo: Extra inputs"),
    # a lab role open to the lab network without credentials (issue 30 item 6)
    (["up", "--role", "control-pc", "--router-config", str(ROOT / "deploy/control-pc.json5")],
     "--role control-pc: the router reaches the lab network (tls/192.168.10.12:7447) "
     "without authentication: give --secure DIR"),
    (["up", "--role", "vision-pc", "--host", "0.0.0.0"], "(tcp/0.0.0.0:7447)"),
    (["up", "--role", "sim-host", "--router-connect", "tcp/192.168.10.12:7447"],
     "or --insecure to run open on purpose"),
])
def test_one_line_and_exit_2(argv: list[str], says: str,
                             capsys: pytest.CaptureFixture[str]) -> None:
    """The mistake is named in the last line of stderr; the exit code is 2."""
    rc, line = _run(argv, capsys)
    assert rc == 2 and says in line, line


def test_throw_with_no_router_says_so(capsys: pytest.CaptureFixture[str]) -> None:
    """Nothing listening: a sentence about the router, not zenoh's internal error."""
    rc, line = _run(["throw", "--seed", "3", "--connect", f"tcp/127.0.0.1:{free_port()}"],
                    capsys)
    assert rc == 2 and "cannot reach a Zenoh router" in line and "orchestrator" not in line


@pytest.mark.parametrize(("text", "says"), [
    ("{ hand_close_tme: 0.2 }", "hand_close_tme: Extra inputs are not permitted"),
    ('{ hand_close_time: "x" }', "hand_close_time: Input should be a valid number"),
    ("{ broken ", "cannot read"),
])
def test_bad_service_config_fails_before_anything_starts(
        text: str, says: str, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """A typo, a wrong type, broken JSON5: named at once, no run folder made."""
    cfg = tmp_path / "controller.json5"
    cfg.write_text(text)
    runs = tmp_path / "runs"
    rc, line = _run(["up", "--insecure", "--run-dir", str(runs), "--port", str(free_port()),
                     "--service-config", f"controller={cfg}"], capsys)
    assert rc == 2 and line.startswith(f"ballcatch: --service-config controller={cfg}: "
                                       "ControllerConfig: ") and says in line, line
    assert not runs.exists()


def test_a_child_that_dies_at_start_is_reported_with_its_error(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """A bridge that cannot bind its C4G port: its own error line, not a 120 s timeout."""
    cfg = tmp_path / "bridge.json5"
    cfg.write_text(json.dumps({"backend": "c4g", "c4g": {"host": "192.0.2.77", "port": 1000}}))
    rc, line = _run(["up", "--role", "control-pc-nosim", "--clock", "wall", "--backend",
                     "c4g-robot", "--service-config", f"bridge={cfg}", "--port",
                     str(free_port()), "--run-dir", str(tmp_path / "runs")], capsys)
    assert rc == 2 and "bridge exited" in line and "cannot bind UDP 192.0.2.77:1000" in line


def test_throw_reaches_an_insecure_router_despite_stale_local_credentials(
        tmp_path: Path, capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch
) -> None:
    """Stale local credentials do not stop a throw reaching an insecure router.

    A secured run left runs/secrets/; a router started --insecure refuses that login: the
    throw then connects without one (and here finds no simulator, which it says).
    """
    import zenoh

    from ballcatch.security import generate

    monkeypatch.chdir(tmp_path)
    generate(tmp_path / "runs" / "secrets", ["all"])
    port = free_port()
    conf = zenoh.Config()
    conf.insert_json5("mode", '"router"')
    conf.insert_json5("listen/endpoints", f'["tcp/127.0.0.1:{port}"]')
    conf.insert_json5("scouting/multicast/enabled", "false")
    with zenoh.open(conf):
        rc, line = _run(["throw", "--seed", "3", "--timeout", "1", "--connect",
                         f"tcp/127.0.0.1:{port}"], capsys)
    assert rc == 2 and "cannot reach" not in line and "no simulator serves" in line, line


def test_credentials_of_an_older_version_fail_before_anything_starts(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """`up --secure` with rules made before a stream gained a reader: one line, no run folder."""
    from ballcatch.security import generate
    from tests.deploy.lab import drop_key

    folder = generate(tmp_path / "sec", ["all"])["all"]
    drop_key(folder / "router.json5", "user-sim", "bc/*/controller/status")
    runs = tmp_path / "runs"
    rc, line = _run(["up", "--secure", str(tmp_path / "sec"), "--run-dir", str(runs),
                     "--port", str(free_port())], capsys)
    assert rc == 2 and "lacks bc/*/controller/status" in line, line
    assert "Generate the credentials again" in line and not runs.exists()


def test_a_held_c4g_port_is_one_line_naming_it(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """The bridge's C4G port still bound by another process (an earlier bridge stopping)."""
    import socket

    holder = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    holder.bind(("127.0.0.1", 0))
    port = holder.getsockname()[1]
    try:
        cfg = tmp_path / "bridge.json5"
        cfg.write_text(json.dumps({"backend": "c4g", "c4g": {"host": "127.0.0.1",
                                                             "port": port}}))
        rc, line = _run(["up", "--role", "control-pc-nosim", "--clock", "wall", "--backend",
                         "c4g-robot", "--service-config", f"bridge={cfg}", "--port",
                         str(free_port()), "--run-dir", str(tmp_path / "runs")], capsys)
    finally:
        holder.close()
    assert rc == 2 and f"UDP port {port} on 127.0.0.1 is held by another process" in line
