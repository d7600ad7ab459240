"""The real-robot command against a C4G peer written from the public facts, in real time.

The PC side runs exactly as the README starts it for the real robot::

    ballcatch up --role control-pc-nosim --clock wall --backend c4g-robot \
        --service-config bridge=<JSON5 with c4g.host, c4g.port, late_cycle_ms, ...>

(router, bridge, estimator and controller, each its own process, no simulator, no camera);
the C4G is :class:`tests.c4g.peer.Peer` in this process (struct-built packets, a scrambled
axis map, an ideal servo), one packet every 2 ms of the wall clock. Each scenario asserts the
largest per-cycle change of the commanded position of every joint (against its velocity
limit of docs/design.md section 4) and that the bridge is still answering at the end.

The late-cycle bound is loosened to 300 ms and a fresh reference is not required every
cycle: this Python peer on a shared test machine is not real-time, and the scenarios
check what the bridge does with the wire, not how fast this machine is.
"""

from __future__ import annotations

import json
import math
import os
import signal
import socket
import struct
import subprocess
import sys
import time
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest

from services.log import read_events
from services.netutil import free_port
from tests.c4g import peer
from tests.procs import ctrl_c_default

# realtime: the peer's 2 ms cycles on the wall clock, the late-cycle bound (loosened to 300 ms)
pytestmark = pytest.mark.realtime

DT = 0.002
STEP_MAX = peer.QD_MAX * DT + 1e-6  # [m, rad] per cycle, plus the float32 rounding
FIGURES: dict[str, list[float]] = {}  # scenario -> largest step / limit per joint


@dataclass
class Pc:
    proc: subprocess.Popen[bytes]
    port: int
    run_dir: Path

    def bridge_events(self) -> list[dict[str, object]]:
        logs = sorted(self.run_dir.glob("*/bridge.log"))
        return read_events(logs[-1]) if logs else []

    def alive(self) -> bool:
        return self.proc.poll() is None and not any(
            e.get("msg") == "stopped" for e in self.bridge_events())


def _free_udp() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


@pytest.fixture(scope="module")
def pc(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Pc]:
    d = tmp_path_factory.mktemp("c4g_scenarios")
    udp = _free_udp()
    cfg = d / "bridge-c4g.json5"
    cfg.write_text(json.dumps({"backend": "c4g", "c4g": {
        "host": "127.0.0.1", "port": udp, "late_cycle_ms": 300.0,
        "require_fresh_reference": False}}))
    env = {**os.environ, "MUJOCO_GL": os.environ.get("MUJOCO_GL", "egl")}
    proc = subprocess.Popen(
        [sys.executable, "-m", "ballcatch.cli", "up", "--role", "control-pc-nosim",
         "--clock", "wall", "--backend", "c4g-robot", "--service-config", f"bridge={cfg}",
         "--port", str(free_port()), "--run-dir", str(d / "runs")],
        env=env, stdout=subprocess.DEVNULL, stderr=subprocess.STDOUT, preexec_fn=ctrl_c_default)
    try:
        yield Pc(proc, udp, d / "runs")
    finally:
        _stop(proc)


def _connect(pc: Pc, q: np.ndarray, timeout_s: float = 120.0) -> peer.Peer:
    """A peer whose first sync was answered (the bridge is up and bound)."""
    p = peer.Peer(("127.0.0.1", pc.port), q, timeout_s=0.5)
    deadline = time.monotonic() + timeout_s
    while p.exchange(peer.cycle_packet(1, p.q, mode=peer.MODE_MONITOR)) is None:
        if time.monotonic() > deadline or pc.proc.poll() is not None:
            raise AssertionError("the PC side did not answer the C4G's first sync")
    p.timeout_s = 1.0
    return p


def _stop(proc: subprocess.Popen[bytes]) -> None:
    """Ctrl-C, as a person would; SIGKILL if it does not end within 30 s."""
    proc.send_signal(signal.SIGINT)
    try:
        proc.wait(timeout=30)
    except subprocess.TimeoutExpired:
        proc.kill()
        proc.wait()


def _rest_of_handshake(p: peer.Peer) -> None:
    """After the first sync (answered in :func:`_connect`): syncs 2-9, init, syncs 11-12."""
    for s in range(2, 10):
        p.expect(peer.cycle_packet(s, p.q, mode=peer.MODE_MONITOR), peer.SYNC_REPLY)
    p.expect(peer.init_packet(), peer.INIT_LEN)
    for s in (11, 12):
        p.expect(peer.cycle_packet(s, p.q, mode=peer.MODE_MONITOR), peer.SYNC_REPLY)
    p.seq = 12


def _handshake(p: peer.Peer, sync_mode: int = peer.MODE_MONITOR) -> None:
    p.status = peer.DRIVE_ON
    p.full_handshake(sync_mode)


def _check(name: str, replies: list[peer.Reply | None]) -> np.ndarray:
    """Largest per-cycle command change within the velocity limits; recorded for the notes."""
    worst = peer.largest_step(replies)
    FIGURES[name] = [round(float(w / (lim * DT)), 4) for w, lim in zip(worst, peer.QD_MAX,
                                                                       strict=True)]
    print(f"{name}: largest step / (qd_max dt) per joint {FIGURES[name]}")
    assert np.all(worst <= STEP_MAX), f"{name}: {worst} > {STEP_MAX}"
    return worst


def _engaged_at(replies: list[peer.Reply | None]) -> peer.Reply:
    first = next(r for r in replies if r is not None and set(r.modes) == {peer.MODE_ABS})
    return first


HOME_LIKE = np.array([0.0, 0.0, 0.03, -2.1, 0.0, -0.57, 0.0])


def test_start_with_j3_at_its_limit(pc: Pc) -> None:
    """J3 starts exactly at its 0 rad limit: held there, then moved within the limits."""
    q0 = HOME_LIKE.copy()
    q0[3] = 0.0
    p = _connect(pc, q0)
    try:
        _rest_of_handshake(p)
        replies = p.run(3.0)
        first = _engaged_at(replies)
        np.testing.assert_allclose(first.target, q0, atol=1e-5)
        _check("start_at_j3_limit", replies)
        assert all(r is not None and r.size == 264 for r in replies)
        assert pc.alive()
    finally:
        p.close()


@pytest.mark.slow
def test_plain_handshake_and_ten_seconds_of_cycles(pc: Pc) -> None:
    """A full handshake and 10 s of cycles: every one answered, seq + 1, in mode 4."""
    p = _connect(pc, HOME_LIKE)
    try:
        _handshake(p)
        replies = p.run(10.0)
        assert len(replies) > 1000
        assert all(r is not None and r.size == 264 for r in replies)
        assert all(set(r.modes) == {peer.MODE_ABS} for r in replies if r is not None)
        _check("plain_10s", replies)
        assert pc.alive()
    finally:
        p.close()


def test_fifty_garbage_datagrams_mid_run(pc: Pc) -> None:
    """50 datagrams of no packet's length (from the C4G) or from another sender: no reply."""
    p = _connect(pc, HOME_LIKE)
    foreign = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    foreign.settimeout(0.3)
    rng = np.random.default_rng(13)
    try:
        _handshake(p)
        replies = p.run(0.5)
        for k in range(50):
            size = int(rng.choice([0, 1, 11, 100, 263, 265, 731, 733, 1199, 1201, 2000]))
            junk = rng.integers(0, 256, size, dtype=np.uint8).tobytes()
            if k % 2:
                p.sock.send(junk)  # wrong length from the C4G's own address
            else:  # another sender, any size, even a cycle's or an init's
                other = int(rng.choice([264, 1200, 732, 12]))
                foreign.sendto(rng.integers(0, 256, other, dtype=np.uint8).tobytes(),
                               ("127.0.0.1", pc.port))
            replies.append(p.cycle())  # the answer read here is the cycle's, not the junk's
        replies += p.run(1.0)
        assert all(r is not None and r.size == 264 for r in replies)
        seqs = [r.seq for r in replies if r is not None]
        assert np.all(np.diff(seqs) == 1), "every answer is the answer to the cycle just sent"
        assert all(set(r.modes) == {peer.MODE_ABS} for r in replies if r is not None)
        with pytest.raises(TimeoutError):
            foreign.recv(4096)  # nothing ever answered the other sender
        _check("garbage_50", replies)
        events = pc.bridge_events()
        assert any("C4G dropped" in str(e.get("msg")) for e in events)
        assert pc.alive()
    finally:
        foreign.close()
        p.close()


@pytest.mark.parametrize("sync_mode", [peer.MODE_MONITOR, peer.MODE_ABS])
def test_pause_then_fresh_handshake_with_j3_moved_20_degrees(pc: Pc, sync_mode: int) -> None:
    """0.75 s of silence, J3 jogged 20 degrees, a fresh handshake: the new pose is held."""
    p = _connect(pc, HOME_LIKE)
    try:
        _handshake(p)
        before = p.run(1.0)
        time.sleep(0.75)  # the fault itself: the C4G silent this long (not a synchronisation)
        old = p.q.copy()
        p.q[3] += 20 * math.pi / 180  # jogged meanwhile
        moved = p.q.copy()
        p.replies.clear()
        _handshake(p, sync_mode)
        after = p.run(1.5)
        first = _engaged_at(after)
        np.testing.assert_allclose(first.target, moved, atol=1e-5)
        j3 = np.array([r.target[3] for r in after if r is not None][:100])
        assert np.all(np.abs(j3 - moved[3]) < np.abs(old[3] - moved[3]) / 4), \
            "no answer heads back to the old pose"
        _check(f"pause_rehandshake_mode{sync_mode}", [*before, None, *after])
        assert pc.alive()
    finally:
        p.close()


def test_client_restart_506(pc: Pc) -> None:
    """A 506 client restart: the init directly, then cycles answered as cycles."""
    p = _connect(pc, HOME_LIKE)
    try:
        _handshake(p)
        before = p.run(0.5)
        p.q[1] += 0.1  # moved while out of open mode
        p.client_restart()
        after = p.run(1.0)
        assert all(r is not None and r.size == 264 for r in after)
        np.testing.assert_allclose(_engaged_at(after).target, p.replies[len(before)].actual,
                                   atol=1e-5)
        _check("client_restart_506", [*before, None, *after])
        assert pc.alive()
    finally:
        p.close()


def test_extreme_values_in_one_sample(pc: Pc) -> None:
    """NaN, infinities and a whole-pose jump at 500 rad/s: 505, logged, the bridge lives."""
    p = _connect(pc, HOME_LIKE)
    try:
        _handshake(p)
        replies = p.run(0.5)
        for bad in ("nan", "jump"):
            raw = bytearray(peer.cycle_packet(p.seq + 1, p.q))
            if bad == "nan":
                struct.pack_into("<f", raw, 12 + 36 * peer.SLOT[3] + 12, math.nan)
                struct.pack_into("<f", raw, 12 + 36 * peer.SLOT[1] + 16, math.inf)
            else:
                wild = p.q + 1.0
                raw = bytearray(peer.cycle_packet(p.seq + 1, wild, np.full(7, 500.0)))
            reply = p.cycle(data=bytes(raw))
            assert reply is not None and set(reply.modes) == {peer.MODE_DRIVE_OFF}
            replies.append(reply)
            replies += p.run(0.3)  # drives off (status 0), answered 505
            assert all(r is not None and set(r.modes) == {peer.MODE_DRIVE_OFF}
                       for r in replies[-20:])
            p.status = peer.DRIVE_ON  # the operator drives on again: safe re-entry
            replies += p.run(0.5)
            assert replies[-1] is not None and set(replies[-1].modes) == {peer.MODE_ABS}
        _check("extreme_values", replies)
        faults = [str(e.get("msg")) for e in pc.bridge_events()
                  if "fault: bad_sample" in str(e.get("msg"))]
        assert any("j3 (slot 5) actualPosition=nan" in f and "j1 (slot 3) actualVelocity=inf"
                   in f for f in faults), faults
        assert pc.alive()
    finally:
        p.close()


@pytest.mark.slow
def test_control_pc_script_runs_the_real_robot_command(tmp_path: Path) -> None:
    """``BALLCATCH_C4G=<bridge JSON5> deploy/control-pc.sh``: the same PC side, answering."""
    udp, port = _free_udp(), free_port()
    cfg = tmp_path / "bridge.json5"
    cfg.write_text(json.dumps({"backend": "c4g", "c4g": {
        "host": "127.0.0.1", "port": udp, "late_cycle_ms": 300.0,
        "require_fresh_reference": False}}))
    router = tmp_path / "router.json5"  # the lab file, moved to loopback
    router.write_text(json.dumps({"mode": "router",
                                  "listen": {"endpoints": [f"tcp/127.0.0.1:{port}"]},
                                  "connect": {"endpoints": []},
                                  "scouting": {"multicast": {"enabled": False}}}))
    root = Path(__file__).resolve().parents[2]
    env = {**os.environ, "BALLCATCH_C4G": str(cfg), "BALLCATCH_ROUTER_CONFIG": str(router),
           "BALLCATCH_SECURE": ""}
    proc = subprocess.Popen(["bash", str(root / "deploy/control-pc.sh"), "--port", str(port),
                             "--run-dir", str(tmp_path / "runs")], cwd=root, env=env,
                            stdout=subprocess.DEVNULL, stderr=subprocess.STDOUT,
                            preexec_fn=ctrl_c_default)
    pc = Pc(proc, udp, tmp_path / "runs")
    try:
        p = _connect(pc, HOME_LIKE)
        try:
            _rest_of_handshake(p)
            replies = p.run(1.0)
            assert all(r is not None and set(r.modes) == {peer.MODE_ABS} for r in replies)
            _check("control_pc_script", replies)
        finally:
            p.close()
        logs = {f.name for f in pc.run_dir.glob("*/*.log")}
        assert {"bridge.log", "estimator.log", "controller.log"} <= logs
        assert "sim.log" not in logs
    finally:
        _stop(proc)
