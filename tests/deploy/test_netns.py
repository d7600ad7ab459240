"""Two hosts in Linux network namespaces joined by a veth pair: the vision PC and the control PC.

The test makes its own hosts (``ip netns add``, ``ip link add ... type veth``, addresses
10.231.0.1/30 and 10.231.0.2/30 only inside them), runs ``ballcatch up --role vision-pc`` in
one and ``--role control-pc`` (with the simulator) in the other, each with its router
(secured: user/password and access control), the routers linked across the veth by the
endpoints of their lab files. A driver in the control namespace measures the cross-host
round trip of typed messages (a Zenoh query to an echo queryable on the vision host) and
runs a short lockstep campaign. The round-trip figures go to ``cross_host_latency.json``
in the test's tmp folder. Needs root and iproute2 (``ip``); skipped otherwise.

This file is also the driver and the echo (``python -m tests.deploy.test_netns echo|drive``).
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import re
import shutil
import signal
import statistics
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
ROBOT = "smartsix"
ECHO_KEY = f"bc/{ROBOT}/test/echo"
SUBNET = ("10.231.0.1", "10.231.0.2")  # vision, control
PORT = 7447
PARTICIPANTS = ["sim", "bridge", "vision", "estimator", "controller"]


# ----------------------------------------------------------------- run inside the hosts
def _session(config: Path, timeout_s: float = 30.0):  # type: ignore[no-untyped-def]
    """A client of this host's router, retried (bounded) while the router starts."""
    import zenoh

    from services.zenoh_config import ZenohArgs, build_config

    args = ZenohArgs(mode="client", connect=(f"tcp/127.0.0.1:{PORT}",), config=config)
    deadline = time.monotonic() + timeout_s
    while True:
        try:
            return zenoh.open(build_config(args))
        except zenoh.ZError:
            if time.monotonic() > deadline:
                raise
            time.sleep(0.2)


def echo(config: Path) -> int:
    """Answer every query on ECHO_KEY with the typed message it carried, re-encoded."""
    from schemas.robot import JointState
    from services.app import install_stop
    from services.codec import decode, encode

    stop = install_stop()

    def on_query(q) -> None:  # type: ignore[no-untyped-def]
        msg = decode(JointState, q.payload.to_bytes())
        q.reply(ECHO_KEY, encode(msg))

    with _session(config) as s:
        s.declare_queryable(ECHO_KEY, on_query)
        print("echo ready", flush=True)
        stop.wait()
    return 0


def drive(config: Path, n_ping: int, throws: int, seed: int, out: Path) -> int:
    """Wait for every service, measure the round trip, run the throws; JSON to ``out``."""
    from schemas.keys import Keys
    from schemas.robot import JointState
    from services.codec import decode, encode
    from services.throw_client import request_throw, wait_alive

    keys = Keys(ROBOT)
    with _session(config) as s:
        wait_alive(s, keys, PARTICIPANTS, timeout_s=60.0)
        q = tuple(0.1 * i for i in range(7))
        rtt_us: list[float] = []
        deadline = time.monotonic() + 20.0
        i = 0
        while len(rtt_us) < n_ping and time.monotonic() < deadline:
            msg = JointState(stamp=time.time(), seq=i, source="ping", step=i, q=q, qd=q)
            t0 = time.perf_counter_ns()
            replies = [r for r in s.get(ECHO_KEY, payload=encode(msg), timeout=2.0)
                       if r.ok is not None]
            t1 = time.perf_counter_ns()
            if replies and decode(JointState, replies[0].ok.payload.to_bytes()).seq == i:
                if i >= 20:  # the first ones warm up routes and caches
                    rtt_us.append((t1 - t0) / 1e3)
                i += 1
            else:
                time.sleep(0.05)  # the echo is not up yet: bounded retry
        results = []
        for k in range(throws):
            r = request_throw(s, keys, seed=seed + k, timeout_s=120.0)
            results.append({"seed": r.seed, "outcome": r.outcome,
                            "miss_distance_m": r.miss_distance})
            print(f"throw seed={r.seed} {r.outcome} miss={r.miss_distance:.3f} m", flush=True)
    lat = {"samples": len(rtt_us)}
    if rtt_us:
        rtt_us.sort()
        lat |= {"rtt_p50_us": statistics.median(rtt_us),
                "rtt_p90_us": rtt_us[int(0.9 * (len(rtt_us) - 1))],
                "rtt_max_us": rtt_us[-1],
                "one_way_p50_us_est": statistics.median(rtt_us) / 2}
    out.write_text(json.dumps({"latency": lat, "throws": results}, indent=2) + "\n")
    return 0


# ----------------------------------------------------------------------------- the test
def _ip(*args: str) -> None:
    subprocess.run(["ip", *args], check=True, capture_output=True, timeout=10)


def _skip_reason() -> str | None:
    if os.geteuid() != 0:
        return "needs root (ip netns)"
    if shutil.which("ip") is None:
        return "iproute2 not installed (apt-get install -y iproute2)"
    probe = f"bcprobe{os.getpid()}"
    try:
        _ip("netns", "add", probe)
    except (subprocess.CalledProcessError, subprocess.TimeoutExpired) as exc:
        err = getattr(exc, "stderr", b"") or b""
        return f"ip netns unavailable: {err.decode(errors='replace').strip()}"
    _ip("netns", "del", probe)
    return None


def _lab_file(path: Path, me: str, peer: str | None) -> Path:
    conf = {"mode": "router",
            "listen": {"endpoints": [f"tcp/127.0.0.1:{PORT}", f"tcp/{me}:{PORT}"]},
            "connect": {"endpoints": [f"tcp/{peer}:{PORT}"] if peer else []},
            "scouting": {"multicast": {"enabled": False}}}
    path.write_text(json.dumps(conf, indent=2))
    return path


def _in_ns(ns: str, argv: list[str], log: Path) -> subprocess.Popen[bytes]:
    env = {**os.environ, "PYTHONPATH": str(ROOT), "MUJOCO_GL": "egl",
           "PYTHONUNBUFFERED": "1"}
    return subprocess.Popen(["ip", "netns", "exec", ns, sys.executable, *argv], cwd=ROOT,
                            env=env, stdout=open(log, "wb"), stderr=subprocess.STDOUT)


def _stop(p: subprocess.Popen[bytes], grace_s: float = 15.0) -> None:
    if p.poll() is None:
        p.send_signal(signal.SIGINT)  # `ballcatch up` stops its services on Ctrl-C
        try:
            p.wait(timeout=grace_s)
        except subprocess.TimeoutExpired:
            p.kill()
            p.wait()


def _kill_leftovers(ns: str) -> None:
    """SIGKILL whatever this test started that still runs in namespace ``ns``."""
    r = subprocess.run(["ip", "netns", "pids", ns], capture_output=True, text=True, timeout=10)
    for pid in r.stdout.split():
        with contextlib.suppress(ProcessLookupError, ValueError):
            os.kill(int(pid), signal.SIGKILL)


def test_campaign_across_two_namespaced_hosts(tmp_path: Path):
    """A 2-throw lockstep campaign is caught across the veth link; latency is reported."""
    import pytest

    reason = _skip_reason()
    if reason:
        pytest.skip(reason)
    from services.security import generate

    tag = str(os.getpid() % 100000)
    vis_ns, ctl_ns = f"bc-vis-{tag}", f"bc-ctl-{tag}"
    veth = (f"bcv{tag}", f"bcc{tag}")
    secrets = tmp_path / "secrets"
    generate(secrets, ["vision-pc", "control-pc"])
    vis_lab = _lab_file(tmp_path / "vision-pc.json5", SUBNET[0], SUBNET[1])
    ctl_lab = _lab_file(tmp_path / "control-pc.json5", SUBNET[1], None)
    procs: list[subprocess.Popen[bytes]] = []
    made: list[str] = []
    try:
        try:
            for ns in (vis_ns, ctl_ns):
                _ip("netns", "add", ns)
                made.append(ns)
                _ip("-n", ns, "link", "set", "lo", "up")
            _ip("link", "add", veth[0], "type", "veth", "peer", "name", veth[1])
            for ns, dev, addr in ((vis_ns, veth[0], SUBNET[0]), (ctl_ns, veth[1], SUBNET[1])):
                _ip("link", "set", dev, "netns", ns)
                _ip("-n", ns, "addr", "add", f"{addr}/30", "dev", dev)
                _ip("-n", ns, "link", "set", dev, "up")
        except subprocess.CalledProcessError as exc:
            pytest.skip(f"cannot build the two hosts ({' '.join(exc.cmd)}): "
                        f"{exc.stderr.decode(errors='replace').strip()}")

        up = ["-m", "services.cli", "up", "--secure", str(secrets)]
        procs.append(_in_ns(ctl_ns, [*up, "--role", "control-pc", "--router-config",
                                     str(ctl_lab), "--run-dir", str(tmp_path / "control")],
                            tmp_path / "control-up.log"))
        procs.append(_in_ns(vis_ns, [*up, "--role", "vision-pc", "--router-config",
                                     str(vis_lab), "--run-dir", str(tmp_path / "vision")],
                            tmp_path / "vision-up.log"))
        procs.append(_in_ns(vis_ns, ["-m", "tests.deploy.test_netns", "echo", "--config",
                                     str(secrets / "vision-pc" / "operator.json5")],
                            tmp_path / "echo.log"))
        out = tmp_path / "cross_host_latency.json"
        driver = subprocess.run(
            ["ip", "netns", "exec", ctl_ns, sys.executable, "-m", "tests.deploy.test_netns",
             "drive", "--config", str(secrets / "control-pc" / "operator.json5"),
             "--throws", "2", "--out", str(out)],
            cwd=ROOT, env={**os.environ, "PYTHONPATH": str(ROOT)}, capture_output=True,
            text=True, timeout=150)
        logs = "\n".join(f"--- {f.name}\n{f.read_text(errors='replace')[-3000:]}"
                         for f in sorted(tmp_path.glob("*.log")))
        assert driver.returncode == 0, driver.stdout + driver.stderr + logs
        data = json.loads(out.read_text())
        outcomes = [t["outcome"] for t in data["throws"]]
        lat = data["latency"]
        print(f"\ncross-host (veth, two secured routers) typed-query round trip: "
              f"p50 {lat.get('rtt_p50_us', float('nan')):.0f} us, "
              f"p90 {lat.get('rtt_p90_us', float('nan')):.0f} us over {lat['samples']} "
              f"samples; outcomes {outcomes}; figures in {out}")
        assert len(outcomes) == 2
        assert sum(o in ("caught", "intercepted") for o in outcomes) >= 1, outcomes
        # lockstep across the link: the first throw is exactly the one-process result
        from services.campaign import in_process_results

        (ref,) = list(in_process_results([0], "best"))
        assert (data["throws"][0]["outcome"], data["throws"][0]["miss_distance_m"]) == (
            ref.outcome, ref.miss_distance)
        assert lat["samples"] >= 50
        # the vision service really ran on the other host, its router linked to ours
        assert re.search(r"started: vision", (tmp_path / "vision-up.log").read_text())
    finally:
        for p in reversed(procs):
            _stop(p)
        for ns in made:
            _kill_leftovers(ns)
            subprocess.run(["ip", "netns", "del", ns], capture_output=True, timeout=10)
        # deleting a namespace deletes the veth end inside it, and with it the peer
        subprocess.run(["ip", "link", "del", veth[0]], capture_output=True, timeout=10)


def main(argv: list[str] | None = None) -> int:
    """The two helper programs: ``echo`` (vision host) and ``drive`` (control host)."""
    p = argparse.ArgumentParser(prog="netns-helper")
    sub = p.add_subparsers(dest="cmd", required=True)
    e = sub.add_parser("echo")
    e.add_argument("--config", type=Path, required=True)
    d = sub.add_parser("drive")
    d.add_argument("--config", type=Path, required=True)
    d.add_argument("--ping", type=int, default=300)
    d.add_argument("--throws", type=int, default=2)
    d.add_argument("--seed", type=int, default=0)
    d.add_argument("--out", type=Path, required=True)
    ns = p.parse_args(argv)
    if ns.cmd == "echo":
        return echo(ns.config)
    return drive(ns.config, ns.ping, ns.throws, ns.seed, ns.out)


if __name__ == "__main__":
    sys.exit(main())
