"""Two hosts in Linux network namespaces joined by a veth pair: the vision PC and the control PC.

The test makes its own hosts (``ip netns add``, ``ip link add ... type veth``, addresses
10.231.0.1/30 and 10.231.0.2/30 only inside them), runs ``ballcatch up --role vision-pc`` in
one and ``--role control-pc`` (with the simulator) in the other, each with its router
(secured: user/password and access control), the routers linked across the veth by the
endpoints of their lab files. A driver in the control namespace measures the cross-host
round trip of typed messages (a Zenoh query to an echo queryable on the vision host) and
runs a short lockstep campaign. The round-trip figures go to ``cross_host_latency.json``
in the test's tmp folder. Needs root and iproute2 (``ip``); skipped otherwise.

Then the link between the hosts is really cut (``ip link set <veth> down`` on the vision
host's end, ``up`` again later) during a throw: once for 1 s, shorter than the simulator's
lockstep acknowledgement timeout (2 s), and once for 3 s, longer than it. The long cut loses
vision (logged by the simulator with its cause, the fault named in the result) and the
robot comes to a defined stop (no joint limit crossed, every acceleration within its limit,
at rest). The short one ends either way: TCP's retransmission backoff brings the link back
either at once (lockstep only stalls, the throw is the uncut one exactly) or about 1 s
after the veth is up, which makes the stall reach the timeout (vision lost, as above).
Then the next throw, with nothing restarted, is caught again and equals the uncut one. The
figures (stall, resumption after the link is back, liveliness changes, the TCP connection
before and after) are printed and go to ``link_cuts.json``.

This file is also the driver and the echo (``python -m tests.deploy.test_netns echo|drive``).
"""

from __future__ import annotations

import argparse
import contextlib
import functools
import itertools
import json
import os
import re
import shutil
import signal
import statistics
import subprocess
import sys
import threading
import time
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import pytest

from tests.procs import ctrl_c_default

# realtime: link cuts of 1 s and 3 s against the simulator's 2 s acknowledgement timeout
pytestmark = pytest.mark.realtime

ROOT = Path(__file__).resolve().parents[2]
ROBOT = "smartsix"
ECHO_KEY = f"bc/{ROBOT}/test/echo"
SUBNET = ("10.231.0.1", "10.231.0.2")  # vision, control
PORT = 7447
PARTICIPANTS = ["sim", "bridge", "vision", "estimator", "controller"]
ACK_TIMEOUT_S = 2.0  # [s] the simulator's default --ack-timeout
CUTS_S = (1.0, 3.0)  # [s] link cuts: shorter, then longer than the timeout
CUT_SEED = 0  # thrown during each cut and after the long one (caught uncut)
CUT_AFTER = 20  # truth samples (10 ms apart) after the release before the cut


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
            time.sleep(0.2)  # the router is not up yet: bounded retry


def echo(config: Path) -> int:
    """Answer every query on ECHO_KEY with the typed message it carried, re-encoded."""
    from schemas.robot import JointState
    from services.codec import decode, encode
    from services.process import install_stop

    stop = install_stop()

    def on_query(q) -> None:  # type: ignore[no-untyped-def]
        msg = decode(JointState, q.payload.to_bytes())
        q.reply(ECHO_KEY, encode(msg))

    with _session(config) as s:
        s.declare_queryable(ECHO_KEY, on_query)
        print("echo ready", flush=True)
        stop.wait()
    return 0


class Watch:
    """What the control host sees of one throw, each stamped with its arrival (monotonic).

    The simulator's joint sensor, vision's lockstep acknowledgements (the only stream that
    crosses the link from the vision host), the simulator's health, the controller's phases
    and every liveliness change.
    """

    HOLD_MARGIN_S = 0.5  # [s] before the acknowledgement timeout can have fired (see held)

    def __init__(self, session: Any, keys: Any) -> None:
        from schemas.clock import LockstepAck
        from schemas.health import ControllerStatus, ServiceHealth
        from schemas.robot import JointState
        from schemas.truth import GroundTruth
        from services.codec import decode

        self.lock = threading.Lock()
        self.cond = threading.Condition(self.lock)
        self.flight = threading.Event()
        self.cut_after = CUT_AFTER
        self.reset()

        def on_sensor(sample: Any) -> None:
            msg = decode(JointState, sample.payload.to_bytes())
            with self.lock:
                self.sensor.append((time.monotonic(), msg))

        def on_ack(sample: Any) -> None:
            decode(LockstepAck, sample.payload.to_bytes())
            with self.lock:
                self.acks.append(time.monotonic())

        def on_health(sample: Any) -> None:
            h = decode(ServiceHealth, sample.payload.to_bytes())
            with self.cond:
                self.health_stamps.append(h.stamp)
                if h.state == "degraded":
                    self.degraded.append(h.detail)
                self.cond.notify_all()

        def on_status(sample: Any) -> None:
            with self.lock:
                self.phases.add(decode(ControllerStatus, sample.payload.to_bytes()).phase)

        def on_truth(sample: Any) -> None:
            if decode(GroundTruth, sample.payload.to_bytes()).phase == "flight":
                self.flight_n += 1
                if self.flight_n >= self.cut_after:
                    self.flight.set()

        def on_alive(sample: Any) -> None:
            with self.lock:
                self.alive.append((time.monotonic(), str(sample.kind).rsplit(".", 1)[-1],
                                   str(sample.key_expr).rsplit("/", 1)[-1]))

        self.subs = [session.declare_subscriber(keys.sim_joint_sensor, on_sensor),
                     session.declare_subscriber(keys.clock_ack("vision"), on_ack),
                     session.declare_subscriber(keys.health("sim"), on_health),
                     session.declare_subscriber(keys.controller_status, on_status),
                     session.declare_subscriber(keys.truth, on_truth),
                     session.liveliness().declare_subscriber(keys.alive_all, on_alive)]

    def health_after(self, t: float, timeout_s: float = 10.0) -> None:
        """Wait for a simulator health report stamped after ``t`` (``time.time()``).

        Published (once a second) after everything the simulator published before ``t``:
        the joint sensor goes out at a higher priority from the same session, so once the
        report is in, so is the throw's last sensor sample; the report also says which
        participants are lost at the end of the throw.
        """
        with self.cond:
            if not self.cond.wait_for(lambda: any(s > t for s in self.health_stamps),
                                      timeout_s):
                raise AssertionError(f"no simulator health report within {timeout_s} s")

    def reset(self) -> None:
        with self.lock:
            self.sensor: list[tuple[float, Any]] = []
            self.acks: list[float] = []
            self.degraded: list[str] = []
            self.health_stamps: list[float] = []
            self.phases: set[str] = set()
            self.alive: list[tuple[float, str, str]] = []
            self.flight_n = 0
            self.flight.clear()


def _gaps(times: list[float], n: int = 3) -> list[tuple[float, float]]:
    """The ``n`` longest gaps between consecutive arrivals: (length [s], start), longest first."""
    gaps = [(b - a, a) for a, b in itertools.pairwise(times)]
    return sorted(gaps, reverse=True)[:n]


def _gap_within(times: list[float], start: float, end: float) -> float:
    """The longest gap between consecutive arrivals that began in [start, end] [s]."""
    return max((b - a for a, b in itertools.pairwise(times) if start <= a <= end),
               default=0.0)


def _tcp_links(peer: str) -> list[str]:
    """This host's established TCP connections to ``peer``: 'local peer' plus ss's retrans."""
    if shutil.which("ss") is None:
        return []
    r = subprocess.run(["ss", "-tnHi", "state", "established", "dst", peer],
                       capture_output=True, text=True, timeout=10)
    out: list[str] = []
    for line in r.stdout.splitlines():
        f = line.split()
        if not line[:1].isspace() and len(f) >= 4:
            out.append(f"{f[-2]} {f[-1]}")
        elif out:
            m = re.search(r"\sretrans:(\S+)", line)  # now/total retransmitted segments
            out[-1] += f" retrans:{m.group(1) if m else '0'}"
    return out


def cut_throw(session: Any, keys: Any, watch: Watch, seed: int, cut_s: float,
              cut_ns: str, cut_dev: str) -> dict[str, Any]:
    """One throw; ``cut_s`` > 0: the link is down that long from ``CUT_AFTER`` into the flight."""
    from ballcatch.throw_client import request_throw

    watch.reset()
    times: dict[str, float] = {}

    def cut() -> None:
        if not watch.flight.wait(60.0):
            return
        times["down"] = time.monotonic()
        _ip("-n", cut_ns, "link", "set", "dev", cut_dev, "down")
        times["down_done"] = time.monotonic()
        time.sleep(cut_s)  # the fault itself lasts this long (not a synchronisation)
        times["up_start"] = time.monotonic()
        _ip("-n", cut_ns, "link", "set", "dev", cut_dev, "up")
        times["up"] = time.monotonic()

    tcp_before = _tcp_links(SUBNET[0])
    worker = threading.Thread(target=cut, daemon=True) if cut_s > 0 else None
    if worker is not None:
        worker.start()
    t0 = time.monotonic()
    r = request_throw(session, keys, seed=seed, timeout_s=120.0)
    wall = time.monotonic() - t0
    watch.health_after(time.time())  # the throw's last sensor samples, its health at the end
    if worker is not None:
        worker.join(timeout=30.0)
    with watch.lock:
        sensor = list(watch.sensor)
        acks = list(watch.acks)
        alive = list(watch.alive)
        degraded = list(watch.degraded)
        phases = sorted(watch.phases)
    arrivals = [t for t, _ in sensor]
    down, up = times.get("down"), times.get("up")
    # the stall: the simulator's stepping (its joint sensor, one sample a step) paused by the
    # cut: the longest pause that began while the link was down
    stall = ack_gap = 0.0
    held = -1  # steps the simulator ran with the link down, before the timeout could fire
    if down is not None:
        stall = _gap_within(arrivals, down - 0.1, up if up is not None else down + 60.0)
        ack_gap = _gap_within(acks, down - 0.1, up if up is not None else down + 60.0)
        if "down_done" in times and "up_start" in times:
            end = min(times["up_start"],
                      times["down_done"] + ACK_TIMEOUT_S - Watch.HOLD_MARGIN_S)
            held = sum(times["down_done"] < t < end for t in arrivals)
    rec: dict[str, Any] = {
        "seed": r.seed, "cut_s": cut_s, "outcome": r.outcome, "miss_distance_m": r.miss_distance,
        "fault": r.fault, "joint_limit_violations": r.joint_limit_violations, "wall_s": wall,
        "sensor_stall_s": stall, "vision_ack_gap_s": ack_gap, "controller_phases": phases,
        "steps_while_down": held,
        # the router link's TCP connection(s) to the vision host, before and after
        "tcp_before": tcp_before, "tcp_after": _tcp_links(SUBNET[0]),
        # the longest pauses of the whole throw, when they began (after the request) [s]
        "longest_sensor_gaps": [(round(g, 3), round(a - t0, 3)) for g, a in _gaps(arrivals)],
        "sim_degraded": sorted(set(degraded)),
        "liveliness": [(round(t - t0, 3), kind, name) for t, kind, name in alive],
        "samples": [{"step": m.step, "q": list(m.q), "qd": list(m.qd)} for _, m in sensor]}
    if down is not None:
        rec["down_at_s"] = down - t0
        if up is not None:
            rec["down_for_s"] = up - down
            rec["first_vision_ack_after_up_s"] = next((t - up for t in acks if t >= up), None)
            rec["first_sensor_after_up_s"] = next((t - up for t, _ in sensor if t >= up), None)
        rec["cut_done"] = not (worker is not None and worker.is_alive()) and up is not None
    print(f"throw seed={r.seed} cut={cut_s:g} s: {r.outcome} miss={r.miss_distance:.3f} m "
          f"in {wall:.1f} s, sensor stall {stall:.2f} s, vision ack gap {ack_gap:.2f} s, "
          f"steps while down {held}, fault: {r.fault}", flush=True)
    return rec


def drive(config: Path, n_ping: int, throws: int, seed: int, out: Path,
          cuts: tuple[float, ...] = (), cut_ns: str = "", cut_dev: str = "") -> int:
    """Wait for every service, measure the round trip, run the throws; JSON to ``out``.

    With ``cuts``: then one throw of ``CUT_SEED`` with the link cut for each duration, and
    one more after the last cut.
    """
    from ballcatch.throw_client import request_throw, wait_alive
    from schemas.keys import Keys
    from schemas.robot import JointState
    from services.codec import decode, encode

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
        cut_runs: list[dict[str, Any]] = []
        if cuts:
            watch = Watch(s, keys)
            for cut_s in (*cuts, 0.0):
                cut_runs.append(cut_throw(s, keys, watch, CUT_SEED, cut_s, cut_ns, cut_dev))
    lat: dict[str, float] = {"samples": len(rtt_us)}
    if rtt_us:
        rtt_us.sort()
        lat |= {"rtt_p50_us": statistics.median(rtt_us),
                "rtt_p90_us": rtt_us[int(0.9 * (len(rtt_us) - 1))],
                "rtt_max_us": rtt_us[-1],
                "one_way_p50_us_est": statistics.median(rtt_us) / 2}
    out.write_text(json.dumps({"latency": lat, "throws": results}, indent=2) + "\n")
    if cuts:
        (out.parent / "link_cuts.json").write_text(json.dumps(cut_runs) + "\n")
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
    """As deploy/*.json5: the vision router (peer given) listens on loopback only."""
    listen = [f"tcp/127.0.0.1:{PORT}"] + ([] if peer else [f"tls/{me}:{PORT}"])
    conf = {"mode": "router",
            "listen": {"endpoints": listen},
            "connect": {"endpoints": [f"tls/{peer}:{PORT}"] if peer else []},
            "scouting": {"multicast": {"enabled": False}}}
    path.write_text(json.dumps(conf, indent=2))
    return path


def _in_ns(ns: str, argv: list[str], log: Path) -> subprocess.Popen[bytes]:
    env = {**os.environ, "PYTHONPATH": str(ROOT), "MUJOCO_GL": "egl",
           "PYTHONUNBUFFERED": "1"}
    return subprocess.Popen(["ip", "netns", "exec", ns, sys.executable, *argv], cwd=ROOT,
                            env=env, stdout=open(log, "wb"), stderr=subprocess.STDOUT,
                            preexec_fn=ctrl_c_default)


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


@dataclass
class Hosts:
    """The two namespaced hosts, their `ballcatch up` processes and the echo."""

    tmp: Path
    vis_ns: str
    ctl_ns: str
    veth: tuple[str, str]  # vision's end, control's end
    secrets: Path
    procs: list[subprocess.Popen[bytes]]

    def drive(self, out: Path, *extra: str, timeout_s: float) -> subprocess.CompletedProcess[str]:
        """Run the driver on the control host; fails the test with every log if it fails."""
        import pytest

        try:
            driver = subprocess.run(
                ["ip", "netns", "exec", self.ctl_ns, sys.executable, "-m",
                 "tests.deploy.test_netns", "drive", "--config",
                 str(self.secrets / "control-pc" / "operator.json5"), "--out", str(out),
                 *extra],
                cwd=ROOT, env={**os.environ, "PYTHONPATH": str(ROOT)}, capture_output=True,
                text=True, timeout=timeout_s)
        except subprocess.TimeoutExpired as exc:
            pytest.fail(f"driver ran past {timeout_s} s: {exc.stdout!r} {exc.stderr!r}"
                        + self.logs())
        assert driver.returncode == 0, driver.stdout + driver.stderr + self.logs()
        return driver

    def logs(self) -> str:
        return "\n".join(f"--- {f.relative_to(self.tmp)}\n{f.read_text(errors='replace')[-3000:]}"
                         for f in sorted(self.tmp.rglob("*.log")))

    def events(self, role: str, service: str) -> list[dict[str, Any]]:
        """The JSON log lines of one service of one host's run."""
        out = []
        for f in (self.tmp / role).glob(f"*/{service}.log"):
            for line in f.read_text(errors="replace").splitlines():
                with contextlib.suppress(json.JSONDecodeError):
                    ev = json.loads(line)
                    if isinstance(ev, dict):
                        out.append(ev)
        return out


@functools.cache
def _reference(seed: int) -> tuple[str, float]:
    """The one-process lockstep result of ``seed``: (outcome, miss distance)."""
    os.environ.setdefault("MUJOCO_GL", "egl")  # the vision camera renders headless
    from ballcatch.workers import in_process_results

    (ref,) = list(in_process_results([seed], "best"))
    return ref.outcome, ref.miss_distance


@pytest.fixture(scope="module")
def hosts(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Hosts]:
    """Both hosts up: the vision role in one namespace, the control role in the other."""
    reason = _skip_reason()
    if reason:
        pytest.skip(reason)
    from ballcatch.security import generate

    tmp_path = tmp_path_factory.mktemp("netns")
    tag = str(os.getpid() % 100000)
    vis_ns, ctl_ns = f"bc-vis-{tag}", f"bc-ctl-{tag}"
    veth = (f"bcv{tag}", f"bcc{tag}")
    secrets = tmp_path / "secrets"
    generate(secrets, ["vision-pc", "control-pc"],
             addresses={"vision-pc": (SUBNET[0],), "control-pc": (SUBNET[1],)})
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

        up = ["-m", "ballcatch.cli", "up", "--secure", str(secrets)]
        procs.append(_in_ns(ctl_ns, [*up, "--role", "control-pc", "--router-config",
                                     str(ctl_lab), "--run-dir", str(tmp_path / "control")],
                            tmp_path / "control-up.log"))
        procs.append(_in_ns(vis_ns, [*up, "--role", "vision-pc", "--router-config",
                                     str(vis_lab), "--run-dir", str(tmp_path / "vision")],
                            tmp_path / "vision-up.log"))
        procs.append(_in_ns(vis_ns, ["-m", "tests.deploy.test_netns", "echo", "--config",
                                     str(secrets / "vision-pc" / "operator.json5")],
                            tmp_path / "echo.log"))
        yield Hosts(tmp_path, vis_ns, ctl_ns, veth, secrets, procs)
    finally:
        for p in reversed(procs):
            _stop(p)
        for ns in made:
            _kill_leftovers(ns)
            subprocess.run(["ip", "netns", "del", ns], capture_output=True, timeout=10)
        # deleting a namespace deletes the veth end inside it, and with it the peer
        subprocess.run(["ip", "link", "del", veth[0]], capture_output=True, timeout=10)


@pytest.mark.slow
def test_campaign_across_two_namespaced_hosts(hosts: Hosts) -> None:
    """A 2-throw lockstep campaign is caught across the veth link; latency is reported."""
    out = hosts.tmp / "cross_host_latency.json"
    hosts.drive(out, "--throws", "2", timeout_s=150)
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
    assert (data["throws"][0]["outcome"], data["throws"][0]["miss_distance_m"]) == (
        _reference(0))
    assert lat["samples"] >= 50
    # the vision service really ran on the other host, its router linked to ours
    assert re.search(r"started: vision", (hosts.tmp / "vision-up.log").read_text())


def _lost_at_timeout(cause: str) -> bool:
    """A lockstep loss from the cut: either of the two timeouts that catch a silent peer.

    The simulator waits for vision's acknowledgement of a round, then for the data that
    acknowledgement announced (an ROI request); which one the cut falls into depends on where
    in the round the link went down (services.lockstep).
    """
    return "no acknowledgement" in cause or "announced data did not arrive" in cause


@pytest.mark.slow
def test_link_cut_between_the_hosts(hosts: Hosts) -> None:
    """The link between the hosts is cut during a throw: a defined end, then a catch again.

    Seed ``CUT_SEED`` is thrown with the link down for 1 s, then for 3 s (the vision host's
    end of the veth set down, then up; nothing else is touched), then once more with the link
    back. Each cut throw ends with a judged result: either lockstep waited the cut out (the
    throw is the uncut one exactly, nothing lost) or vision was lost: the simulator logs it
    with its cause (one of the lockstep timeouts), the result names it, and the robot comes
    to a defined stop (no joint limit crossed, every acceleration within its limit, at rest
    at the end). A 3 s cut is
    longer than the acknowledgement timeout, so always the latter. The last throw, with no
    process restarted on either host, is caught and equals the uncut throw.
    """
    from schemas.robot import JointState
    from schemas.throw import ThrowResult
    from tests.system.test_faults import check_defined_stop

    extra = ["--ping", "0", "--throws", "0", "--cut-ns", hosts.vis_ns, "--cut-dev",
             hosts.veth[0]]
    for c in CUTS_S:
        extra += ["--cut", str(c)]
    lost_before = len(_events(hosts, "lockstep participant lost"))
    rejoined_before = len(_events(hosts, "lockstep participant rejoined"))
    t0 = time.monotonic()
    hosts.drive(hosts.tmp / "cuts_latency.json", *extra, timeout_s=240)
    runs = json.loads((hosts.tmp / "link_cuts.json").read_text())
    print(f"\nlink cuts ({time.monotonic() - t0:.0f} s; details in "
          f"{hosts.tmp / 'link_cuts.json'}):")
    for r in runs:
        print(f"  cut {r['cut_s']:g} s (down {r.get('down_for_s', 0.0):.2f} s): "
              f"{r['outcome']} miss {r['miss_distance_m']:.3f} m in {r['wall_s']:.1f} s; "
              f"stepping stalled {r['sensor_stall_s']:.2f} s ({r['steps_while_down']} steps "
              f"while down), vision's acks silent "
              f"{r['vision_ack_gap_s']:.2f} s, the first {_s(r.get('first_vision_ack_after_up_s'))}"
              f" after the link was up; longest pauses {r['longest_sensor_gaps']} (s, at s); "
              f"liveliness changes {r['liveliness']}; TCP to the vision host "
              f"{r['tcp_before']} -> {r['tcp_after']}; fault: {r['fault']}")

    def result(r: dict[str, Any]) -> ThrowResult:
        return ThrowResult(stamp=0.0, seq=0, source="sim", throw_id=0, seed=r["seed"],
                           outcome=r["outcome"], miss_distance=r["miss_distance_m"],
                           release_pos=(0, 0, 0), release_vel=(0, 0, 0),
                           arrival_point=(0, 0, 0), flight_time=0.0, arrival_time=0.0,
                           joint_limit_violations=r["joint_limit_violations"], fault=r["fault"])

    def samples(r: dict[str, Any]) -> list[JointState]:
        return sorted((JointState(stamp=0.0, seq=i, source="sim", step=m["step"],
                                  q=tuple(m["q"]), qd=tuple(m["qd"]))
                       for i, m in enumerate(r["samples"])), key=lambda m: m.step)

    ref = _reference(CUT_SEED)
    *cut_runs, after = runs
    assert [r["cut_s"] for r in cut_runs] == list(CUTS_S)
    for r in runs:
        check_defined_stop(result(r), samples(r))
    faulted = 0
    for r in cut_runs:
        assert r["cut_done"], r["cut_s"]
        # the cut really held the system up: the simulator waits for vision's acknowledgement
        # of every step, so with the link down (before the timeout can have fired) it ran at
        # most the step already acknowledged (counted; the stall's length is only a figure)
        assert 0 <= r["steps_while_down"] <= 2, r["steps_while_down"]
        if r["fault"] is None:  # waited out: the throw is the uncut one
            assert (r["outcome"], r["miss_distance_m"]) == ref
            assert not r["sim_degraded"]
        else:  # vision lost, the rest went on without it at the timeout: a defined stop
            faulted += 1
            assert "'vision'" in r["fault"] and _lost_at_timeout(r["fault"]), r["fault"]
            assert any("lost vision" in d for d in r["sim_degraded"]), r["sim_degraded"]
            assert "stopped" in r["controller_phases"]  # its own stop on stale measurements
    assert cut_runs[-1]["fault"] is not None  # longer than the timeout
    # logged on the control host with its cause (a timeout), the token still there
    lost = _events(hosts, "lockstep participant lost")[lost_before:]
    assert [e.get("participant") for e in lost] == ["vision"] * faulted, lost
    for e in lost:
        assert _lost_at_timeout(str(e["cause"])) and "present" in str(e["state"]), e
    # the link back, nothing restarted: vision rejoined, the next throw is the uncut one
    rejoined = _events(hosts, "lockstep participant rejoined")[rejoined_before:]
    assert [e.get("participant") for e in rejoined] == ["vision"] * faulted, rejoined
    assert (after["outcome"], after["miss_distance_m"]) == ref and after["fault"] is None
    assert after["outcome"] in ("caught", "intercepted")
    assert [p.poll() for p in hosts.procs] == [None] * len(hosts.procs), hosts.logs()
    for role in ("control", "vision"):  # no service of either host was restarted or exited
        up_log = (hosts.tmp / f"{role}-up.log").read_text()
        assert "exited" not in up_log, up_log


def _s(x: float | None) -> str:
    return "n/a" if x is None else f"{x:.2f} s"


def _events(hosts: Hosts, msg: str) -> list[dict[str, Any]]:
    """The simulator's log lines ``msg`` (on the control host)."""
    return [e for e in hosts.events("control", "sim") if e.get("msg") == msg]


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
    d.add_argument("--cut", type=float, action="append", default=[], metavar="S",
                   help="then cut the link this long during a throw (repeatable)")
    d.add_argument("--cut-ns", default="", help="namespace of the veth end to cut")
    d.add_argument("--cut-dev", default="", help="the veth end to cut")
    ns = p.parse_args(argv)
    if ns.cmd == "echo":
        return echo(ns.config)
    return drive(ns.config, ns.ping, ns.throws, ns.seed, ns.out, tuple(ns.cut), ns.cut_ns,
                 ns.cut_dev)


if __name__ == "__main__":
    sys.exit(main())
