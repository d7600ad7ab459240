"""The robot is the world's: one change reaches the simulator and every service's model."""

from __future__ import annotations

import numpy as np

from ballcatch.overrides import Overrides
from ballcatch.workers import build_handlers, close_handlers
from schemas.keys import Keys
from services.robot.kinematics import RobotKinematics
from services.world import WorldConfig


def test_a_world_robot_change_reaches_every_model():
    """A pedestal, track line and track length changed in the world (``--world-set``).

    The simulator's body and the controller's, estimator's and vision's kinematics put the
    camera in the same place (none keeps the default robot), and the bridge's limits are
    the world's track; built as the services build them and as a campaign does.
    """
    from sim_service.core import SimCore

    ov = Overrides(world_set=("robot.pedestal_height=0.55", "robot.track_x=0.2",
                              "robot.track_half_length=0.8"))
    world = ov.world()
    want_r, want_c = RobotKinematics(world.robot).camera_pose(world.robot.home_q)
    _, default_c = RobotKinematics(WorldConfig().robot).camera_pose(world.robot.home_q)
    assert np.linalg.norm(want_c - default_c) > 0.1  # the change is visible
    from ballcatch.builders import builder

    keys = Keys("smartsix")
    # as `python -m <service>` builds them (no model handed in), and as a campaign does
    alone = {n: builder(n).build(world, builder(n).base_config("best"), keys)
             for n in ("controller", "estimator", "vision")}
    handlers = build_handlers(keys, "best", overrides=ov)
    try:
        by = {h.name: h for h in handlers}
        models = {}
        for how, hs in (("service", alone), ("campaign", by)):
            models |= {f"{how} controller": hs["controller"].kin,
                       f"{how} estimator": hs["estimator"].kin,
                       f"{how} vision": hs["vision"].projector.kin}
        for name, kin in models.items():
            r, c = kin.camera_pose(world.robot.home_q)
            assert np.allclose(c, want_c) and np.allclose(r, want_r), name
        bridge = builder("bridge").build(world, builder("bridge").base_config("best"), keys,
                                         backend=by["bridge"].backend)
        for b in (bridge, by["bridge"]):  # its limits: the world's track, not the default's
            assert b.core.limits.q_max[0] == 0.8 and b.core.limits.q_min[0] == -0.8
        core = SimCore(render=False, world=world)
        try:
            core.reset()
            r, c = core.camera_pose()
            assert np.allclose(c, want_c, atol=1e-6), (c, want_c)
        finally:
            core.close()
    finally:
        close_handlers(handlers)
