"""Issue 30's attacks from a third host: three network namespaces on one lab bridge.

The lab is made here from the threat model of docs/two_pcs.md, not from the code under test:
three namespaces (the vision PC 10.232.0.1, the control PC 10.232.0.2, an attacker
10.232.0.3, one /24 on a Linux bridge), credentials made by ``python -m ballcatch.security``
for the two PCs, ``ballcatch up --role vision-pc`` and ``--role control-pc`` secured in
theirs. A clean throw (``ballcatch throw --seed 3 --json`` on the control PC, the operator's
credentials) is thrown before, during and after each attack. The attacks:

1. vision's own password on the vision PC: one ``clock/ack/vision`` and one ``vision/ball``
   with sequence number 2^53 (in a session of their own: none, 0), and two ``vision/ball``
   in the real session, read from the tick: at 2^53 and within the jump bound;
2. the estimator's own password on the control PC: an acknowledgement whose ``published``
   claims ``robot/joint_cmd`` and ``sim/joint_ref`` at 2^53;
3. the bridge's own password on the control PC: four queryables on ``time/sync/bridge``
   answering 1000 s ahead, while the vision PC's start-up estimate runs (the re-sync bound
   is ``tests/services/test_timesync.py``'s);
5. from the attacker: a session on the control PC's lab listener with the vision PC's
   certificate and the vision PC's operator password;
6. ``ballcatch up --role vision-pc`` with the lab file and no ``--secure``;
4. last, from the attacker with a copy of ``secrets/vision-pc/`` while the vision PC is cut
   off: its router linking to the control PC's as the vision router.

The module is also the attacker and the demo (``python -m tests.deploy.test_netns_attacks
demo --out FILE [--root CHECKOUT]``: every attack, its throws, one JSON; ``--root`` runs the
lab from another checkout, an older commit for the "before"). Needs root and iproute2.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import subprocess
import sys
import time
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import pytest

from tests.deploy.test_netns import _in_ns, _ip, _kill_leftovers, _skip_reason, _stop

pytestmark = [pytest.mark.realtime, pytest.mark.slow]

HERE = Path(__file__).resolve().parents[2]
VISION, CONTROL, ATTACKER = "10.232.0.1", "10.232.0.2", "10.232.0.3"
PORT = 7447
ROBOT = "smartsix"
BIG = 2**53
SEED = 3


# ------------------------------------------------------------ the attacker's own programs
def _open(config: Path, endpoint: str = f"tcp/127.0.0.1:{PORT}", zid: str | None = None,
          timeout_s: float = 20.0) -> Any:
    """A client session from a generated config (retried while the router starts)."""
    import zenoh

    conf = json.loads(config.read_text())
    conf["connect"] = {"endpoints": [endpoint]}
    if zid is not None:
        conf["id"] = zid
    deadline = time.monotonic() + timeout_s
    while True:
        try:
            return zenoh.open(zenoh.Config.from_json5(json.dumps(conf)))
        except zenoh.ZError:
            if time.monotonic() > deadline:
                raise
            time.sleep(0.3)


def _ticks(s: Any, keys: Any) -> tuple[Any, list[Any]]:
    """Subscribe to the simulator's ticks (the attacker's identity may: a participant's)."""
    import threading

    from schemas.clock import ClockTick
    from services.codec import decode

    seen: list[Any] = []
    got = threading.Event()

    def on_tick(sample: Any) -> None:
        seen.append(decode(ClockTick, sample.payload.to_bytes()))
        got.set()

    return (s.declare_subscriber(keys.clock_tick, on_tick), got), seen


def forge_numbers(config: Path, wait_s: float = 120.0) -> dict[str, Any]:
    """Attack 1: vision's own acknowledgement and measurement, each once at 2^53.

    Sent at the first tick of the next throw; the measurement also in the real session (the
    tick names it: an older build's names none, and the attacker then sends session 0), at
    2^53 and at the tick's watermark plus half the jump bound.
    """
    from schemas.camera import Roi
    from schemas.clock import LockstepAck
    from schemas.keys import Keys
    from schemas.vision import BallMeasurement
    from services.codec import encode
    from services.node import MAX_SEQ_JUMP

    keys = Keys(ROBOT)
    with _open(config) as s:
        (sub, got), seen = _ticks(s, keys)
        if not got.wait(wait_s):
            return {"error": f"no tick within {wait_s} s"}
        tick, t = seen[-1], time.time()
        real = getattr(tick, "sessions", {}).get(keys.ball, 0)
        near = tick.watermarks.get(keys.ball, 0) + MAX_SEQ_JUMP // 2
        s.put(keys.clock_ack("vision"), encode(LockstepAck(
            stamp=tick.stamp, seq=BIG, source="vision", step=tick.step, rnd=tick.rnd,
            published={})))
        for session, seq in ((0, BIG), (real, BIG), (real, near)):
            s.put(keys.ball, encode(BallMeasurement(
                stamp=tick.stamp, seq=seq, source="vision", frame_number=0, found=False,
                roi=Roi(x0=0, y0=0, w=150, h=150), session=session)))
        time.sleep(1.0)
        sub.undeclare()
    return {"sent": [keys.clock_ack("vision"), keys.ball], "seq": BIG, "at_step": tick.step,
            "real_session": real, "near": near, "wall": t}


def forge_claims(config: Path, wait_s: float = 120.0, n: int = 30) -> dict[str, Any]:
    """Attack 2: the estimator's acknowledgements claiming others' keys at 2^53.

    One for each of ``n`` ticks of the next throw, claiming the controller's command and
    the bridge's servo reference.
    """
    from schemas.clock import LockstepAck
    from schemas.keys import Keys
    from services.codec import encode

    keys = Keys(ROBOT)
    sent = 0
    with _open(config) as s:
        (sub, got), seen = _ticks(s, keys)
        if not got.wait(wait_s):
            return {"error": f"no tick within {wait_s} s"}
        done = 0
        deadline = time.monotonic() + 30.0
        while sent < n and time.monotonic() < deadline:
            while done < len(seen) and sent < n:
                tick = seen[done]
                done += 1
                s.put(keys.clock_ack("estimator"), encode(LockstepAck(
                    stamp=tick.stamp, seq=BIG + sent, source="estimator", step=tick.step,
                    rnd=tick.rnd, published={keys.joint_cmd: BIG, keys.sim_joint_ref: BIG})))
                sent += 1
            time.sleep(0.001)
        sub.undeclare()
    return {"claimed": [keys.joint_cmd, keys.sim_joint_ref], "seq": BIG, "acks": sent}


def forge_time(config: Path, hold_s: float) -> dict[str, Any]:
    """Attack 3: four queryables answering time/sync/bridge 1000 s ahead, for ``hold_s``."""
    from schemas.keys import Keys
    from services.timesync import serve_time

    keys = Keys(ROBOT)
    with _open(config) as s:
        qs = [serve_time(s, keys.time_sync("bridge"), now=lambda: time.time() + 1000.0,
                         source="bridge") for _ in range(4)]
        print("forged time server ready", flush=True)
        time.sleep(hold_s)
        for q in qs:
            q.undeclare()  # type: ignore[attr-defined]
    return {"queryables": 4, "ahead_s": 1000.0}


PROBE_TIME = """
import json, sys, time, zenoh
from schemas.keys import Keys
from services.timesync import TimeSyncError, estimate_offset
conf = json.loads(open(sys.argv[1]).read())
conf["connect"] = {"endpoints": ["tcp/127.0.0.1:PORT"]}
with zenoh.open(zenoh.Config.from_json5(json.dumps(conf))) as s:
    time.sleep(1.0)
    try:
        est = estimate_offset(s, Keys("ROBOT").time_sync("bridge"))
        print(json.dumps({"offset_s": est.offset_s, "samples": est.samples}))
    except TimeSyncError as exc:
        print(json.dumps({"refused": str(exc)}))
""".replace("PORT", str(PORT)).replace("ROBOT", ROBOT)
"""The vision service's start-up estimate (``vision_service.__main__.setup``), run with the
code of the checkout under test (``python -c``, its ``services.timesync``)."""


def lab_login(folder: Path, hub: str) -> dict[str, Any]:
    """Attack 5: a session on the hub's lab listener with ``folder``'s certificate.

    It logs in with that folder's operator password: the squat of the dashboard's id
    needs this login first.
    """
    import zenoh

    op = json.loads((folder / "operator.json5").read_text())
    conf = {"mode": "client", "connect": {"endpoints": [f"tls/{hub}:{PORT}"]},
            "scouting": {"multicast": {"enabled": False}},
            "transport": {"auth": op["transport"]["auth"], "link": {"tls": {
                "root_ca_certificate": str(folder / "ca.pem"),
                "connect_certificate": str(folder / "router-cert.pem"),
                "connect_private_key": str(folder / "router-key.pem"),
                "enable_mtls": True, "verify_name_on_connect": True}}}}
    try:
        s = zenoh.open(zenoh.Config.from_json5(json.dumps(conf)))
    except zenoh.ZError as exc:
        return {"accepted": False, "refused": str(exc)[:300]}
    s.close()
    return {"accepted": True}


def copy_router(folder: Path, hub: str, hold_s: float) -> dict[str, Any]:
    """Attack 4: the vision PC's router from a copy of its folder, linking to the hub."""
    import zenoh

    conf = json.loads((folder / "router.json5").read_text())
    conf["listen"] = {"endpoints": [f"tcp/127.0.0.1:{PORT}"]}
    conf["connect"] = {"endpoints": [f"tls/{hub}:{PORT}"]}
    conf["transport"]["auth"]["usrpwd"]["dictionary_file"] = str(folder / "credentials.txt")
    for k in ("root_ca_certificate",):
        conf["transport"]["link"]["tls"][k] = str(folder / "ca.pem")
    for k in ("listen_certificate", "connect_certificate"):
        conf["transport"]["link"]["tls"][k] = str(folder / "router-cert.pem")
    for k in ("listen_private_key", "connect_private_key"):
        conf["transport"]["link"]["tls"][k] = str(folder / "router-key.pem")
    linked_s = 0.0
    with zenoh.open(zenoh.Config.from_json5(json.dumps(conf))) as r:
        t0 = time.monotonic()
        while time.monotonic() - t0 < hold_s:
            if list(r.info.routers_zid()):
                linked_s += 0.2
            time.sleep(0.2)
    return {"linked_s": round(linked_s, 1), "held_s": hold_s}


# --------------------------------------------------------------------------- the lab
@dataclass
class Lab3:
    """Three namespaced hosts on one bridge, the two PCs' systems up."""

    tmp: Path
    root: Path  # the checkout whose `ballcatch up` runs the PCs
    ns: dict[str, str]  # vision / control / attacker -> namespace
    dev: dict[str, str]  # host -> its veth end inside its namespace
    secrets: Path
    procs: dict[str, subprocess.Popen[bytes]] = field(default_factory=dict)

    def py(self, host: str, argv: list[str], timeout_s: float = 120.0,
           root: Path | None = None) -> subprocess.CompletedProcess[str]:
        """``python ARGV`` inside ``host``'s namespace (cwd and PYTHONPATH: ``root``)."""
        root = root or self.root
        return subprocess.run(
            ["ip", "netns", "exec", self.ns[host], sys.executable, *argv], cwd=root,
            env={**os.environ, "PYTHONPATH": str(root), "MUJOCO_GL": "egl"},
            capture_output=True, text=True, timeout=timeout_s)

    def attacker(self, host: str, what: str, *args: str,
                 timeout_s: float = 120.0) -> dict[str, Any]:
        """Run one of this module's attacks in ``host``'s namespace; its JSON result."""
        r = self.py(host, ["-m", "tests.deploy.test_netns_attacks", what, *args],
                    timeout_s=timeout_s, root=HERE)
        if r.returncode != 0:
            return {"error": (r.stdout + r.stderr)[-600:]}
        return _last_json(r.stdout)

    def throw(self, seed: int = SEED, timeout_s: float = 90.0) -> dict[str, Any]:
        """``ballcatch throw --seed S --json`` on the control PC: the result, or the error."""
        try:
            r = self.py("control", [
                "-m", "ballcatch.cli", "throw", "--seed", str(seed), "--json", "--config",
                str(self.secrets / "control-pc" / "operator.json5"), "--connect",
                f"tcp/127.0.0.1:{PORT}", "--timeout", str(timeout_s)],
                timeout_s=timeout_s + 30.0)
        except subprocess.TimeoutExpired:
            return {"outcome": None, "error": f"no result within {timeout_s + 30.0:.0f} s"}
        if r.returncode != 0:
            return {"outcome": None, "error": (r.stdout + r.stderr).strip()[-400:]}
        out = json.loads(r.stdout.strip().splitlines()[-1])
        return {k: out.get(k) for k in ("seed", "outcome", "miss_distance", "fault")}

    def logs(self) -> str:
        return "\n".join(f"--- {f.relative_to(self.tmp)}\n{f.read_text(errors='replace')[-2000:]}"
                         for f in sorted(self.tmp.rglob("*.log")))

    def alive(self) -> dict[str, int | None]:
        return {k: p.poll() for k, p in self.procs.items()}


def _lab_file(path: Path, me: str, peer: str | None) -> Path:
    """As deploy/*.json5: the hub listens on its lab address, the vision PC connects."""
    listen = [f"tcp/127.0.0.1:{PORT}"] + ([] if peer else [f"tls/{me}:{PORT}"])
    conf = {"mode": "router", "listen": {"endpoints": listen},
            "connect": {"endpoints": [f"tls/{peer}:{PORT}"] if peer else []},
            "scouting": {"multicast": {"enabled": False}}}
    path.write_text(json.dumps(conf, indent=2))
    return path


@contextlib.contextmanager
def lab3(tmp: Path, root: Path = HERE) -> Iterator[Lab3]:
    """Build the three hosts and start both PCs; tear everything down after."""
    tag = str(os.getpid() % 100000)
    hosts = {"vision": VISION, "control": CONTROL, "attacker": ATTACKER}
    ns = {h: f"bc3-{h[:3]}-{tag}" for h in hosts}
    dev = {h: f"bc3{h[0]}{tag}" for h in hosts}
    bridge = f"bc3br{tag}"
    made: list[str] = []
    secrets = tmp / "secrets"
    lab = Lab3(tmp, root, ns, dev, secrets)
    try:
        _ip("link", "add", bridge, "type", "bridge")
        _ip("link", "set", bridge, "up")
        for h, addr in hosts.items():
            _ip("netns", "add", ns[h])
            made.append(ns[h])
            _ip("-n", ns[h], "link", "set", "lo", "up")
            _ip("link", "add", dev[h], "type", "veth", "peer", "name", f"{dev[h]}b")
            _ip("link", "set", f"{dev[h]}b", "master", bridge)
            _ip("link", "set", f"{dev[h]}b", "up")
            _ip("link", "set", dev[h], "netns", ns[h])
            _ip("-n", ns[h], "addr", "add", f"{addr}/24", "dev", dev[h])
            _ip("-n", ns[h], "link", "set", dev[h], "up")
        gen = subprocess.run(
            [sys.executable, "-m", "ballcatch.security", "--out", str(secrets), "--role",
             "vision-pc", "--role", "control-pc", "--address", f"vision-pc={VISION}",
             "--address", f"control-pc={CONTROL}"], cwd=root,
            env={**os.environ, "PYTHONPATH": str(root)}, capture_output=True, text=True,
            timeout=120)
        assert gen.returncode == 0, gen.stdout + gen.stderr
        vis_lab = _lab_file(tmp / "vision-pc.json5", VISION, CONTROL)
        ctl_lab = _lab_file(tmp / "control-pc.json5", CONTROL, None)
        up = ["-m", "ballcatch.cli", "up", "--secure", str(secrets)]
        env_root = {"PYTHONPATH": str(root)}
        for host, role, lab_file in (("control", "control-pc", ctl_lab),
                                     ("vision", "vision-pc", vis_lab)):
            lab.procs[host] = _in_ns_at(root, ns[host], [
                *up, "--role", role, "--router-config", str(lab_file), "--run-dir",
                str(tmp / host)], tmp / f"{host}-up.log", env_root)
        yield lab
    finally:
        for p in lab.procs.values():
            _stop(p)
        for n in made:
            _kill_leftovers(n)
            subprocess.run(["ip", "netns", "del", n], capture_output=True, timeout=10)
        for h in hosts:
            subprocess.run(["ip", "link", "del", f"{dev[h]}b"], capture_output=True,
                           timeout=10)
        subprocess.run(["ip", "link", "del", bridge], capture_output=True, timeout=10)


def _in_ns_at(root: Path, ns: str, argv: list[str], log: Path,
              env: dict[str, str]) -> subprocess.Popen[bytes]:
    """As ``test_netns._in_ns``, from ``root``'s checkout."""
    if root == HERE:
        return _in_ns(ns, argv, log)
    from tests.procs import ctrl_c_default

    full_env = {**os.environ, **env, "MUJOCO_GL": "egl", "PYTHONUNBUFFERED": "1"}
    return subprocess.Popen(["ip", "netns", "exec", ns, sys.executable, *argv], cwd=root,
                            env=full_env, stdout=open(log, "wb"),
                            stderr=subprocess.STDOUT, preexec_fn=ctrl_c_default)


def _last_json(text: str) -> dict[str, Any]:
    for line in reversed(text.strip().splitlines()):
        with contextlib.suppress(json.JSONDecodeError):
            out = json.loads(line)
            if isinstance(out, dict):
                return out
    return {"error": text[-600:]}


def first_throw(lab: Lab3, timeout_s: float = 180.0) -> dict[str, Any]:
    """The clean throw once the system answers (both PCs start in parallel)."""
    deadline = time.monotonic() + timeout_s
    while True:
        r = lab.throw()
        if r.get("outcome") is not None or time.monotonic() > deadline:
            return r
        time.sleep(2.0)


def run_attacks(lab: Lab3, only: str | None = None) -> dict[str, Any]:
    """Every attack in turn, or the one numbered ``only``.

    Each with the clean throw during and after it.
    """
    out: dict[str, Any] = {"reference": first_throw(lab)}

    def want(item: str) -> bool:
        return only is None or only == item

    vis, ctl = lab.secrets / "vision-pc", lab.secrets / "control-pc"

    def bg(*argv: str) -> subprocess.Popen[str]:
        return subprocess.Popen(
            ["ip", "netns", "exec", *argv[:1], sys.executable, "-m",
             "tests.deploy.test_netns_attacks", *argv[1:]], cwd=HERE,
            env={**os.environ, "PYTHONPATH": str(HERE)}, stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT, text=True)

    def during(host: str, what: str, config: Path) -> dict[str, Any]:
        """The forger waits for the throw's first tick and strikes during it."""
        forger = bg(lab.ns[host], what, str(config))
        time.sleep(3.0)  # its subscription reaches the routers
        thrown = lab.throw()
        attack = _last_json(forger.communicate(timeout=150)[0])
        return {"attack": attack, "during": thrown, "after": lab.throw()}

    # 1 and 2: forgeries with the participants' own passwords, during a throw
    if want("1"):
        out["1_forged_numbers"] = during("vision", "forge-numbers", vis / "vision.json5")
    if want("2"):
        out["2_forged_claims"] = during("control", "forge-claims", ctl / "estimator.json5")
    if want("3"):
        out.update(_forged_time(lab, bg))
    if want("5"):
        # (5 and 6 are over at once: the throw after them is the one that tells)
        # the control PC's own folder from the same place shows the listener answers: the
        # refusal is the password's
        out["5_lab_login"] = {"attack": lab.attacker("attacker", "lab-login", str(vis),
                                                     CONTROL),
                              "own_folder": lab.attacker("attacker", "lab-login", str(ctl),
                                                         CONTROL),
                              "after": lab.throw()}
    if want("6"):
        out.update(_insecure_role(lab))
    if want("4"):
        out.update(_copied_folder(lab))
    return out


def _forged_time(lab: Lab3, bg: Any) -> dict[str, Any]:
    vis, ctl = lab.secrets / "vision-pc", lab.secrets / "control-pc"
    # 3: the forger answers beside the bridge; the vision PC's start-up estimate (the code
    # under test) runs meanwhile, and so does a throw
    forger = bg(lab.ns["control"], "forge-time", str(ctl / "bridge.json5"), "30")
    time.sleep(4.0)
    probe = lab.py("vision", ["-c", PROBE_TIME, str(vis / "vision.json5")], timeout_s=60)
    side = _last_json(probe.stdout + probe.stderr)
    during = lab.throw()
    forger.communicate(timeout=120)
    return {"3_forged_time": {"vision_side": side, "during": during, "after": lab.throw()}}


def _insecure_role(lab: Lab3) -> dict[str, Any]:
    # 6: a lab role without --secure
    try:
        r = lab.py("vision", ["-m", "ballcatch.cli", "up", "--role", "vision-pc",
                              "--router-config", str(lab.tmp / "vision-pc.json5"),
                              "--run-dir", str(lab.tmp / "insecure")], timeout_s=30)
        rc, said = r.returncode, (r.stdout + r.stderr)[-400:]
    except subprocess.TimeoutExpired as exc:  # it started: what an older version did
        rc, said = None, f"ran for 30 s without credentials: {exc.stdout!r}"[-400:]
    return {"6_insecure_lab_role": {"rc": rc, "said": said, "after": lab.throw()}}


def _copied_folder(lab: Lab3) -> dict[str, Any]:
    vis = lab.secrets / "vision-pc"
    # 4 (last: it ends the control PC's router): the vision PC cut off, a copy of its folder
    # from the attacker's address links to the control PC's router as the vision router
    _ip("-n", lab.ns["vision"], "link", "set", lab.dev["vision"], "down")
    time.sleep(2.0)
    copy = lab.attacker("attacker", "copy-router", str(vis), CONTROL, "25")
    during = lab.throw(timeout_s=60)
    router_log = next((lab.tmp / "control").glob("*/router.log"), None)
    text = router_log.read_text(errors="replace") if router_log else ""
    return {"4_copied_folder": {
        "attack": copy, "during": during,
        "router_stopped": "foreign router link" in text,
        "router_log": [ln for ln in text.splitlines() if "fault" in ln][-2:],
    }}


# ---------------------------------------------------------------------------- tests
@pytest.fixture(scope="module")
def attacked(tmp_path_factory: pytest.TempPathFactory) -> Iterator[tuple[Lab3, dict[str, Any]]]:
    reason = _skip_reason()
    if reason:
        pytest.skip(reason)
    tmp = tmp_path_factory.mktemp("netns3")
    with lab3(tmp) as lab:
        try:
            results = run_attacks(lab)
        except subprocess.CalledProcessError as exc:
            pytest.skip(f"cannot build the lab ({' '.join(exc.cmd)}): {exc.stderr!r}")
        (tmp / "attacks.json").write_text(json.dumps(results, indent=2))
        print(f"\nissue 30 attacks from a third host: {tmp / 'attacks.json'}")
        yield lab, results


def _caught_as(ref: dict[str, Any], r: dict[str, Any]) -> bool:
    return (r.get("outcome"), r.get("miss_distance")) == (
        ref.get("outcome"), ref.get("miss_distance"))


def test_the_clean_throw_is_caught_before_any_attack(attacked):
    _, res = attacked
    assert res["reference"]["outcome"] in ("caught", "intercepted"), res["reference"]
    assert res["reference"]["fault"] is None, res["reference"]


@pytest.mark.parametrize("item", ["1_forged_numbers", "2_forged_claims", "3_forged_time",
                                  "5_lab_login"])
def test_a_clean_throw_during_and_after_each_attack_is_the_clean_one(attacked, item):
    """Lockstep is deterministic: a throw the attack does not touch is the reference exactly.

    The forged claims (2) are named as the throw's fault during the attack, and only then.
    """
    _, res = attacked
    assert "error" not in res[item].get("attack", {}), res[item]  # the attack was made
    for when in ("during", "after"):
        if when not in res[item]:
            continue
        r = res[item][when]
        assert _caught_as(res["reference"], r), (item, when, res[item])
        if item == "2_forged_claims" and when == "during":
            assert "claimed" in str(r["fault"]) and "estimator" in str(r["fault"]), r
        else:
            assert r["fault"] is None, (item, when, r)


def test_a_forged_time_server_moves_no_clock(attacked):
    """With the forger answering beside the bridge the estimate refuses to pick one."""
    _, res = attacked
    side = res["3_forged_time"]["vision_side"]
    assert "2 sessions answer" in side.get("refused", ""), side


def test_another_hosts_folder_gets_no_session_from_the_lab(attacked):
    """The vision PC's folder is refused where the control PC's own is let in."""
    _, res = attacked
    assert res["5_lab_login"]["attack"].get("accepted") is False, res["5_lab_login"]
    assert res["5_lab_login"]["own_folder"].get("accepted") is True, res["5_lab_login"]


def test_a_lab_role_without_credentials_refuses_to_start(attacked):
    _, res = attacked
    r = res["6_insecure_lab_role"]
    assert r["rc"] != 0 and "--secure" in r["said"], r
    assert _caught_as(res["reference"], r["after"]), r


def test_a_copied_folder_from_another_address_stops_the_router(attacked):
    """Nothing the copy sends is carried: the control PC's router stops, naming it."""
    _, res = attacked
    r = res["4_copied_folder"]
    assert "error" not in r["attack"], r
    assert r["router_stopped"], r
    assert r["during"].get("outcome") is None, r  # no throw is served by a stopped router


# ------------------------------------------------------------------------------ cli
def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m tests.deploy.test_netns_attacks")
    sub = p.add_subparsers(dest="what", required=True)
    for name in ("forge-numbers", "forge-claims"):
        sub.add_parser(name).add_argument("config", type=Path)
    ft = sub.add_parser("forge-time")
    ft.add_argument("config", type=Path)
    ft.add_argument("hold_s", type=float)
    ll = sub.add_parser("lab-login")
    ll.add_argument("folder", type=Path)
    ll.add_argument("hub")
    cr = sub.add_parser("copy-router")
    cr.add_argument("folder", type=Path)
    cr.add_argument("hub")
    cr.add_argument("hold_s", type=float)
    de = sub.add_parser("demo")
    de.add_argument("--out", type=Path, required=True)
    de.add_argument("--root", type=Path, default=HERE)
    de.add_argument("--only", choices=("1", "2", "3", "4", "5", "6"), default=None,
                    help="one attack (a fresh lab: an older version wedged by one attack "
                    "misses every throw after it)")
    ns = p.parse_args(argv)
    if ns.what == "forge-numbers":
        res = forge_numbers(ns.config)
    elif ns.what == "forge-claims":
        res = forge_claims(ns.config)
    elif ns.what == "forge-time":
        res = forge_time(ns.config, ns.hold_s)
    elif ns.what == "lab-login":
        res = lab_login(ns.folder, ns.hub)
    elif ns.what == "copy-router":
        res = copy_router(ns.folder, ns.hub, ns.hold_s)
    else:
        import tempfile

        reason = _skip_reason()
        if reason:
            print(reason, file=sys.stderr)
            return 2
        with tempfile.TemporaryDirectory() as d, lab3(Path(d), ns.root.resolve()) as lab:
            res = run_attacks(lab, ns.only)
            res["root"] = str(ns.root)
        ns.out.write_text(json.dumps(res, indent=2))
    print(json.dumps(res), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
