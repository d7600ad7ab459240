"""``python -m robot_bridge.c4g``: the C4G emulator as a lockstep service (``c4g_emulator``).

It plays the robot controller's side of C4G Open towards the bridge's server
(``--set server_host=... --set server_port=...``), its axes being the simulator's robot:
each step it sends the simulator's encoder sample as the C4G packet and publishes the
answered targets on ``sim/joint_ref``. Lockstep only (round 0, before the bridge). Its
following-error bounds default to ``SIM_FOLLOWING_ERROR`` (the simulator's servo lag).
"""

from __future__ import annotations

import argparse
import sys

from robot_bridge.c4g import service
from schemas.errors import ConfigError
from schemas.keys import Keys
from services.builder import load_service_config
from services.handler import ServiceHandler
from services.process import service_main
from services.world import world_from


def make(ns: argparse.Namespace, keys: Keys) -> ServiceHandler:
    """Build the emulator handler from its config.

    Raises:
        ConfigError: a bad config, or a clock other than lockstep.
    """
    if ns.clock != "lockstep":
        raise ConfigError("c4g_emulator: only --clock lockstep is supported (its axes are "
                          "the simulator's, stepped by the lockstep)")
    cfg = load_service_config(service.CONFIG, service.base_config(ns.profile),
                              ns.service_config, ns.set)
    return service.build(world_from(ns), cfg, keys)


if __name__ == "__main__":
    sys.exit(service_main(service.NAME, make))
