"""``python -m robot_bridge.c4g.standalone``: a C4G in a box, in real time, without Zenoh.

The controller's side of C4G Open towards the bridge's server (``--set server_host=...
--set server_port=...``), its axes a joint model of their own (:class:`ServoAxes`: a
second-order servo per joint within the robot's velocity and acceleration limits) started
at the robot's home pose, one packet every ``sample_time_ms`` of the wall clock. It lets a
lab rehearse the control PC's real-time C4G link (``ballcatch up --backend c4g-robot``)
before the robot is there, and lets the tests cut that link.

Like the controller, it drives off and leaves open mode when the PC stops answering, or
answers drive off (505) or following error (508); it then enters open mode again every
``--retry-s`` seconds (a client restart: mode 506, then the init packet) until the PC
answers, so neither side has to be restarted. A new process starts with the full handshake
(9 sync packets), which the PC also takes while it still runs the old link.
"""

from __future__ import annotations

import argparse
import logging
import sys
import threading
import time
from pathlib import Path

from robot_bridge.c4g.config import EmulatorConfig
from robot_bridge.c4g.emulator import C4gEmulator, ServoAxes
from robot_bridge.c4g.packets import C4gError
from schemas.errors import ConfigError
from services.config_io import load_config
from services.log import log_event, setup_logging
from services.process import install_stop


def serve(cfg: EmulatorConfig, stop: threading.Event, log: logging.Logger,
          retry_s: float = 0.5) -> int:
    """Handshake, run, and on any link error drive off and try again, until ``stop``.

    Returns:
        The number of links opened (handshakes that succeeded).
    """
    from services.robot.kinematics import RobotKinematics

    axes = ServoAxes(RobotKinematics().home_q, cfg.servo_wn, cfg.servo_zeta)
    links = 0
    while not stop.is_set():
        emu = C4gEmulator(cfg, (cfg.server_host, cfg.server_port), axes, cfg.track_m_per_rev)
        try:
            emu.handshake(client_restart=links > 0)  # re-entering open mode: 506, init
            links += 1
            log_event(log, logging.INFO, "C4G open", server=f"{cfg.server_host}:"
                      f"{cfg.server_port}", links=links)
            deadline = time.monotonic()
            while not stop.is_set():
                emu.step()
                if not emu.drive_on or emu.exit_requested:
                    log_event(log, logging.WARNING, "drive off by the PC",
                              mode=[a.mode for a in emu.last_reply.axes]
                              if emu.last_reply else None)
                    break
                deadline += emu.dt
                stop.wait(max(0.0, deadline - time.monotonic()))
        except C4gError as exc:  # no answer, or a bad one: the controller drives off
            if links:
                log_event(log, logging.WARNING, "C4G link lost: drive off", error=str(exc))
        finally:
            emu.close()
        axes.qd[:] = 0.0  # the brakes hold the arm where it is
        axes.target = axes.q.copy()
        stop.wait(retry_s)
    return links


def main(argv: list[str] | None = None) -> int:
    """Parse flags, serve until SIGTERM / SIGINT; 2 on a bad config."""
    p = argparse.ArgumentParser(prog="python -m robot_bridge.c4g.standalone",
                                description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--service-config", type=Path, default=None, help="JSON5 EmulatorConfig")
    p.add_argument("--set", action="append", default=[], metavar="FIELD=VALUE")
    p.add_argument("--retry-s", type=float, default=0.5, help="[s] between handshake tries")
    p.add_argument("--log-level", default="INFO")
    ns = p.parse_args(argv)
    log = setup_logging("c4g_standalone", ns.log_level)
    try:
        cfg = load_config(EmulatorConfig, ns.service_config, ns.set)
    except ConfigError as exc:
        log_event(log, logging.ERROR, "cannot start", error=str(exc))
        return 2
    stop = install_stop()
    links = serve(cfg, stop, log, ns.retry_s)
    log_event(log, logging.INFO, "stopped", links=links)
    return 0


if __name__ == "__main__":
    sys.exit(main())
