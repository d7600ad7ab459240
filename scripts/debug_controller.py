"""Print the controller's state every 20 ms of one in-process throw (a developer's tool).

Usage: ``PYTHONPATH=. MUJOCO_GL=egl .venv/bin/python scripts/debug_controller.py SEED [profile]``
"""

from __future__ import annotations

import sys

import numpy as np

import controller_service.core as cc
from ballcatch.inprocess import InProcessBus
from ballcatch.workers import build_handlers
from schemas.keys import Keys
from services.world import WorldConfig
from sim_service.config import SimConfig
from sim_service.driver import SimDriver
from sim_service.throws import ThrowGenerator


def main(seed: int, profile: str = "best") -> None:
    """Run one throw and print phase, camera, target, plan, scaling and image error."""
    keys = Keys("smartsix")
    handlers = build_handlers(keys, profile)
    bus = InProcessBus(SimDriver(SimConfig(), keys, WorldConfig()), handlers)
    kin = handlers[3].kin
    orig = cc.ControllerCore.step
    lines: list[str] = []

    def step(self: cc.ControllerCore, inp: cc.ControllerInput) -> cc.ControllerOutput:
        out = orig(self, inp)
        if inp.q is not None and round(inp.t * 1000) % 20 == 0:
            r, c = kin.camera_pose(inp.q)
            d = out.diag
            tgt = None if d.camera_target is None else np.round(d.camera_target, 3)
            plan = None if d.plan_p is None else np.round(d.plan_p, 3)
            lines.append(f"{inp.t:.3f} {out.phase.value:9s} cam={np.round(c, 3)} "
                         f"axis={np.round(r[:, 2], 2)} target={tgt} plan={plan} "
                         f"scale={d.scale:.2f} err={d.image_error_px:.0f}px "
                         f"qd={np.round(out.qd_ref, 2)}")
        return out

    cc.ControllerCore.step = step  # type: ignore[method-assign]
    r = bus.run_episode(ThrowGenerator(world=WorldConfig()).sample(seed))
    print("\n".join(lines))
    print(r.outcome, round(r.miss_distance, 3), r.arrival_point)


if __name__ == "__main__":
    main(int(sys.argv[1]), sys.argv[2] if len(sys.argv) > 2 else "best")
