"""Run one in-process episode and print what flowed on the bus (a developer's tool)."""

from __future__ import annotations

import sys
from collections import Counter
from typing import Any

from ballcatch.inprocess import InProcessBus
from ballcatch.workers import build_handlers
from schemas.keys import Keys
from services.world import WorldConfig
from sim_service.config import SimConfig
from sim_service.driver import SimDriver
from sim_service.throws import ThrowGenerator


def main(seed: int = 1, profile: str = "best") -> None:
    """Print counts, phase changes and the first detections of one throw."""
    keys = Keys("smartsix")
    driver = SimDriver(SimConfig(), keys, WorldConfig())
    bus = InProcessBus(driver, build_handlers(keys, profile))
    counts: Counter[str] = Counter()
    events: list[str] = []

    def tap(key: str, msg: Any, payload: bytes | None) -> None:
        tail = key.split("/", 2)[-1]
        counts[tail] += 1
        if tail == "vision/ball":
            counts["ball_found"] += int(msg.found)
            if (msg.found and counts["ball_found"] <= 3) or (counts[tail] % 20 == 0):
                events.append(f"{msg.stamp:.3f} ball found={msg.found} u={msg.u:.1f} "
                              f"v={msg.v:.1f} r={msg.radius_px:.1f} roi={msg.roi}")
        if tail == "vision/pitcher" and msg.state == "thrown" and counts["thrown"] == 0:
            counts["thrown"] += 1
            events.append(f"{msg.stamp:.3f} thrown release={msg.release_time}")
        if tail == "controller/status" and msg.detail:
            events.append(f"{msg.stamp:.3f} {msg.detail} err={msg.image_error_px:.0f}px")
        if tail == "estimator/estimate" and msg.valid and counts["est_valid"] % 10 == 0:
            events.append(f"{msg.stamp:.3f} est n={msg.n_samples} cp={msg.catch_point} "
                          f"ct={msg.catch_time:.3f} stable={msg.stable_paper}/{msg.stable_cov}")
        if tail == "estimator/estimate":
            counts["est_valid"] += int(msg.valid)
            counts["reason:" + (msg.reason or "ok")] += 1
            if not msg.valid and counts["est_printed"] < 400 and counts[tail] % 10 == 0:
                events.append(f"{msg.stamp:.3f} est invalid n={msg.n_samples} {msg.reason} "
                              f"cp={tuple(round(x, 2) for x in msg.catch_point)} "
                              f"res={msg.residual_rms:.4f}")
        if tail == "sim/truth" and (counts[tail] % 25 == 0 or 1.2 < msg.stamp < 1.4):
            events.append(f"{msg.stamp:.3f} truth ball={tuple(round(x, 2) for x in msg.ball_pos)}"
                          f" cam={tuple(round(x, 2) for x in msg.camera_pos)} {msg.phase}")

    bus.taps.append(tap)
    spec = ThrowGenerator(world=WorldConfig()).sample(seed)
    print(spec)
    r = bus.run_episode(spec)
    for e in events:
        print(e)
    print(dict(counts))
    print(r)


if __name__ == "__main__":
    main(int(sys.argv[1]) if len(sys.argv) > 1 else 1, sys.argv[2] if len(sys.argv) > 2 else "best")
