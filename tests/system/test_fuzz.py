"""Every subscribed topic of every service fed with 10,000 malformed payloads.

Random bytes, another schema version, NaN, absurd values, stamps far in the future or the
past, truncated JSON, unknown fields, frames whose pixels disagree with their header, and a
well-formed message from a source not allowed on the key, replayed: no service crashes,
each payload is counted as rejected (read back from the services' own health reports), and
afterwards the system still runs a throw.
"""

from __future__ import annotations

import json
import os
import random
import time
from collections.abc import Callable
from pathlib import Path

import pytest
import zenoh

from ballcatch.launcher import ServiceSpec, start_system
from ballcatch.throw_client import request_throw, wait_alive
from schemas.camera import CameraFrameHeader, Roi, RoiRequest
from schemas.clock import ClockTick
from schemas.estimate import TrajectoryEstimate
from schemas.health import ServiceHealth
from schemas.keys import Keys
from schemas.robot import HandCommand, JointCommand, JointState
from schemas.vision import BallMeasurement, PitcherHandState
from services.codec import decode, encode
from services.netutil import free_port
from services.zenoh_config import ZenohArgs, build_config

N_PER_TOPIC = 10_000
ROBOT = "fuzz"
Q7 = (0.1,) * 7
H = {"seq": 1, "source": "fuzzer", "stamp": 0.5}
ROI = Roi(x0=0, y0=0, w=8, h=8)

VALID = {  # one valid message per stream family (the one that is then replayed)
    "sim/joint_sensor": JointState(**H, step=1, q=Q7, qd=Q7),
    "robot/joint_state": JointState(**H, step=1, q=Q7, qd=Q7),
    "robot/joint_cmd": JointCommand(**H, step=1, q_ref=Q7, qd_ref=Q7),
    "hand/cmd": HandCommand(**H, close=False),
    "vision/ball": BallMeasurement(**H, frame_number=1, found=False, roi=ROI),
    "vision/pitcher": PitcherHandState(**H, frame_number=1, state="held"),
    "estimator/estimate": TrajectoryEstimate(**H, valid=False, reason="fuzz",
                                             gravity=(0.0, 0.0, -9.81)),
    "sim/joint_ref": JointCommand(**H, step=1, q_ref=Q7, qd_ref=Q7),
    "sim/hand_ref": HandCommand(**H, close=False),
    "camera/roi": RoiRequest(**H, roi=ROI, from_frame=1),
    "clock/tick": ClockTick(**H, step=0, dt=0.002),
}
# which service subscribes to what (sim is the lockstep master; no ticks run in this test)
SUBSCRIBERS = {
    "bridge": ["sim/joint_sensor", "robot/joint_cmd", "hand/cmd", "clock/tick"],
    "vision": ["camera/frame", "robot/joint_state", "estimator/estimate", "clock/tick"],
    "estimator": ["robot/joint_state", "vision/ball", "vision/pitcher", "clock/tick"],
    "controller": ["robot/joint_state", "vision/ball", "vision/pitcher", "estimator/estimate",
                   "clock/tick"],
    "sim": ["sim/joint_ref", "sim/hand_ref", "camera/roi", "estimator/estimate"],
}


def _json_bad(valid: object, rng: random.Random) -> Callable[[], bytes]:
    base = json.loads(encode(valid))  # type: ignore[arg-type]
    num_keys = [k for k, v in base.items() if isinstance(v, (int, float)) and k != "version"]

    def make() -> bytes:
        kind = rng.randrange(7)
        d = dict(base)
        if kind == 0:
            return bytes(rng.getrandbits(8) for _ in range(rng.randrange(0, 64)))
        if kind == 1:
            d["version"] = rng.choice([0, 2, 99])
        elif kind == 2:
            return json.dumps(d).replace(f'"{num_keys[0]}": {d[num_keys[0]]}',
                                         f'"{num_keys[0]}": NaN').encode()
        elif kind == 3:
            d["stamp"] = rng.choice([1e6, 5e9, 1e12, -3.0])  # far future, beyond, past
        elif kind == 4:
            for k in num_keys:
                d[k] = rng.choice([-1, 1e300, "x"])
            for k, v in d.items():
                if isinstance(v, list):
                    d[k] = [1e9] * len(v)
        elif kind == 5:
            return json.dumps(d).encode()[: rng.randrange(1, 20)]
        else:
            d["unexpected"] = 1
        return json.dumps(d).encode()

    return make


def _health(session: zenoh.Session, keys: Keys) -> tuple[dict[str, dict[str, int]], object]:
    out: dict[str, dict[str, int]] = {}

    def on(s: zenoh.Sample) -> None:
        h = decode(ServiceHealth, s.payload.to_bytes())
        out[h.source] = dict(h.counters)

    return out, session.declare_subscriber(keys.health("*"), on)


@pytest.mark.slow
def test_malformed_payloads_are_counted_and_harmless(tmp_path: Path):
    """10,000 bad payloads per topic: all rejected and counted, nothing crashes, throws run."""
    keys = Keys(ROBOT)
    port = free_port()
    endpoint = f"tcp/127.0.0.1:{port}"
    services = ["bridge", "vision", "estimator", "controller", "sim"]
    rng = random.Random(7)
    launch = start_system(tmp_path, ServiceSpec(endpoint, robot=ROBOT), services,
                          env={"PYTHONPATH": os.getcwd()})
    try:
        with zenoh.open(build_config(ZenohArgs(mode="client", connect=(endpoint,)))) as s:
            wait_alive(s, keys, services, timeout_s=120.0)
            health, _sub = _health(s, keys)
            topics = sorted({t for ts in SUBSCRIBERS.values() for t in ts})
            pubs = {t: s.declare_publisher(f"bc/{ROBOT}/{t}",
                                           congestion_control=zenoh.CongestionControl.BLOCK,
                                           reliability=zenoh.Reliability.RELIABLE)
                    for t in topics}
            # every service declared its subscriptions before its liveliness token: once each
            # publisher matches, the router routes to all of them
            unmatched = _wait_matched(pubs)
            assert not unmatched, f"no subscriber matched {unmatched}"
            sent_bad: dict[str, int] = {}
            for t in topics:
                if t == "camera/frame":
                    sent_bad[t] = _fuzz_frames(pubs[t], rng)
                    continue
                make = _json_bad(VALID[t], rng)
                # a well-formed message, but from a source not allowed on the key; replayed
                pubs[t].put(encode(VALID[t]))
                replay = encode(VALID[t])
                for i in range(N_PER_TOPIC):
                    pubs[t].put(replay if i % 8 == 7 else make())
                sent_bad[t] = N_PER_TOPIC + 1
            expected = {(svc, t): sent_bad[t] for svc, ts in SUBSCRIBERS.items() for t in ts}
            deadline = time.monotonic() + 120.0
            missing = expected
            while time.monotonic() < deadline:
                missing = {k: (v, health.get(k[0], {}).get(f"{k[1]}:rejected"))
                           for k, v in expected.items()
                           if health.get(k[0], {}).get(f"{k[1]}:rejected") != v}
                if not missing:
                    break
                time.sleep(0.5)  # bounded polling of the health reports (one a second)
            assert not missing, f"(service, topic): (sent, counted) {missing}"
            assert launch.dead() == [], "a service died under malformed input"
            # the robot never moved: the bridge took no command (no tick ran)
            assert health["bridge"].get("commands", 0) == 0
            # and the system still works: a real throw goes through every service
            r = request_throw(s, keys, seed=3, timeout_s=120.0)
            assert r.outcome in ("caught", "intercepted", "missed")
    finally:
        launch.stop()


def _wait_matched(pubs: dict[str, zenoh.Publisher], timeout_s: float = 60.0) -> list[str]:
    """Wait (bounded) until every publisher has a matching subscriber; the topics without."""
    deadline = time.monotonic() + timeout_s
    while True:
        unmatched = [t for t, p in pubs.items() if not p.matching_status.matching]
        if not unmatched or time.monotonic() > deadline:
            return unmatched
        time.sleep(0.05)  # bounded polling


def _fuzz_frames(pub: zenoh.Publisher, rng: random.Random) -> int:
    good = CameraFrameHeader(**{**H, "stamp": 0.5}, frame_number=1, full_width=500,
                             full_height=375, roi=ROI)
    for i in range(N_PER_TOPIC):
        kind = i % 4
        if kind == 0:  # no header
            pub.put(bytes(8 * 8 * 3))
        elif kind == 1:  # garbage header
            pub.put(bytes(8 * 8 * 3), attachment=bytes(rng.getrandbits(8) for _ in range(20)))
        elif kind == 2:  # truncated pixels
            pub.put(bytes(8 * 8 * 3 - 1 - rng.randrange(100)), attachment=encode(good))
        else:  # header beyond the sensor
            bad = json.loads(encode(good))
            bad["roi"] = {"x0": 600, "y0": 0, "w": 8, "h": 8}
            pub.put(bytes(8 * 8 * 3), attachment=json.dumps(bad).encode())
    return N_PER_TOPIC
